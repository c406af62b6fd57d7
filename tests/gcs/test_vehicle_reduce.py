"""gcs.vehicle.reduce, table-driven: one MAVLink message (packed and parsed by the real codec, so its
source component is on the wire) applied to a vehicle state, and the state expected, worked out by hand
from the MAVLink units (degE7, mm, cm/s) and the reducer's documented rules: non-finite or
out-of-range fields are rejected (counted, state otherwise unchanged), older telemetry is ignored
unless the clock went back by more than REBOOT_JUMP_MS, detections are stamped at their arrival on the
aircraft's clock."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from gcs.detections import Detection
from gcs.vehicle import (
    RECENT_DETECTIONS,
    Attitude,
    GlobalPosition,
    Heartbeat,
    Home,
    VehicleState,
    VfrHud,
    reduce,
)
from mavlink_io import MavlinkCodec, MavlinkMessage, dialect

NAN = math.nan
INF = math.inf
CAMERA = dialect.MAV_COMP_ID_CAMERA
ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED
ACTIVE = dialect.MAV_STATE_ACTIVE
GUIDED = 15
#: the instant every case's message arrives (wall clock) [s]
NOW = 100.0


def wire(msg: Any, compid: int = 1) -> MavlinkMessage:
    """``msg`` as the daemon receives it from system 1, component ``compid``."""
    codec = MavlinkCodec(1, compid)
    (parsed,) = codec.parse(codec.pack(msg), ("127.0.0.1", 14550))
    return parsed


def attitude(t_ms: int, roll: float = 0.5, pitch: float = -0.25, yaw: float = 1.5) -> Any:
    return dialect.MAVLink_attitude_message(t_ms, roll, pitch, yaw, 0.0, 0.0, 0.0)


def position(t_ms: int, lat: int = 357_185_000, lon: int = -1_207_623_000) -> Any:
    # alt 290 m AMSL, 40 m above home, velocity North 1.5, East -2.5, Down 0.1 m/s
    return dialect.MAVLink_global_position_int_message(t_ms, lat, lon, 290_000, 40_000, 150, -250, 10, 0)


def heartbeat(mav_type: int = dialect.MAV_TYPE_FIXED_WING) -> Any:
    return dialect.MAVLink_heartbeat_message(mav_type, 3, ARMED, GUIDED, ACTIVE, 3)


def vfr_hud(air: float = 14.5, ground: float = 16.0) -> Any:
    return dialect.MAVLink_vfr_hud_message(air, ground, 90, 40, 624.0, 0.5)


def home(lat: int = 357_185_000) -> Any:
    return dialect.MAVLink_home_position_message(
        lat, -1_207_623_000, 250_000, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0
    )


def geo_status(lat: int = 357_190_000, flags: int = dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
               alt: float = 250.0, dist: float = 50.0) -> Any:
    return dialect.MAVLink_camera_tracking_geo_status_message(
        flags, lat, -1_207_620_000, alt, NAN, NAN, NAN, NAN, NAN, NAN, dist, NAN, NAN
    )


EMPTY = VehicleState(1)
#: telemetry at 40 000 ms of its clock, received at 99.99 s of wall time
ATT = Attitude(0.5, -0.25, 1.5, 40_000, 99.99)
POS = GlobalPosition(35.7185, -120.7623, 290.0, 40.0, 1.5, -2.5, 0.1, 40_000, 99.99)
FLYING = VehicleState(1, last_heard_s=99.99, attitude=ATT, position=POS)
#: ... and a detection stamped 39 800 ms (its camera's previous one)
DET = Detection(1, 35.719, -120.762, 250.0, 39_800, 50.0)
TRACKING = dataclasses.replace(FLYING, camera_heard_s=99.99, detection=DET, recent_detections=(DET,))
#: ... with RECENT_DETECTIONS of them, 200 ms apart up to 39 800 ms
FULL = dataclasses.replace(TRACKING, recent_detections=tuple(
    dataclasses.replace(DET, time_boot_ms=39_800 - 200 * n) for n in range(RECENT_DETECTIONS - 1, -1, -1)))
#: the detection the geo status below gives at 40 000 ms (and one without altitude or range)
DET_NOW = Detection(1, 35.719, -120.762, 250.0, 40_000, 50.0)
DET_HIGH = Detection(1, 35.719, -120.762, NAN, 40_000, NAN)


def heard(state: VehicleState, **changes: Any) -> VehicleState:
    """``state`` heard at NOW, with ``changes``."""
    return dataclasses.replace(state, last_heard_s=NOW, **changes)


def rejected(state: VehicleState, reason: str, **changes: Any) -> VehicleState:
    return heard(state, rejected=state.rejected + 1, last_rejection=reason, **changes)


ATT_BAD = "ATTITUDE with non-finite or out-of-range angles"
POS_BAD = "GLOBAL_POSITION_INT without a valid fix"
HUD_BAD = "VFR_HUD with non-finite or out-of-range speeds"

CASES = [
    # -- ATTITUDE ---------------------------------------------------------------------------------
    ("attitude first", EMPTY, attitude(40_000), 1,
     heard(EMPTY, attitude=Attitude(0.5, -0.25, 1.5, 40_000, NOW))),
    ("attitude newer", FLYING, attitude(40_200, roll=-0.75), 1,
     heard(FLYING, attitude=Attitude(-0.75, -0.25, 1.5, 40_200, NOW))),
    ("attitude same time replaces", FLYING, attitude(40_000, roll=0.25), 1,
     heard(FLYING, attitude=Attitude(0.25, -0.25, 1.5, 40_000, NOW))),
    ("attitude reordered (older) ignored", FLYING, attitude(39_800), 1, heard(FLYING)),
    ("attitude exactly a reboot jump older: still reordered", FLYING, attitude(30_000), 1, heard(FLYING)),
    ("attitude more than a reboot jump older: a reboot", FLYING, attitude(29_999), 1,
     heard(FLYING, attitude=Attitude(0.5, -0.25, 1.5, 29_999, NOW))),
    ("attitude NaN roll", FLYING, attitude(40_200, roll=NAN), 1, rejected(FLYING, ATT_BAD)),
    ("attitude +inf yaw", FLYING, attitude(40_200, yaw=INF), 1, rejected(FLYING, ATT_BAD)),
    ("attitude -inf pitch", EMPTY, attitude(40_200, pitch=-INF), 1, rejected(EMPTY, ATT_BAD)),
    ("attitude roll beyond 2 pi", FLYING, attitude(40_200, roll=7.0), 1, rejected(FLYING, ATT_BAD)),
    ("attitude 1e38 yaw", FLYING, attitude(40_200, yaw=1e38), 1, rejected(FLYING, ATT_BAD)),
    ("attitude yaw just inside 2 pi", EMPTY, attitude(1, yaw=6.25), 1,
     heard(EMPTY, attitude=Attitude(0.5, -0.25, 6.25, 1, NOW))),
    ("attitude from another component ignored", FLYING, attitude(40_200), 190, heard(FLYING)),
    # -- GLOBAL_POSITION_INT ----------------------------------------------------------------------
    ("position first", EMPTY, position(40_000), 1,
     heard(EMPTY, position=GlobalPosition(35.7185, -120.7623, 290.0, 40.0, 1.5, -2.5, 0.1, 40_000, NOW))),
    ("position reordered ignored", FLYING, position(39_000), 1, heard(FLYING)),
    ("position without a fix (0, 0)", FLYING, position(40_200, lat=0, lon=0), 1, rejected(FLYING, POS_BAD)),
    ("position latitude 95 deg", FLYING, position(40_200, lat=950_000_000), 1, rejected(FLYING, POS_BAD)),
    ("position int32 extremes", FLYING, position(40_200, lat=-(2**31), lon=2**31 - 1), 1,
     rejected(FLYING, POS_BAD)),
    ("position on the equator is a fix", EMPTY, position(5, lat=0, lon=10_000_000), 1,
     heard(EMPTY, position=GlobalPosition(0.0, 1.0, 290.0, 40.0, 1.5, -2.5, 0.1, 5, NOW))),
    # -- HEARTBEAT --------------------------------------------------------------------------------
    ("heartbeat of the autopilot", FLYING, heartbeat(), 1,
     heard(FLYING, heartbeat=Heartbeat(GUIDED, ARMED, ACTIVE, 3, dialect.MAV_TYPE_FIXED_WING, NOW))),
    ("heartbeat of a GCS on the same system ignored", FLYING, heartbeat(dialect.MAV_TYPE_GCS), 1,
     heard(FLYING)),
    ("heartbeat of a camera type ignored", FLYING, heartbeat(dialect.MAV_TYPE_CAMERA), 1, heard(FLYING)),
    ("heartbeat from the camera component", FLYING, heartbeat(), CAMERA,
     heard(FLYING, camera_heard_s=NOW)),
    # -- VFR_HUD ----------------------------------------------------------------------------------
    ("vfr_hud", FLYING, vfr_hud(), 1, heard(FLYING, vfr_hud=VfrHud(14.5, 16.0, 624.0, NOW))),
    ("vfr_hud NaN airspeed", FLYING, vfr_hud(air=NAN), 1, rejected(FLYING, HUD_BAD)),
    ("vfr_hud negative groundspeed", FLYING, vfr_hud(ground=-1.0), 1, rejected(FLYING, HUD_BAD)),
    ("vfr_hud airspeed above 150", FLYING, vfr_hud(air=151.0), 1, rejected(FLYING, HUD_BAD)),
    ("vfr_hud airspeed 150 accepted", FLYING, vfr_hud(air=150.0), 1,
     heard(FLYING, vfr_hud=VfrHud(150.0, 16.0, 624.0, NOW))),
    # -- HOME_POSITION ----------------------------------------------------------------------------
    ("home", FLYING, home(), 1, heard(FLYING, home=Home(35.7185, -120.7623, 250.0))),
    ("home latitude out of range", FLYING, home(lat=-950_000_000), 1,
     rejected(FLYING, "HOME_POSITION out of range")),
    # -- CAMERA_TRACKING_GEO_STATUS (camera component) -------------------------------------------
    # 10 ms after the telemetry: sampled at its instant, 40 000 ms; the previous one at 39 800
    ("detection at the telemetry's instant", TRACKING, geo_status(), CAMERA,
     heard(TRACKING, camera_heard_s=NOW, detection=DET_NOW, recent_detections=(DET, DET_NOW),
           detection_interval_ms=200)),
    ("the latest detections kept: the oldest of a full history dropped", FULL, geo_status(), CAMERA,
     heard(FULL, camera_heard_s=NOW, detection=DET_NOW,
           recent_detections=(*FULL.recent_detections[1:], DET_NOW),
           detection_interval_ms=200)),
    ("first detection: no interval yet", FLYING, geo_status(), CAMERA,
     heard(FLYING, camera_heard_s=NOW, detection=DET_NOW, recent_detections=(DET_NOW,))),
    ("detection altitude beyond 20 km is unknown, range NaN", FLYING, geo_status(alt=30_000.0, dist=NAN),
     CAMERA, heard(FLYING, camera_heard_s=NOW, detection=DET_HIGH, recent_detections=(DET_HIGH,))),
    ("detection before any telemetry", EMPTY, geo_status(), CAMERA,
     rejected(EMPTY, "detection before any telemetry of its aircraft", camera_heard_s=NOW)),
    ("camera not tracking: heard, not rejected", TRACKING, geo_status(flags=0), CAMERA,
     heard(TRACKING, camera_heard_s=NOW)),
    ("detection latitude 200 deg", TRACKING, geo_status(lat=2_000_000_000), CAMERA,
     rejected(TRACKING, "detection latitude/longitude invalid", camera_heard_s=NOW)),
    ("geo status from the autopilot component ignored", TRACKING, geo_status(), 1, heard(TRACKING)),
    # -- anything else ----------------------------------------------------------------------------
    ("system time: only heard", FLYING, dialect.MAVLink_system_time_message(1_700_000_000_000_000, 40_000), 1,
     heard(FLYING)),
]


def same(actual: Any, expected: Any) -> bool:
    """Equal field by field; floats to 1e-9 relative (the unit conversions), NaN equal to NaN."""
    if dataclasses.is_dataclass(actual) and not isinstance(actual, type):
        return type(actual) is type(expected) and all(
            same(getattr(actual, f.name), getattr(expected, f.name)) for f in dataclasses.fields(actual)
        )
    if isinstance(actual, float) and isinstance(expected, float):
        return (math.isnan(actual) and math.isnan(expected)) or math.isclose(actual, expected, rel_tol=1e-9)
    return bool(actual == expected)


@pytest.mark.parametrize(("start", "msg", "compid", "expected"), [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_reduce(start: VehicleState, msg: Any, compid: int, expected: VehicleState) -> None:
    after = reduce(start, wire(msg, compid), NOW)
    assert same(after, expected), f"{after}\n!=\n{expected}"


def test_the_comparison_sees_a_difference() -> None:
    assert not same(heard(FLYING), FLYING)
    assert not same(Attitude(0.5, 0.0, 0.0, 1, 0.0), Attitude(0.5000001, 0.0, 0.0, 1, 0.0))
    assert not same(Detection(1, 1.0, 1.0, NAN, 1), Detection(1, 1.0, 1.0, 0.0, 1))


def detection_time_ms(state: VehicleState, arrival_s: float) -> int:
    """The vehicle time given to a geo status that arrives at wall time ``arrival_s`` in ``state``."""
    detection = reduce(state, wire(geo_status(), CAMERA), arrival_s).detection
    assert detection is not None
    return detection.time_boot_ms


def test_a_detection_long_after_its_telemetry_is_placed_at_most_a_second_later() -> None:
    # 3 s of wall time since the telemetry of 40 000 ms: extrapolated by MAX_ARRIVAL_EXTRAPOLATION_MS
    assert detection_time_ms(FLYING, 103.0) == 41_000
    # 63 ms after it: that elapsed time added (a free-running camera)
    assert detection_time_ms(FLYING, 100.053) == 40_063


def test_a_detection_is_timed_from_the_last_arrived_telemetry_of_its_instant() -> None:
    # ATTITUDE of 40 000 ms arrived at 99.99 s, its GLOBAL_POSITION_INT of the same time 20 ms later
    # (its sender paused between them); the detection comes 15 ms after the position, 35 ms after
    # the attitude: it is of that instant, not 35 ms later
    late_position = dataclasses.replace(FLYING, position=dataclasses.replace(POS, received_s=100.01))
    assert detection_time_ms(late_position, 100.025) == 40_000
    # ... and timed from that position when it is beyond the same instant (30 ms after it)
    assert detection_time_ms(late_position, 100.04) == 40_030


def test_a_camera_period_beyond_a_reboot_jump_keeps_the_known_interval() -> None:
    old = dataclasses.replace(TRACKING, detection=dataclasses.replace(DET, time_boot_ms=20_000),
                              detection_interval_ms=200)
    after = reduce(old, wire(geo_status(), CAMERA), NOW)  # 20 s after the previous detection
    assert after.detection is not None
    assert after.detection.time_boot_ms == 40_000
    assert after.detection_interval_ms == 200
