"""Autopilot profiles and the setpoint messages the daemon streams (docs/INTERFACES.md section 1).

ArduPlane: GUIDED (custom_mode 15), SET_ATTITUDE_TARGET with type_mask 198 (roll only; TECS keeps
pitch and throttle; each forced axis holds 3 s after the last message, then guided loiter).
PX4: OFFBOARD (main mode 6), attitude + thrust (type_mask 7: body rates ignored), which needs a
setpoint stream for > 1 s before the mode switch is accepted.

Angles here are MAVLink's (positive roll = right wing down); the paper-frame conversion lives in
:mod:`gcs.frames` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs.config import SetpointConfig
from gcs.frames import quaternion_from_euler
from mavlink_io import MavlinkMessage, dialect

__all__ = [
    "ARDUPILOT",
    "ARDUPILOT_ROLL_ONLY_TYPE_MASK",
    "EVASIVE_ACCEL_TYPE_MASK",
    "PX4",
    "PX4_ATTITUDE_THRUST_TYPE_MASK",
    "AutopilotProfile",
    "SetpointStreamer",
    "attitude_setpoint",
    "guided_reposition",
    "lockstep_ack",
    "profile_named",
    "target_acceleration_setpoint",
]

#: ignore body roll/pitch/yaw rate? no: bits 1 (pitch rate), 2 (yaw rate), 6 (throttle), 7 (attitude).
ARDUPILOT_ROLL_ONLY_TYPE_MASK = 0b11000110
#: ignore the three body rates; attitude and thrust used.
PX4_ATTITUDE_THRUST_TYPE_MASK = 0b00000111
#: SET_POSITION_TARGET_LOCAL_NED: ignore position, velocity, yaw, yaw rate: acceleration only.
EVASIVE_ACCEL_TYPE_MASK = 0b110000111111


def guided_reposition(sysid: int, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> MavlinkMessage:
    """MAV_CMD_DO_REPOSITION as COMMAND_INT: move ArduPlane's guided loiter point (its own navigation
    when no axis is forced) to a WGS-84 point at an altitude AMSL (MAV_FRAME_GLOBAL).

    ArduPlane (GCS_MAVLink_Plane.cpp ``handle_command_int_do_reposition``) accepts it in GUIDED
    only unless param2 asks for a mode change (0 here: an operator's mode is never undone by it),
    does not re-enter GUIDED (so a roll-only SET_ATTITUDE_TARGET override and its 3 s hold go on),
    and loads the point as the guided waypoint: the loiter centre, and the altitude TECS holds.
    param3 0 keeps the loiter radius, param4 0 loiters clockwise (its default direction)."""
    return dialect.MAVLink_command_int_message(
        sysid,
        1,
        dialect.MAV_FRAME_GLOBAL,
        dialect.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1.0,  # ground speed: default
        0.0,  # flags: no mode change
        0.0,  # loiter radius: unchanged
        0.0,  # clockwise
        round(lat_deg * 1e7),
        round(lon_deg * 1e7),
        float(alt_amsl_m),
    )


@dataclass(frozen=True, slots=True)
class AutopilotProfile:
    """How one autopilot family is put under our control and commanded.

    Attributes:
        name: ``ardupilot`` or ``px4``.
        control_mode: DO_SET_MODE (param1 = 1, param2, param3) arguments of the mode we fly in.
        loiter_mode, rtl_mode: DO_SET_MODE arguments of the fall-back modes.
        type_mask: SET_ATTITUDE_TARGET type_mask.
        needs_prestream: setpoints must stream before the mode switch (PX4 OFFBOARD).
        handover_modes: the modes (DO_SET_MODE param2, param3) out of which the daemon takes an
            aircraft without an operator: the autopilot's own navigation (loiter, circle, mission,
            return) and the control mode itself. Never a take-off or landing, nor a mode in which a
            pilot flies (MANUAL, FBWA, ...): there only an operator ``engage`` hands it over.
    """

    name: str
    control_mode: tuple[int, int]
    loiter_mode: tuple[int, int]
    rtl_mode: tuple[int, int]
    type_mask: int
    needs_prestream: bool
    handover_modes: tuple[tuple[int, int], ...]

    def mode_matches(self, custom_mode: int, mode: tuple[int, int]) -> bool:
        """Whether a HEARTBEAT's custom_mode is the DO_SET_MODE ``mode`` (param2, param3)."""
        if self.name == "px4":
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            return main == mode[0] and (mode[1] == 0 or sub == mode[1])
        return custom_mode == mode[0]

    def in_control_mode(self, custom_mode: int) -> bool:
        return self.mode_matches(custom_mode, self.control_mode)

    def may_take_over(self, custom_mode: int) -> bool:
        """Whether the daemon may request its control mode, unasked, from ``custom_mode``."""
        return any(self.mode_matches(custom_mode, mode) for mode in self.handover_modes)


