"""gcs: the long-running asyncio ground-control daemon for cooperative vision-based target tracking.

It connects to N fixed-wing aircraft over UDP MAVLink, fuses their cameras' detections of a ground
target (eq. 7), runs the min-max MPC/MHE planner (eq. 11) or a standoff baseline every T_s in a
worker, and streams roll setpoints back, within the failsafe rules of :mod:`gcs.safety`.
"""

from gcs.config import GcsConfig, load_config
from gcs.daemon import Daemon
from gcs.errors import (
    CommandError,
    CommandRejectedError,
    CommandTimeoutError,
    ConfigError,
    GcsError,
    ModeChangeError,
    PlannerWorkerError,
)

__all__ = [
    "CommandError",
    "CommandRejectedError",
    "CommandTimeoutError",
    "ConfigError",
    "Daemon",
    "GcsConfig",
    "GcsError",
    "ModeChangeError",
    "PlannerWorkerError",
    "load_config",
]
