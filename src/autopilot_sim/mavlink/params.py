"""The vehicle's parameter table (PARAM_* protocol) in ArduPlane or PX4 flavour.

A fixed, ordered table: index and count never change during a run, so PARAM_VALUE's
``param_index`` / ``param_count`` are consistent for QGC-style full-list downloads. Names are at most
16 characters (the MAVLink field width). ArduPilot sends every value as a float (MAV_PARAM_TYPE_REAL32
or the int type with the value cast to float); PX4 encodes INT32 parameters byte-wise (the int's bytes
reinterpreted as a float: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE). A PARAM_SET outside a
parameter's range, of a read-only parameter, or with a non-finite value, is refused (the current value
is echoed so the sender sees it unchanged).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass

from autopilot_sim.modes import ModeParams, Profile

__all__ = ["ParamSpec", "ParameterTable", "decode_param_value", "encode_param_value"]

# MAV_PARAM_TYPE values.
PARAM_UINT8 = 1
PARAM_INT8 = 2
PARAM_INT16 = 4
PARAM_INT32 = 6
PARAM_REAL32 = 9


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name, MAV_PARAM_TYPE, default, allowed range, writability."""

    name: str
    param_type: int
    default: float
    minimum: float
    maximum: float
    writable: bool = True


def encode_param_value(value: float, param_type: int, bytewise: bool) -> float:
    """The float that goes in PARAM_VALUE.param_value for ``value`` of ``param_type``."""
    if bytewise and param_type != PARAM_REAL32:
        packed: float = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return packed
    return float(value)


def decode_param_value(raw: float, param_type: int, bytewise: bool) -> float:
    """Inverse of :func:`encode_param_value` (for PARAM_SET)."""
    if bytewise and param_type != PARAM_REAL32:
        as_int: int = struct.unpack("<i", struct.pack("<f", raw))[0]
        return float(as_int)
    return float(raw)


def _ardupilot_specs(sysid: int, mode_params: ModeParams, camera_rate_hz: float) -> list[ParamSpec]:
    mp = mode_params
    roll_deg = math.degrees(mp.roll_limit_rad)
    r, i8, i16, i32 = PARAM_REAL32, PARAM_INT8, PARAM_INT16, PARAM_INT32
    return [
        ParamSpec("SYSID_THISMAV", i16, sysid, 1, 255, writable=False),
        ParamSpec("SYSID_MYGCS", i16, 255, 1, 255),
        ParamSpec("FORMAT_VERSION", i16, 13, 0, 32767, writable=False),
        ParamSpec("ROLL_LIMIT_DEG", r, roll_deg, 5, 85),
        ParamSpec("PTCH_LIM_MAX_DEG", r, math.degrees(mp.pitch_max_rad), 0, 90),
        ParamSpec("PTCH_LIM_MIN_DEG", r, math.degrees(mp.pitch_min_rad), -90, 0),
        ParamSpec("AIRSPEED_CRUISE", r, mp.cruise_airspeed_mps, 5, 50),
        ParamSpec("TRIM_ARSPD_CM", i32, round(mp.cruise_airspeed_mps * 100), 500, 5000),
        ParamSpec("AIRSPEED_MIN", i16, 10, 5, 50),
        ParamSpec("AIRSPEED_MAX", i16, 22, 5, 100),
        ParamSpec("TRIM_THROTTLE", i8, round(mp.trim_throttle * 100), 0, 100),
        ParamSpec("THR_MAX", i8, 100, 0, 100),
        ParamSpec("THR_MIN", i8, 0, -100, 100),
        ParamSpec("WP_LOITER_RAD", i16, mp.loiter_radius_m, -32767, 32767),
        ParamSpec("WP_RADIUS", i16, 30, 1, 32767),
        ParamSpec("RTL_RADIUS", i16, mp.rtl_radius_m, -32767, 32767),
        ParamSpec("ALT_HOLD_RTL", i32, -1 if mp.rtl_altitude_m is None else mp.rtl_altitude_m * 100, -1, 1e6),
        ParamSpec("NAVL1_PERIOD", r, 17, 1, 60),
        ParamSpec("FS_GCS_ENABL", i8, 0, 0, 2),
        ParamSpec("FS_LONG_TIMEOUT", r, 5, 1, 300),
        ParamSpec("FS_SHORT_TIMEOUT", r, 1.5, 1, 100),
        ParamSpec("ARMING_CHECK", i32, 1, 0, 1e6),
        ParamSpec("SR0_EXT_STAT", i16, 1, 0, 50),
        ParamSpec("SR0_POSITION", i16, 10, 0, 50),
        ParamSpec("SR0_EXTRA1", i16, 10, 0, 50),
        ParamSpec("SR0_EXTRA2", i16, 4, 0, 50),
        ParamSpec("CAM_TRK_RATE_HZ", r, camera_rate_hz, 0.1, 50, writable=False),
        ParamSpec("SIM_SPEEDUP", r, 1, 0, 10000, writable=False),
    ]


