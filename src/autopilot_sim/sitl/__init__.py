"""ArduPlane SITL beside the emulator: a launcher for a team of real ArduPilot autopilots and the
payload process (ground target, cameras, truth log) that flies around them. See docs/SITL.md."""

from __future__ import annotations

from autopilot_sim.sitl.launcher import (
    ARDUPLANE_SITL_ENV,
    MODE_GUIDED,
    MODE_LOITER,
    MODE_TAKEOFF,
    SitlAircraft,
    SitlAircraftConfig,
    SitlTeam,
    SitlTeamConfig,
    find_sitl_binary,
    find_sitl_defaults,
)
from autopilot_sim.sitl.link import AttitudeSample, HeartbeatSample, PositionSample, SitlLink
from autopilot_sim.sitl.process import spawn_tied_to_parent, stop_process

__all__ = [
    "ARDUPLANE_SITL_ENV",
    "MODE_GUIDED",
    "MODE_LOITER",
    "MODE_TAKEOFF",
    "AttitudeSample",
    "HeartbeatSample",
    "PositionSample",
    "SitlAircraft",
    "SitlAircraftConfig",
    "SitlLink",
    "SitlTeam",
    "SitlTeamConfig",
    "find_sitl_binary",
    "find_sitl_defaults",
    "spawn_tied_to_parent",
    "stop_process",
]