#: ArduPlane: CIRCLE 1, AUTO 10, RTL 11, LOITER 12, GUIDED 15 (not TAKEOFF 13, QLAND, MANUAL, FBWA ...).
ARDUPILOT = AutopilotProfile(
    "ardupilot", (15, 0), (12, 0), (11, 0), ARDUPILOT_ROLL_ONLY_TYPE_MASK, False,
    ((1, 0), (10, 0), (11, 0), (12, 0), (15, 0)),
)
#: PX4 (main, sub): AUTO.LOITER (4, 3), AUTO.MISSION (4, 4), AUTO.RTL (4, 5), OFFBOARD (6) (not
#: AUTO.TAKEOFF (4, 2), AUTO.LAND (4, 6), MANUAL, POSCTL ...).
PX4 = AutopilotProfile(
    "px4", (6, 0), (4, 3), (4, 5), PX4_ATTITUDE_THRUST_TYPE_MASK, True,
    ((4, 3), (4, 4), (4, 5), (6, 0)),
)


def profile_named(name: str) -> AutopilotProfile:
    return {"ardupilot": ARDUPILOT, "px4": PX4}[name]


def attitude_setpoint(
    profile: AutopilotProfile,
    target_system: int,
    roll_cmd_mav_rad: float,
    time_boot_ms: int,
    config: SetpointConfig,
    yaw_mav_rad: float = 0.0,
) -> MavlinkMessage:
    """SET_ATTITUDE_TARGET for component 1 of ``target_system`` (roll in the MAVLink convention)."""
    if profile.name == "px4":
        q = quaternion_from_euler(roll_cmd_mav_rad, math.radians(config.px4_pitch_deg), yaw_mav_rad)
        thrust = config.px4_thrust
    else:
        q = quaternion_from_euler(roll_cmd_mav_rad, 0.0, 0.0)
        thrust = 0.0
    return dialect.MAVLink_set_attitude_target_message(
        time_boot_ms & 0xFFFFFFFF, target_system, 1, profile.type_mask, list(q), 0.0, 0.0, 0.0, thrust
    )


def target_acceleration_setpoint(
    target_system: int, accel_north_mps2: float, accel_east_mps2: float, time_boot_ms: int
) -> MavlinkMessage:
    """SET_POSITION_TARGET_LOCAL_NED carrying an acceleration (evasive target, experiments only)."""
    return dialect.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF,
        target_system,
        1,
        dialect.MAV_FRAME_LOCAL_NED,
        EVASIVE_ACCEL_TYPE_MASK,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        accel_north_mps2,
        accel_east_mps2,
        0.0,
        0.0,
        0.0,
    )


#: NAMED_VALUE_INT name of a tick acknowledgement (docs/INTERFACES.md section 2).
LOCKSTEP_ACK_NAME = b"LOCKSTEP"


def lockstep_ack(time_boot_ms: int, tick: int) -> MavlinkMessage:
    """A tick acknowledgement for an emulator in acknowledged lockstep (``[link] lockstep_acks``): tick
    ``tick`` (the instant ``time_boot_ms`` on the receiver's clock) is handled and its setpoints were
    sent before this; the commands it decided follow, and so act at the next tick."""
    return dialect.MAVLink_named_value_int_message(time_boot_ms & 0xFFFFFFFF, LOCKSTEP_ACK_NAME, tick)


class SetpointStreamer:
    """Which aircraft get which roll setpoint, and when a repetition is due (vehicle time).

    Pure bookkeeping: the daemon asks :meth:`due` with the vehicle time of new telemetry and sends
    what it returns. A repetition carries the command's own tick stamp, so it never answers a later
    lockstep tick than the one it was planned for.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_ms = 1000.0 / rate_hz
        self._commands: dict[int, tuple[float, int]] = {}
        self._last_sent_ms: dict[int, float] = {}

    def set(self, sysid: int, roll_cmd_mav_rad: float, tick_time_ms: int) -> None:
        """Start (or update) streaming ``roll_cmd_mav_rad`` stamped ``tick_time_ms`` to ``sysid``."""
        self._commands[sysid] = (roll_cmd_mav_rad, tick_time_ms)
        self._last_sent_ms[sysid] = float(tick_time_ms)

    def stop(self, sysid: int) -> None:
        self._commands.pop(sysid, None)
        self._last_sent_ms.pop(sysid, None)

    def stop_all(self) -> None:
        self._commands.clear()
        self._last_sent_ms.clear()

    def command(self, sysid: int) -> tuple[float, int] | None:
        """(roll_cmd_mav_rad, stamp_ms) being streamed to ``sysid``, if any."""
        return self._commands.get(sysid)

    @property
    def sysids(self) -> tuple[int, ...]:
        return tuple(self._commands)

    def due(self, sysid: int, vehicle_time_ms: int) -> tuple[float, int] | None:
        """The command to repeat now for ``sysid`` at ``vehicle_time_ms``, or None."""
        cmd = self._commands.get(sysid)
        if cmd is None:
            return None
        last = self._last_sent_ms.get(sysid, -math.inf)
        if vehicle_time_ms < last:  # vehicle clock went back (reboot): restart the schedule
            self._last_sent_ms[sysid] = float(vehicle_time_ms)
            return None
        if vehicle_time_ms - last + 1e-6 >= self.period_ms:
            # keep the phase: advance by whole periods
            steps = math.floor((vehicle_time_ms - last + 1e-6) / self.period_ms)
            self._last_sent_ms[sysid] = last + steps * self.period_ms
            return cmd
        return None
