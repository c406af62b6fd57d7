"""Ground-target behaviours: constant velocity, evasive, log replay, casual driver (Table 1 limits)."""

from __future__ import annotations

from pathlib import Path

from autopilot_sim.target.base import TargetBehaviour
from autopilot_sim.target.casual import CasualDriverConfig, CasualDriverTarget
from autopilot_sim.target.constant_velocity import ConstantVelocityConfig, ConstantVelocityTarget
from autopilot_sim.target.evasive import EvasiveConfig, EvasiveTarget
from autopilot_sim.target.limits import LimitedDoubleIntegrator, TargetLimits, limit_acceleration
from autopilot_sim.target.replay import DriveLog, ReplayConfig, ReplayTarget, load_drive_log

#: The bundled seeded casual-driver drive (CSV: t, east, north), for the experiments' log scenario.
CASUAL_DRIVE_CSV = str(Path(__file__).with_name("data") / "casual_drive.csv")

__all__ = [
    "CASUAL_DRIVE_CSV",
    "CasualDriverConfig",
    "CasualDriverTarget",
    "ConstantVelocityConfig",
    "ConstantVelocityTarget",
    "DriveLog",
    "EvasiveConfig",
    "EvasiveTarget",
    "LimitedDoubleIntegrator",
    "ReplayConfig",
    "ReplayTarget",
    "TargetBehaviour",
    "TargetLimits",
    "limit_acceleration",
    "load_drive_log",
]