def _px4_specs(sysid: int, mode_params: ModeParams, camera_rate_hz: float) -> list[ParamSpec]:
    mp = mode_params
    r, i32 = PARAM_REAL32, PARAM_INT32
    return [
        ParamSpec("MAV_SYS_ID", i32, sysid, 1, 250, writable=False),
        ParamSpec("MAV_COMP_ID", i32, 1, 1, 250, writable=False),
        ParamSpec("SYS_AUTOSTART", i32, 1030, 0, 9999999, writable=False),
        ParamSpec("FW_R_LIM", r, math.degrees(mp.roll_limit_rad), 35, 65),
        ParamSpec("FW_P_LIM_MAX", r, math.degrees(mp.pitch_max_rad), 0, 60),
        ParamSpec("FW_P_LIM_MIN", r, math.degrees(mp.pitch_min_rad), -60, 0),
        ParamSpec("FW_AIRSPD_TRIM", r, mp.cruise_airspeed_mps, 0.5, 40),
        ParamSpec("FW_AIRSPD_MIN", r, 10, 0.5, 40),
        ParamSpec("FW_AIRSPD_MAX", r, 22, 0.5, 40),
        ParamSpec("FW_THR_TRIM", r, mp.trim_throttle, 0, 1),
        ParamSpec("NAV_LOITER_RAD", r, mp.loiter_radius_m, 25, 1000),
        ParamSpec("RTL_RETURN_ALT", r, 100 if mp.rtl_altitude_m is None else mp.rtl_altitude_m, 0, 150),
        ParamSpec("COM_OF_LOSS_T", r, mp.offboard_loss_timeout_s, 0, 60),
        ParamSpec("COM_OBL_RC_ACT", i32, 0, 0, 7),
        ParamSpec("NAV_DLL_ACT", i32, 0, 0, 6),
        ParamSpec("CAM_TRK_RATE_HZ", r, camera_rate_hz, 0.1, 50, writable=False),
    ]


class ParameterTable:
    """Ordered parameter table of one vehicle, with typed values and range checks.

    Args:
        profile: ArduPlane or PX4 names and encoding.
        sysid: the vehicle's system id (SYSID_THISMAV / MAV_SYS_ID).
        mode_params: initial autopilot parameters (roll limit, loiter radius, airspeed...).
        camera_rate_hz: detection rate shown read-only.
    """

    def __init__(self, profile: Profile, sysid: int, mode_params: ModeParams, camera_rate_hz: float) -> None:
        self.profile = profile
        self.bytewise = profile is Profile.PX4
        specs = (_px4_specs if profile is Profile.PX4 else _ardupilot_specs)(
            sysid, mode_params, camera_rate_hz
        )
        for s in specs:
            if len(s.name) > 16:
                raise ValueError(f"parameter name {s.name!r} longer than 16 characters")
        self._specs: list[ParamSpec] = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._values: list[float] = [float(s.default) for s in specs]
        self._mode_params = mode_params

    def __len__(self) -> int:
        return len(self._specs)

    def __iter__(self) -> Iterator[tuple[int, ParamSpec, float]]:
        for i, s in enumerate(self._specs):
            yield i, s, self._values[i]

    def lookup(self, name: str | None = None, index: int = -1) -> tuple[int, ParamSpec, float] | None:
        """Find a parameter by name (when given and non-empty) or else by index; None if absent."""
        if name:
            i = self._index.get(name)
            if i is None:
                return None
        else:
            i = index
            if not 0 <= i < len(self._specs):
                return None
        return i, self._specs[i], self._values[i]

    def get(self, name: str) -> float:
        """Current value of ``name`` (KeyError if absent)."""
        return self._values[self._index[name]]

    def set(self, name: str, value: float) -> bool:
        """Set ``name`` to ``value`` (already decoded); False (unchanged) when refused."""
        i = self._index.get(name)
        if i is None:
            return False
        spec = self._specs[i]
        if not spec.writable or not math.isfinite(value) or not spec.minimum <= value <= spec.maximum:
            return False
        if spec.param_type != PARAM_REAL32:
            value = float(round(value))
        self._values[i] = value
        # Aliases that ArduPlane keeps in step across versions (TRIM_ARSPD_CM -> AIRSPEED_CRUISE).
        if name == "AIRSPEED_CRUISE":
            self._values[self._index["TRIM_ARSPD_CM"]] = float(round(value * 100))
        elif name == "TRIM_ARSPD_CM":
            self._values[self._index["AIRSPEED_CRUISE"]] = value / 100.0
        return True

    def mode_params(self) -> ModeParams:
        """The :class:`ModeParams` implied by the current values."""
        mp = self._mode_params
        g = self.get
        if self.profile is Profile.ARDUPILOT:
            rtl_alt_cm = g("ALT_HOLD_RTL")
            loiter = abs(g("WP_LOITER_RAD")) or mp.loiter_radius_m
            return ModeParams(
                roll_limit_rad=math.radians(g("ROLL_LIMIT_DEG")),
                pitch_max_rad=max(math.radians(g("PTCH_LIM_MAX_DEG")), 1e-3),
                pitch_min_rad=min(math.radians(g("PTCH_LIM_MIN_DEG")), -1e-3),
                loiter_radius_m=loiter,
                cruise_airspeed_mps=g("AIRSPEED_CRUISE"),
                trim_throttle=g("TRIM_THROTTLE") / 100.0 if g("TRIM_THROTTLE") >= 0 else 0.0,
                rtl_radius_m=abs(g("RTL_RADIUS")),
                rtl_altitude_m=None if rtl_alt_cm < 0 else rtl_alt_cm / 100.0,
                offboard_loss_timeout_s=mp.offboard_loss_timeout_s,
                forced_hold_s=mp.forced_hold_s,
            )
        return ModeParams(
            roll_limit_rad=math.radians(g("FW_R_LIM")),
            pitch_max_rad=max(math.radians(g("FW_P_LIM_MAX")), 1e-3),
            pitch_min_rad=min(math.radians(g("FW_P_LIM_MIN")), -1e-3),
            loiter_radius_m=g("NAV_LOITER_RAD"),
            cruise_airspeed_mps=g("FW_AIRSPD_TRIM"),
            trim_throttle=g("FW_THR_TRIM"),
            rtl_radius_m=0.0,
            rtl_altitude_m=g("RTL_RETURN_ALT"),
            offboard_loss_timeout_s=max(g("COM_OF_LOSS_T"), 0.1),
            forced_hold_s=mp.forced_hold_s,
        )
