"""The emulated vehicles' MAVLink faces (sans-I/O): aircraft autopilot + camera, ground target.

Endpoints consume decoded messages and produce replies and telemetry; the world
(:mod:`autopilot_sim.world`) owns the clock, the emulator's shell (:mod:`autopilot_sim.emulator`)
the sockets and codecs.
"""

from autopilot_sim.mavlink.geo import DEFAULT_ORIGIN, LocalGeodetic, Origin
from autopilot_sim.mavlink.params import ParameterTable, ParamSpec
from autopilot_sim.mavlink.streams import StreamScheduler
from autopilot_sim.mavlink.target import TargetEndpoint, TargetEndpointStats
from autopilot_sim.mavlink.vehicle import (
    AUTOPILOT_COMPONENT,
    CAMERA_COMPONENT,
    DEFAULT_STREAM_INTERVALS_US,
    AircraftEndpoint,
    EndpointStats,
    Outgoing,
)

__all__ = [
    "AUTOPILOT_COMPONENT",
    "CAMERA_COMPONENT",
    "DEFAULT_ORIGIN",
    "DEFAULT_STREAM_INTERVALS_US",
    "AircraftEndpoint",
    "EndpointStats",
    "LocalGeodetic",
    "Origin",
    "Outgoing",
    "ParamSpec",
    "ParameterTable",
    "StreamScheduler",
    "TargetEndpoint",
    "TargetEndpointStats",
]
