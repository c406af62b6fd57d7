"""Sans-I/O MAVLink endpoint of one emulated aircraft: autopilot component 1 and camera component 100.

:class:`AircraftEndpoint` consumes decoded messages (``handle``) and the world's state at telemetry
instants (``telemetry``) and returns the messages to send, each with the component id it comes from.
It never touches a socket or a clock; the world (``autopilot_sim.world``) owns the clock, the
emulator (``autopilot_sim.emulator``) the sockets.

Wire behaviour (ArduPlane SITL-like unless the PX4 profile is chosen; see docs/INTERFACES.md):

* VFR_HUD's airspeed is equivalent airspeed (ISA density at the aircraft's altitude), as ArduPilot's.
* streams: HEARTBEAT 1 Hz, SYS_STATUS 1 Hz, GPS_RAW_INT 2 Hz, ATTITUDE 10 Hz, GLOBAL_POSITION_INT
  10 Hz, VFR_HUD 4 Hz, EXTENDED_SYS_STATE 1 Hz, SYSTEM_TIME off until requested; changed per message
  with MAV_CMD_SET_MESSAGE_INTERVAL (511; -1 disables, 0 restores the default) or per group with
  REQUEST_DATA_STREAM.
* time: every time stamp is the aircraft's own boot clock, the world clock plus ``boot_offset_us``
  (as an autopilot booted that long before the emulator started): ``time_boot_ms`` of ATTITUDE,
  GLOBAL_POSITION_INT and SYSTEM_TIME, ``time_usec`` of GPS_RAW_INT and HOME_POSITION. SYSTEM_TIME's
  ``time_unix_usec`` is the one GPS/UTC clock of the world (``unix_time_at_start_us`` + world time),
  common to all aircraft, so ``time_unix_usec - 1000 time_boot_ms`` is the aircraft's boot epoch.
* camera component 100: HEARTBEAT (MAV_TYPE_CAMERA) 1 Hz and CAMERA_TRACKING_GEO_STATUS at the camera
  rate, each right after a GLOBAL_POSITION_INT of the same instant (the world guarantees the order).
* commands (COMMAND_LONG and COMMAND_INT) are all answered with COMMAND_ACK: ARM_DISARM,
  DO_SET_MODE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE (AUTOPILOT_VERSION,
  HOME_POSITION, PROTOCOL_VERSION, any stream), REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION,
  REQUEST_PROTOCOL_VERSION, NAV_RETURN_TO_LAUNCH, DO_REPOSITION (COMMAND_INT only, as ArduPlane);
  anything else MAV_RESULT_UNSUPPORTED.
* parameters: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (PARAM_VALUE echo).
* missions: MISSION_REQUEST_LIST of any type is answered with MISSION_COUNT 0.
* SET_ATTITUDE_TARGET: see :mod:`autopilot_sim.modes` (GUIDED only for ArduPlane; no ACK).

Input is never trusted: messages for another system/component, NaN or out-of-range fields are
dropped, counted in :class:`EndpointStats` and logged at a limited rate.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from autopilot_sim.mavlink._ratelimit import RateLimitedLog
from autopilot_sim.mavlink.geo import LocalGeodetic
from autopilot_sim.mavlink.params import ParameterTable, decode_param_value, encode_param_value
from autopilot_sim.mavlink.streams import StreamScheduler
from autopilot_sim.messages import AircraftState, Detection
from autopilot_sim.modes import AttitudeSetpoint, ModeLogic, PlaneMode, Profile, euler_from_quaternion
from autopilot_sim.navigation import NavigationError, NavigationPose, true_pose
from mavlink_io import MavlinkMessage, dialect

__all__ = [
    "AUTOPILOT_COMPONENT",
    "CAMERA_COMPONENT",
    "DEFAULT_STREAM_INTERVALS_US",
    "AircraftEndpoint",
    "EndpointStats",
    "Outgoing",
]

_log = logging.getLogger("autopilot_sim.mavlink")


def equivalent_airspeed_factor(altitude_amsl_m: float) -> float:
    """EAS / TAS = sqrt(rho(h) / rho_0) in the ISA troposphere: VFR_HUD's airspeed is ArduPilot's
    equivalent airspeed (airspeed sensor or AHRS EAS estimate), while the airframe flies its true
    airspeed (ArduPlane SITL's real air is warmer than ISA: its ground speed is 6 % above VFR_HUD's
    airspeed at 584 m, ISA alone gives 3 %)."""
    h = min(max(altitude_amsl_m, -500.0), 11_000.0)
    temperature_ratio = 1.0 - 0.0065 * h / 288.15
    return math.sqrt(temperature_ratio ** (9.80665 / (287.05 * 0.0065) - 1.0))

AUTOPILOT_COMPONENT = 1
CAMERA_COMPONENT = dialect.MAV_COMP_ID_CAMERA  # 100

#: (source component, message) pairs that an endpoint asks the world to send.
Outgoing = tuple[int, MavlinkMessage]

_M = dialect
ID_HEARTBEAT = _M.MAVLINK_MSG_ID_HEARTBEAT
ID_SYS_STATUS = _M.MAVLINK_MSG_ID_SYS_STATUS
ID_GPS_RAW_INT = _M.MAVLINK_MSG_ID_GPS_RAW_INT
ID_ATTITUDE = _M.MAVLINK_MSG_ID_ATTITUDE
ID_GLOBAL_POSITION_INT = _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ID_VFR_HUD = _M.MAVLINK_MSG_ID_VFR_HUD
ID_EXTENDED_SYS_STATE = _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ID_AUTOPILOT_VERSION = _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
ID_HOME_POSITION = _M.MAVLINK_MSG_ID_HOME_POSITION
ID_PROTOCOL_VERSION = 300
ID_CAMERA_TRACKING_GEO_STATUS = _M.MAVLINK_MSG_ID_CAMERA_TRACKING_GEO_STATUS
ID_SYSTEM_TIME = _M.MAVLINK_MSG_ID_SYSTEM_TIME

#: GPS/UTC time at world time 0 by default: 2026-01-01T00:00:00Z [us since the Unix epoch].
DEFAULT_UNIX_TIME_AT_START_US = 1_767_225_600_000_000

#: Default telemetry intervals [us] of the autopilot component (ArduPlane-like rates).
DEFAULT_STREAM_INTERVALS_US: dict[int, int | None] = {
    ID_HEARTBEAT: 1_000_000,
    ID_SYS_STATUS: 1_000_000,
    ID_GPS_RAW_INT: 500_000,
    ID_ATTITUDE: 100_000,
    ID_GLOBAL_POSITION_INT: 100_000,
    ID_VFR_HUD: 250_000,
    ID_EXTENDED_SYS_STATE: 1_000_000,
    ID_SYSTEM_TIME: None,
}

# REQUEST_DATA_STREAM groups (ArduPilot's SRn_ groups) -> message ids.
_DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    _M.MAV_DATA_STREAM_EXTENDED_STATUS: (ID_SYS_STATUS, ID_GPS_RAW_INT, ID_EXTENDED_SYS_STATE),
    _M.MAV_DATA_STREAM_POSITION: (ID_GLOBAL_POSITION_INT,),
    _M.MAV_DATA_STREAM_EXTRA1: (ID_ATTITUDE,),
    _M.MAV_DATA_STREAM_EXTRA2: (ID_VFR_HUD,),
}
_DATA_STREAM_GROUPS[_M.MAV_DATA_STREAM_ALL] = tuple(
    i for ids in list(_DATA_STREAM_GROUPS.values()) for i in ids
)

# ArduPlane 4.5.7 official / PX4 v1.15.0 release: major<<24 | minor<<16 | patch<<8 | FIRMWARE_VERSION_TYPE.
_SW_VERSION = {Profile.ARDUPILOT: 0x040507FF, Profile.PX4: 0x010F00FF}
_CAPABILITIES_COMMON = (
    _M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
_CAPABILITIES = {
    Profile.ARDUPILOT: _CAPABILITIES_COMMON | _M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    Profile.PX4: _CAPABILITIES_COMMON | _M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
}
_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_GPS
    | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _M.MAV_SYS_STATUS_AHRS
)
_FORCE_DISARM_MAGIC = 21196.0

_ACCEPTED: int = int(_M.MAV_RESULT_ACCEPTED)
_FAILED: int = int(_M.MAV_RESULT_FAILED)
_UNSUPPORTED: int = int(_M.MAV_RESULT_UNSUPPORTED)
_DENIED: int = int(_M.MAV_RESULT_DENIED)
_TEMP_REJECTED: int = int(_M.MAV_RESULT_TEMPORARILY_REJECTED)


@dataclass(slots=True)
class EndpointStats:
    """Counters of one endpoint (monotonic)."""

    messages_handled: int = 0
    wrong_target: int = 0
    invalid_fields: int = 0
    setpoints_accepted: int = 0
    setpoints_ignored_mode: int = 0
    setpoints_stale: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    param_sets_refused: int = 0
    handler_errors: int = 0
    repositions: int = 0


def _finite(*values: float) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in values)


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


def _cdeg_0_36000(angle_rad: float) -> int:
    """Heading in centidegrees 0..35999 (NaN -> 0)."""
    return round(math.degrees(angle_rad) * 100.0) % 36000 if angle_rad == angle_rad else 0


class AircraftEndpoint:
    """The MAVLink face of aircraft ``sysid``: autopilot (component 1) and camera (component 100).

    Args:
        sysid: MAVLink system id of the aircraft.
        profile: ArduPlane or PX4 wire behaviour.
        modes: the aircraft's mode logic (mutated by commands and setpoints).
        params: the aircraft's parameter table.
        geodetic: NED -> WGS-84 conversion about the world origin (also HOME_POSITION).
        camera_interval_us: CAMERA_TRACKING_GEO_STATUS interval [us] (None disables).
        reject_stale_setpoints: drop SET_ATTITUDE_TARGET whose time_boot_ms is older than the latest
            one taken (lockstep determinism; off in free run, as ArduPlane has no such check).
        on_event: called with a short text for mode changes and similar events (truth/run logs).
        navigation: the aircraft's navigation error (paper eq. 5); telemetry then reports the noisy
            position, altitude and Euler angles of :meth:`NavigationError.pose` (velocities, rates
            and airspeed stay exact). None reports the truth.
        boot_offset_us: the aircraft's boot clock minus the world clock [us] (>= 0: it booted that
            long before the world started); every time stamp it sends is on its boot clock, and
            ``last_setpoint_time_boot_ms`` too (what the GCS stamped, on this aircraft's clock).
        unix_time_at_start_us: GPS/UTC time of world time 0 [us] (SYSTEM_TIME).
    """

    def __init__(
        self,
        sysid: int,
        profile: Profile,
        modes: ModeLogic,
        params: ParameterTable,
        geodetic: LocalGeodetic,
        *,
        camera_interval_us: int | None = 200_000,
        reject_stale_setpoints: bool = False,
        on_event: Callable[[str], None] | None = None,
        navigation: NavigationError | None = None,
        boot_offset_us: int = 0,
        unix_time_at_start_us: int = DEFAULT_UNIX_TIME_AT_START_US,
    ) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError("sysid must be in 1..255")
        if boot_offset_us < 0 or unix_time_at_start_us < 0:
            raise ValueError("boot offset and Unix start time must be >= 0")
        self.boot_offset_us = boot_offset_us
        self.unix_time_at_start_us = unix_time_at_start_us
        self.sysid = sysid
        self.profile = profile
        self.modes = modes
        self.params = params
        self.geodetic = geodetic
        self.stats = EndpointStats()
        self.streams = StreamScheduler(DEFAULT_STREAM_INTERVALS_US)
        self.camera_streams = StreamScheduler(
            {ID_HEARTBEAT: 1_000_000, ID_CAMERA_TRACKING_GEO_STATUS: camera_interval_us}
        )
        self.reject_stale_setpoints = reject_stale_setpoints
        #: time_boot_ms of the latest SET_ATTITUDE_TARGET the vehicle took (lockstep bookkeeping).
        self.last_setpoint_time_boot_ms: int | None = None
        self.last_gcs_heartbeat_us: int | None = None
        self._on_event = on_event
        self._rl = RateLimitedLog(_log)
        self.navigation = navigation

    # -- helpers ---------------------------------------------------------------------------------
    def report_event(self, text: str) -> None:
        """Pass a short event text (mode change, arming, parameter set...) to ``on_event``."""
        if self._on_event is not None:
            self._on_event(text)

    def _reject(self, counter: str, key: str, message: str, *args: object) -> None:
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self._rl.warning(f"{self.sysid}:{key}", "aircraft %d: " + message, self.sysid, *args)

    def _addressed_component(self, msg: MavlinkMessage) -> int | None:
        """Component the message is for (0 = broadcast), or None if it is not for this system."""
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.sysid):
            return None
        tc = getattr(msg, "target_component", 0)
        if tc not in (0, AUTOPILOT_COMPONENT, CAMERA_COMPONENT):
            return None
        return int(tc)

    # -- inbound ---------------------------------------------------------------------------------
    def handle(self, msg: MavlinkMessage, now_us: int, state: AircraftState) -> list[Outgoing]:
        """Process one decoded message at world time ``now_us``; returns the replies."""
        self.stats.messages_handled += 1
        try:
            return self._dispatch(msg, now_us, state)
        except Exception as exc:  # the emulator must never crash on input
            self.stats.handler_errors += 1
            self._rl.warning(
                f"{self.sysid}:error", "aircraft %d: error handling %s: %r", self.sysid, msg.get_type(), exc
            )
            return []

    def _dispatch(self, msg: MavlinkMessage, now_us: int, state: AircraftState) -> list[Outgoing]:
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.type == _M.MAV_TYPE_GCS:
                self.last_gcs_heartbeat_us = now_us
            return []
        if not hasattr(msg, "target_system"):
            return []  # telemetry of other systems, RADIO_STATUS, ...: not for us
        comp = self._addressed_component(msg)
        if comp is None:
            self.stats.wrong_target += 1
            return []
        if comp == CAMERA_COMPONENT:
            return self._camera_dispatch(msg, mtype, now_us)
        if mtype == "SET_ATTITUDE_TARGET":
            self._set_attitude_target(msg, now_us)
            return []
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            return self._command(msg, now_us, state)
        if mtype == "SET_MODE":
            return self._set_mode_message(msg, now_us, state)
        if mtype == "PARAM_REQUEST_LIST":
            return [(AUTOPILOT_COMPONENT, self._param_value(i)) for i in range(len(self.params))]
        if mtype == "PARAM_REQUEST_READ":
            return self._param_read(msg)
        if mtype == "PARAM_SET":
            return self._param_set(msg)
        if mtype == "REQUEST_DATA_STREAM":
            self._request_data_stream(msg, now_us)
            return []
        if mtype in (
            "MISSION_REQUEST_LIST",
            "MISSION_REQUEST_INT",
            "MISSION_REQUEST",
            "MISSION_COUNT",
            "MISSION_CLEAR_ALL",
        ):
            return self._mission(msg, mtype)
        return []

    # -- SET_ATTITUDE_TARGET -----------------------------------------------------------------------
    def _set_attitude_target(self, msg: MavlinkMessage, now_us: int) -> None:
        q = tuple(float(x) for x in msg.q)
        if len(q) != 4 or not _finite(*q):
            self._reject("invalid_fields", "att-q", "SET_ATTITUDE_TARGET with non-finite q dropped")
            return
        euler = euler_from_quaternion((q[0], q[1], q[2], q[3]))
        if euler is None:
            self._reject("invalid_fields", "att-q0", "SET_ATTITUDE_TARGET with a zero quaternion dropped")
            return
        thrust = float(msg.thrust)
        type_mask = int(msg.type_mask) & 0xFF
        if not (type_mask & 0b01000000) and not (_finite(thrust) and -1.0 <= thrust <= 1.0):
            self._reject(
                "invalid_fields", "att-thrust", "SET_ATTITUDE_TARGET with bad thrust %r dropped", thrust
            )
            return
        t_ms = int(msg.time_boot_ms)
        if (
            self.reject_stale_setpoints
            and self.last_setpoint_time_boot_ms is not None
            and t_ms < self.last_setpoint_time_boot_ms
        ):
            self.stats.setpoints_stale += 1
            return
        sp = AttitudeSetpoint(type_mask, euler[0], euler[1], euler[2], thrust if _finite(thrust) else 0.0)
        if self.modes.attitude_target(sp, now_us * 1e-6):
            self.stats.setpoints_accepted += 1
            if self.modes.is_externally_steered or self.profile is Profile.PX4:
                self.last_setpoint_time_boot_ms = (
                    t_ms
                    if self.last_setpoint_time_boot_ms is None
                    else max(t_ms, self.last_setpoint_time_boot_ms)
                )
        else:
            self._reject(
                "setpoints_ignored_mode",
                "att-mode",
                "SET_ATTITUDE_TARGET ignored in mode %s",
                self.modes.mode_name,
            )

    # -- commands --------------------------------------------------------------------------------
    def _ack(
        self, msg: MavlinkMessage, command: int, result: int, component: int = AUTOPILOT_COMPONENT
    ) -> Outgoing:
        ack = _M.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return (component, ack)

    def _command(self, msg: MavlinkMessage, now_us: int, state: AircraftState) -> list[Outgoing]:
        self.stats.commands += 1
        cmd = int(msg.command)
        p = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)]
        if msg.get_type() == "COMMAND_LONG":
            p += [float(msg.param5), float(msg.param6), float(msg.param7)]
        else:
            p += [float(msg.x), float(msg.y), float(msg.z)]
        out: list[Outgoing] = []
        if cmd == _M.MAV_CMD_DO_REPOSITION and msg.get_type() == "COMMAND_INT":
            result = self._do_reposition(msg, now_us, state)
        else:
            result = self._run_command(cmd, p, now_us, state, out)
        if result == _UNSUPPORTED:
            self.stats.commands_unsupported += 1
        return [self._ack(msg, cmd, result), *out]

    def _run_command(
        self, cmd: int, p: list[float], now_us: int, state: AircraftState, extra: list[Outgoing]
    ) -> int:
        if cmd == _M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not _finite(p[0], p[1]):
                return _DENIED
            if p[0] == 1.0:
                self.modes.armed = True
                self.report_event("armed")
                return _ACCEPTED
            if p[0] == 0.0:
                # ArduPlane refuses a MAVLink disarm in flight unless forced with the magic number.
                if p[1] != _FORCE_DISARM_MAGIC:
                    return _FAILED
                self.modes.armed = False
                self.report_event("disarmed (forced)")
                return _ACCEPTED
            return _DENIED
        if cmd == _M.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(p[0], p[1], p[2], now_us, state)
        if cmd == _M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ok = (
                self.modes.set_plane_mode(PlaneMode.RTL, state)
                if self.profile is Profile.ARDUPILOT
                else self.modes.set_px4_mode(4, 5, state, now_us * 1e-6)
            )
            if ok:
                self.report_event(f"mode {self.modes.mode_name}")
            return _ACCEPTED if ok else _FAILED
        if cmd == _M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(self.streams, p[0], p[1], now_us)
        if cmd == _M.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not _finite(p[0]) or int(p[0]) not in self.streams.message_ids:
                return _FAILED
            iv = self.streams.interval(int(p[0]))
            extra.append((AUTOPILOT_COMPONENT, _M.MAVLink_message_interval_message(int(p[0]), iv or -1)))
            return _ACCEPTED
        if cmd == _M.MAV_CMD_REQUEST_MESSAGE:
            if not _finite(p[0]) or not 0 <= p[0] < 2**24:
                return _FAILED
            m = self._one_shot(int(p[0]), now_us, state)
            if m is None:
                return _FAILED
            extra.append((AUTOPILOT_COMPONENT, m))
            return _ACCEPTED
        if cmd == _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra.append((AUTOPILOT_COMPONENT, self.autopilot_version()))
            return _ACCEPTED
        if cmd == _M.MAV_CMD_GET_HOME_POSITION:
            extra.append((AUTOPILOT_COMPONENT, self.home_position(now_us)))
            return _ACCEPTED
        if cmd == _M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            m = self._one_shot(ID_PROTOCOL_VERSION, now_us, state)
            if m is None:
                return _UNSUPPORTED
            extra.append((AUTOPILOT_COMPONENT, m))
            return _ACCEPTED
        return _UNSUPPORTED

    def _do_reposition(self, msg: MavlinkMessage, now_us: int, state: AircraftState) -> int:
        """MAV_CMD_DO_REPOSITION as COMMAND_INT (see :mod:`autopilot_sim.modes`): lat/lon in degE7,
        altitude by frame (GLOBAL: AMSL; GLOBAL_RELATIVE_ALT: above home, which is the origin)."""
        if self.profile is not Profile.ARDUPILOT:
            return _UNSUPPORTED
        # param1 (ground speed) is not used by fixed-wing GUIDED
        p2, p3, p4, z = float(msg.param2), float(msg.param3), float(msg.param4), float(msg.z)
        lat, lon = int(msg.x) * 1e-7, int(msg.y) * 1e-7
        frame = int(msg.frame)
        absolute = (_M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT)
        relative = (_M.MAV_FRAME_GLOBAL_RELATIVE_ALT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if (
            not _finite(z)
            or (int(msg.x) == 0 and int(msg.y) == 0)
            or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0)
            or frame not in absolute + relative
        ):
            return _DENIED
        altitude = z - self.geodetic.origin.alt_m if frame in absolute else z
        if math.isfinite(p2) and int(p2) & _M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            if self.modes.mode_name != "GUIDED" and not self.modes.set_plane_mode(PlaneMode.GUIDED, state):
                return _FAILED
            self.report_event(f"mode {self.modes.mode_name}")
        north, east, _ = self.geodetic.to_ned(lat, lon, self.geodetic.origin.alt_m)
        radius = p3 if math.isfinite(p3) and p3 > 0.0 else None
        clockwise = not (math.isfinite(p4) and p4 != 0.0)
        if not self.modes.reposition_guided(north, east, altitude, radius, clockwise):
            return _FAILED
        self.stats.repositions += 1
        return _ACCEPTED

    def _do_set_mode(self, base: float, custom: float, sub: float, now_us: int, state: AircraftState) -> int:
        if not _finite(base, custom, sub) or not 0 <= custom < 2**31:
            return _DENIED
        if not int(base) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _FAILED
        before = self.modes.mode_name
        if self.profile is Profile.ARDUPILOT:
            ok = self.modes.set_plane_mode(int(custom), state)
        else:
            ok = self.modes.set_px4_mode(int(custom), int(sub), state, now_us * 1e-6)
            if not ok and int(custom) == 6:
                return _TEMP_REJECTED  # OFFBOARD without a live setpoint stream
        if ok and self.modes.mode_name != before:
            self.report_event(f"mode {self.modes.mode_name}")
        return _ACCEPTED if ok else _FAILED

    def _set_mode_message(self, msg: MavlinkMessage, now_us: int, state: AircraftState) -> list[Outgoing]:
        custom = int(msg.custom_mode)
        if self.profile is Profile.PX4:
            main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
            result = self._do_set_mode(float(msg.base_mode), float(main), float(sub), now_us, state)
        else:
            result = self._do_set_mode(float(msg.base_mode), float(custom), 0.0, now_us, state)
        return [self._ack(msg, _M.MAVLINK_MSG_ID_SET_MODE, result)]

    def _set_message_interval(
        self, streams: StreamScheduler, msg_id_f: float, interval_f: float, now_us: int
    ) -> int:
        if not _finite(msg_id_f, interval_f):
            return _DENIED
        msg_id = int(msg_id_f)
        if msg_id not in streams.message_ids:
            return _FAILED
        if interval_f == -1.0:
            streams.set_interval(msg_id, None, now_us)
        elif interval_f == 0.0:
            streams.set_interval(msg_id, streams.default_interval(msg_id), now_us)
        elif 1_000.0 <= interval_f <= 100_000_000.0:  # 1 ms .. 100 s
            streams.set_interval(msg_id, int(interval_f), now_us)
        else:
            return _DENIED
        return _ACCEPTED

    def _request_data_stream(self, msg: MavlinkMessage, now_us: int) -> None:
        ids = _DATA_STREAM_GROUPS.get(int(msg.req_stream_id))
        if ids is None:
            return
        rate = int(msg.req_message_rate)
        for msg_id in ids:
            if not msg.start_stop or rate <= 0:
                self.streams.set_interval(msg_id, None, now_us)
            else:
                self.streams.set_interval(msg_id, max(1_000_000 // min(rate, 1000), 1000), now_us)

    # -- parameters ------------------------------------------------------------------------------
    def _param_value(self, index: int) -> MavlinkMessage:
        found = self.params.lookup(index=index)
        assert found is not None  # internal: index always from the table's own range
        i, spec, value = found
        return _M.MAVLink_param_value_message(
            spec.name.encode("ascii"),
            encode_param_value(value, spec.param_type, self.params.bytewise),
            spec.param_type,
            len(self.params),
            i,
        )

    def _param_read(self, msg: MavlinkMessage) -> list[Outgoing]:
        name = _param_name(msg.param_id)
        found = self.params.lookup(
            name=name if int(msg.param_index) < 0 else None, index=int(msg.param_index)
        )
        if found is None:
            self._reject(
                "invalid_fields",
                "param-read",
                "PARAM_REQUEST_READ of unknown %r/%d",
                name,
                int(msg.param_index),
            )
            return []
        return [(AUTOPILOT_COMPONENT, self._param_value(found[0]))]

    def _param_set(self, msg: MavlinkMessage) -> list[Outgoing]:
        name = _param_name(msg.param_id)
        found = self.params.lookup(name=name)
        if found is None or not name:
            self._reject("param_sets_refused", "param-set-unknown", "PARAM_SET of unknown %r", name)
            return []
        i, spec, _ = found
        raw = float(msg.param_value)
        value = decode_param_value(raw, spec.param_type, self.params.bytewise) if _finite(raw) else math.nan
        if self.params.set(name, value):
            self.modes.set_params(self.params.mode_params())
            self.report_event(f"param {name}={self.params.get(name):g}")
        else:
            self._reject("param_sets_refused", "param-set", "PARAM_SET %s=%r refused", name, raw)
        return [(AUTOPILOT_COMPONENT, self._param_value(i))]

    # -- missions --------------------------------------------------------------------------------
    def _mission(self, msg: MavlinkMessage, mtype: str) -> list[Outgoing]:
        mission_type = int(getattr(msg, "mission_type", 0))
        src_s, src_c = msg.get_srcSystem(), msg.get_srcComponent()
        if mtype == "MISSION_REQUEST_LIST":
            return [(AUTOPILOT_COMPONENT, _M.MAVLink_mission_count_message(src_s, src_c, 0, mission_type))]
        if mtype == "MISSION_CLEAR_ALL" or (mtype == "MISSION_COUNT" and int(msg.count) == 0):
            result = _M.MAV_MISSION_ACCEPTED
        elif mtype == "MISSION_COUNT":
            result = _M.MAV_MISSION_UNSUPPORTED
        else:
            result = _M.MAV_MISSION_INVALID_SEQUENCE
        return [(AUTOPILOT_COMPONENT, _M.MAVLink_mission_ack_message(src_s, src_c, result, mission_type))]

    # -- camera component ------------------------------------------------------------------------
    def _camera_dispatch(self, msg: MavlinkMessage, mtype: str, now_us: int) -> list[Outgoing]:
        if mtype not in ("COMMAND_LONG", "COMMAND_INT"):
            return []
        self.stats.commands += 1
        cmd = int(msg.command)
        result = _UNSUPPORTED
        if cmd == _M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(
                self.camera_streams, float(msg.param1), float(msg.param2), now_us
            )
        if result == _UNSUPPORTED:
            self.stats.commands_unsupported += 1
        return [self._ack(msg, cmd, result, CAMERA_COMPONENT)]

    # -- outbound --------------------------------------------------------------------------------
    def heartbeat(self) -> MavlinkMessage:
        """The autopilot's HEARTBEAT (type, autopilot, base_mode with the armed flag, custom_mode)."""
        base = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        base |= _M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.modes.armed:
            base |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        autopilot = (
            _M.MAV_AUTOPILOT_ARDUPILOTMEGA if self.profile is Profile.ARDUPILOT else _M.MAV_AUTOPILOT_PX4
        )
        return _M.MAVLink_heartbeat_message(
            _M.MAV_TYPE_FIXED_WING, autopilot, base, self.modes.custom_mode, _M.MAV_STATE_ACTIVE, 3
        )

    def autopilot_version(self) -> MavlinkMessage:
        """AUTOPILOT_VERSION (capabilities, a release version per profile, a uid from the sysid)."""
        return _M.MAVLink_autopilot_version_message(
            _CAPABILITIES[self.profile],
            _SW_VERSION[self.profile],
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x5EED0000 + self.sysid,
        )

    def home_position(self, now_us: int) -> MavlinkMessage:
        """HOME_POSITION = the world origin (docs/INTERFACES.md section 1)."""
        o = self.geodetic.origin
        return _M.MAVLink_home_position_message(
            round(o.lat_deg * 1e7),
            round(o.lon_deg * 1e7),
            round(o.alt_m * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.boot_time_us(now_us),
        )

    def boot_time_us(self, now_us: int) -> int:
        """This aircraft's boot clock at world time ``now_us`` [us]."""
        return now_us + self.boot_offset_us

    def boot_time_ms(self, now_us: int) -> int:
        """This aircraft's ``time_boot_ms`` at world time ``now_us`` (uint32, wraps after 49.7 days)."""
        return (self.boot_time_us(now_us) // 1000) & 0xFFFFFFFF

    def _one_shot(self, msg_id: int, now_us: int, state: AircraftState) -> MavlinkMessage | None:
        if msg_id == ID_AUTOPILOT_VERSION:
            return self.autopilot_version()
        if msg_id == ID_HOME_POSITION:
            return self.home_position(now_us)
        if msg_id == ID_PROTOCOL_VERSION:
            make = getattr(_M, "MAVLink_protocol_version_message", None)
            return None if make is None else make(200, 100, 200, [0] * 8, [0] * 8)
        if msg_id in self.streams.message_ids:
            return self.build(msg_id, now_us, state)
        return None

    def reported_pose(self, state: AircraftState, now_us: int) -> NavigationPose:
        """The pose this aircraft reports at ``now_us``: truth plus its navigation error, if any."""
        nav = self.navigation
        return true_pose(state) if nav is None else nav.pose(state, now_us)

    def telemetry(self, now_us: int, state: AircraftState, *, force: tuple[int, ...] = ()) -> list[Outgoing]:
        """Autopilot messages due at ``now_us`` plus the ``force``d ids (each at most once)."""
        ids = self.streams.due(now_us)
        for f in force:
            if f not in ids:
                ids.append(f)
        if not ids:
            return []
        pose = self.reported_pose(state, now_us)
        return [(AUTOPILOT_COMPONENT, self.build(i, now_us, state, pose)) for i in ids]

    def build(
        self, msg_id: int, now_us: int, state: AircraftState, pose: NavigationPose | None = None
    ) -> MavlinkMessage:
        """One telemetry message of ``state`` at world time ``now_us``, stamped on the boot clock.

        Position, altitude, Euler angles and yaw-derived headings come from ``pose`` (default:
        :meth:`reported_pose`); velocities, body rates, airspeed and throttle from ``state``.
        """
        t_ms = self.boot_time_ms(now_us)
        if msg_id == ID_HEARTBEAT:
            return self.heartbeat()
        if msg_id == ID_SYS_STATUS:
            return _M.MAVLink_sys_status_message(
                _SENSORS, _SENSORS, _SENSORS, 150, 12600, 800, 90, 0, 0, 0, 0, 0, 0
            )
        if msg_id == ID_EXTENDED_SYS_STATE:
            return _M.MAVLink_extended_sys_state_message(
                _M.MAV_VTOL_STATE_UNDEFINED, _M.MAV_LANDED_STATE_IN_AIR
            )
        if msg_id == ID_SYSTEM_TIME:
            return _M.MAVLink_system_time_message(self.unix_time_at_start_us + now_us, t_ms)
        if pose is None:
            pose = self.reported_pose(state, now_us)
        if msg_id == ID_ATTITUDE:
            return _M.MAVLink_attitude_message(
                t_ms,
                pose.roll_rad,
                pose.pitch_rad,
                pose.yaw_rad,
                state.p_radps,
                state.q_radps,
                state.r_radps,
            )
        if msg_id == ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.geodetic.to_geodetic(pose.north_m, pose.east_m, pose.down_m)
            return _M.MAVLink_global_position_int_message(
                t_ms,
                _int32(lat * 1e7),
                _int32(lon * 1e7),
                _int32(alt * 1000.0),
                _int32(-pose.down_m * 1000.0),
                _int16(state.v_north_mps * 100.0),
                _int16(state.v_east_mps * 100.0),
                _int16(state.v_down_mps * 100.0),
                _cdeg_0_36000(pose.yaw_rad),
            )
        if msg_id == ID_GPS_RAW_INT:
            lat, lon, alt = self.geodetic.to_geodetic(pose.north_m, pose.east_m, pose.down_m)
            return _M.MAVLink_gps_raw_int_message(
                self.boot_time_us(now_us),
                _M.GPS_FIX_TYPE_3D_FIX,
                _int32(lat * 1e7),
                _int32(lon * 1e7),
                _int32(alt * 1000.0),
                121,
                200,
                _uint16_speed(state.groundspeed_mps * 100.0),
                _cdeg_0_36000(state.course_rad),
                12,
            )
        if msg_id == ID_VFR_HUD:
            alt_amsl = self.geodetic.origin.alt_m - pose.down_m
            return _M.MAVLink_vfr_hud_message(
                state.airspeed_mps * equivalent_airspeed_factor(alt_amsl),
                state.groundspeed_mps,
                round(math.degrees(pose.yaw_rad)) % 360,
                max(0, min(100, round(state.throttle * 100.0))),
                alt_amsl,
                -state.v_down_mps,
            )
        raise KeyError(msg_id)

    # -- camera outbound -------------------------------------------------------------------------
    def camera_heartbeat(self) -> MavlinkMessage:
        return _M.MAVLink_heartbeat_message(
            _M.MAV_TYPE_CAMERA, _M.MAV_AUTOPILOT_INVALID, 0, 0, _M.MAV_STATE_ACTIVE, 3
        )

    def camera_due(self, now_us: int) -> tuple[bool, bool]:
        """(camera HEARTBEAT due, detection due) at ``now_us``."""
        due = self.camera_streams.due(now_us)
        return ID_HEARTBEAT in due, ID_CAMERA_TRACKING_GEO_STATUS in due

    def tracking_status(self, detection: Detection, h_acc_m: float = math.nan) -> MavlinkMessage:
        """CAMERA_TRACKING_GEO_STATUS of one geolocation (docs/INTERFACES.md section 1)."""
        lat, lon, alt = self.geodetic.to_geodetic(detection.north_m, detection.east_m, detection.down_m)
        nan = math.nan
        return _M.MAVLink_camera_tracking_geo_status_message(
            _M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
            round(lat * 1e7),
            round(lon * 1e7),
            alt,
            h_acc_m,
            nan,
            nan,
            nan,
            nan,
            nan,
            detection.range_m,
            nan,
            nan,
            0,
        )


def _int16(x: float) -> int:
    """Nearest int16 (saturated; NaN -> 0): MAVLink velocity fields [cm/s]."""
    return max(-32768, min(32767, round(x))) if x == x else 0


def _int32(x: float) -> int:
    """Nearest int32 (saturated; NaN -> 0): lat/lon [degE7] and altitude [mm] fields."""
    return max(-2147483648, min(2147483647, round(x))) if x == x else 0


def _uint16_speed(x: float) -> int:
    """Nearest uint16 below UINT16_MAX (= unknown; NaN -> 0): GPS_RAW_INT ground speed [cm/s]."""
    return max(0, min(65534, round(x))) if x == x else 0
