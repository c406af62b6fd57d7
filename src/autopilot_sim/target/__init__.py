"""Ground-target behaviours: constant velocity, evasive, log replay, casual driver (Table 1 limits)."""

from __future__ import annotations

from autopilot_sim.target.base import TargetBehaviour
from autopilot_sim.target.constant_velocity import ConstantVelocityConfig, ConstantVelocityTarget
from autopilot_sim.target.evasive import EvasiveConfig, EvasiveTarget
from autopilot_sim.target.limits import LimitedDoubleIntegrator, TargetLimits, limit_acceleration

__all__ = [
    "ConstantVelocityConfig",
    "ConstantVelocityTarget",
    "EvasiveConfig",
    "EvasiveTarget",
    "LimitedDoubleIntegrator",
    "TargetBehaviour",
    "TargetLimits",
    "limit_acceleration",
]
