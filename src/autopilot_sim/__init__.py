"""autopilot_sim: a pure-Python MAVLink fixed-wing emulator (stands in for ArduPlane SITL).

Physics blocks (this package's top-level API): :class:`Aircraft` (6-DOF or kinematic airframe plus
successive-loop-closure autopilot), orbit guidance, wind, the gimbaled camera and the ground-target
behaviours. Truth is kept in a local NED frame about the run's origin (see :mod:`autopilot_sim.messages`).
"""

from __future__ import annotations

from autopilot_sim.aircraft import (
    ROLL_TIME_CONSTANT_S,
    Aircraft,
    AircraftConfig,
    RollIdentification,
    identify_roll_time_constant,
)
from autopilot_sim.autopilot.guidance import orbit_loop_targets
from autopilot_sim.camera import CameraConfig, GimbalCamera

# the runnable emulator (MAVLink vehicles, clock, lockstep)
from autopilot_sim.config import EmulatorConfig, NetworkConfig, TargetConfig
from autopilot_sim.emulator import Emulator, run_emulator
from autopilot_sim.messages import AircraftState, Detection, LoopTargets, TargetState
from autopilot_sim.navigation import NavigationError, NavigationNoiseConfig, NavigationPose
from autopilot_sim.target import (
    CASUAL_DRIVE_CSV,
    CasualDriverConfig,
    CasualDriverTarget,
    ConstantVelocityConfig,
    ConstantVelocityTarget,
    EvasiveConfig,
    EvasiveTarget,
    ReplayConfig,
    ReplayTarget,
    TargetBehaviour,
    TargetLimits,
)
from autopilot_sim.wind import Wind, WindConfig
from autopilot_sim.world import World

__all__ = [
    "CASUAL_DRIVE_CSV",
    "ROLL_TIME_CONSTANT_S",
    "Aircraft",
    "AircraftConfig",
    "AircraftState",
    "CameraConfig",
    "CasualDriverConfig",
    "CasualDriverTarget",
    "ConstantVelocityConfig",
    "ConstantVelocityTarget",
    "Detection",
    "Emulator",
    "EmulatorConfig",
    "EvasiveConfig",
    "EvasiveTarget",
    "GimbalCamera",
    "LoopTargets",
    "NavigationError",
    "NavigationNoiseConfig",
    "NavigationPose",
    "NetworkConfig",
    "ReplayConfig",
    "ReplayTarget",
    "RollIdentification",
    "TargetBehaviour",
    "TargetConfig",
    "TargetLimits",
    "TargetState",
    "Wind",
    "WindConfig",
    "World",
    "identify_roll_time_constant",
    "orbit_loop_targets",
    "run_emulator",
]
