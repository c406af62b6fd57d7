"""gcs: the long-running asyncio ground-control daemon for cooperative vision-based target tracking.

It connects to N fixed-wing aircraft over UDP MAVLink, fuses their cameras' detections of a ground
target (eq. 7), runs the min-max MPC/MHE planner (eq. 11) or a standoff baseline every T_s in a
worker, and streams roll setpoints back, within the failsafe rules of :mod:`gcs.safety`.
"""

import os as _os

# Single-threaded BLAS for the daemon and its planner worker (the solver's ~70x70 matrices are 10-100x
# slower with threaded BLAS, docs/DESIGN.md section 3); it only works before numpy's first import, which the
# imports below trigger. An operator's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

from gcs.config import GcsConfig, load_config  # noqa: E402 - after the BLAS environment
from gcs.daemon import Daemon  # noqa: E402
from gcs.errors import (  # noqa: E402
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
