"""Sans-I/O MAVLink endpoint of the ground target (its own system, default sysid 50).

It sends HEARTBEAT only (MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_INVALID so that MAVSDK and QGC do not
take it for an autopilot), never its position. With an evasive behaviour it takes
SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with a type_mask that ignores position,
velocity, yaw and yaw rate (acceleration only, e.g. 3135): ``afx`` = north, ``afy`` = east
acceleration [m/s^2]; the behaviour holds the last one and enforces Table 1's bounds. Commands are
answered MAV_RESULT_UNSUPPORTED. Anything else, or malformed, is dropped and counted.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from autopilot_sim.mavlink._ratelimit import RateLimitedLog
from autopilot_sim.mavlink.vehicle import Outgoing
from mavlink_io import MavlinkMessage, dialect

__all__ = ["TargetEndpoint", "TargetEndpointStats"]

_log = logging.getLogger("autopilot_sim.mavlink")
_M = dialect

# POSITION_TARGET_TYPEMASK: bits 0-2 position, 3-5 velocity, 6-8 acceleration, 9 force, 10 yaw, 11 yaw rate.
_ACCEL_BITS = 0b000111000000
_FORCE_BIT = 0b001000000000
#: Acceleration components beyond this are treated as malformed (the behaviour limits far below) [m/s^2].
_MAX_ABS_ACCEL_MPS2 = 1000.0


@dataclass(slots=True)
class TargetEndpointStats:
    messages_handled: int = 0
    wrong_target: int = 0
    invalid_fields: int = 0
    inputs_accepted: int = 0
    inputs_ignored: int = 0
    commands_unsupported: int = 0
    handler_errors: int = 0


class TargetEndpoint:
    """The target system's MAVLink face.

    Args:
        sysid: its system id.
        apply_acceleration: called with (a_north, a_east) [m/s^2] for each accepted input, or None when
            the behaviour takes no input (then inputs are ignored and counted).
    """

    def __init__(self, sysid: int, apply_acceleration: Callable[[float, float], None] | None) -> None:
        self.sysid = sysid
        self._apply = apply_acceleration
        self.stats = TargetEndpointStats()
        #: time_boot_ms of the latest accepted input (lockstep bookkeeping), None before the first.
        self.last_input_time_boot_ms: int | None = None
        self._rl = RateLimitedLog(_log)

    @property
    def takes_input(self) -> bool:
        return self._apply is not None

    def heartbeat(self) -> MavlinkMessage:
        return _M.MAVLink_heartbeat_message(
            _M.MAV_TYPE_GROUND_ROVER, _M.MAV_AUTOPILOT_INVALID, 0, 0, _M.MAV_STATE_ACTIVE, 3
        )

    def handle(self, msg: MavlinkMessage, now_us: int) -> list[Outgoing]:
        """Process one decoded message; returns replies (COMMAND_ACK only)."""
        self.stats.messages_handled += 1
        try:
            return self._dispatch(msg)
        except Exception as exc:  # never crash on input
            self.stats.handler_errors += 1
            self._rl.warning("target:error", "target: error handling %s: %r", msg.get_type(), exc)
            return []

    def _dispatch(self, msg: MavlinkMessage) -> list[Outgoing]:
        if not hasattr(msg, "target_system"):
            return []
        if msg.target_system not in (0, self.sysid) or getattr(msg, "target_component", 0) not in (0, 1):
            self.stats.wrong_target += 1
            return []
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self.stats.commands_unsupported += 1
            ack = _M.MAVLink_command_ack_message(
                int(msg.command), _M.MAV_RESULT_UNSUPPORTED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
            return [(1, ack)]
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target(msg)
        return []

    def _position_target(self, msg: MavlinkMessage) -> None:
        if self._apply is None:
            self.stats.inputs_ignored += 1
            self._rl.warning("target:noinput", "target: behaviour takes no input; setpoint ignored")
            return
        mask = int(msg.type_mask)
        if int(msg.coordinate_frame) != _M.MAV_FRAME_LOCAL_NED or mask & (_ACCEL_BITS | _FORCE_BIT):
            self.stats.invalid_fields += 1
            self._rl.warning(
                "target:mask",
                "target: SET_POSITION_TARGET_LOCAL_NED frame %d mask %d ignored",
                int(msg.coordinate_frame),
                mask,
            )
            return
        an, ae = float(msg.afx), float(msg.afy)
        if not (math.isfinite(an) and math.isfinite(ae)) or max(abs(an), abs(ae)) > _MAX_ABS_ACCEL_MPS2:
            self.stats.invalid_fields += 1
            self._rl.warning("target:accel", "target: bad acceleration (%r, %r) ignored", an, ae)
            return
        self._apply(an, ae)
        self.stats.inputs_accepted += 1
        t_ms = int(msg.time_boot_ms)
        self.last_input_time_boot_ms = (
            t_ms if self.last_input_time_boot_ms is None else max(t_ms, self.last_input_time_boot_ms)
        )
