"""Detection time stamps (issue 9): CAMERA_TRACKING_GEO_STATUS carries no time, so a MAVLink detection
is placed on its aircraft's clock at its arrival (the latest telemetry time plus the wall time since,
or exactly that telemetry's instant when it comes with it), and a tick waits only for a detection
that is due; a free-running camera no longer costs every tick its full detection wait."""

from __future__ import annotations

import statistics
from pathlib import Path

import pytest
from emulator_kit import Rig

from gcs.detections import detection_due
from gcs.vehicle import VehicleState, reduce
from mavlink_io import MavlinkCodec, dialect

NAN = float("nan")


def messages(*msgs: object, compid: int = 1) -> list[object]:
    codec = MavlinkCodec(1, compid)
    return [codec.parse(codec.pack(m), ("127.0.0.1", 1))[0] for m in msgs]


def geo_status() -> object:
    return messages(
        dialect.MAVLink_camera_tracking_geo_status_message(
            dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, 357_185_000, -1_207_623_000, 250.0,
            NAN, NAN, NAN, NAN, NAN, NAN, 50.0, NAN, NAN,
        ),
        compid=dialect.MAV_COMP_ID_CAMERA,
    )[0]


def test_a_detection_is_stamped_at_its_arrival_on_its_aircrafts_clock() -> None:
    att, pos = messages(
        dialect.MAVLink_attitude_message(40_000, 0.1, 0.0, 1.0, 0, 0, 0),
        dialect.MAVLink_global_position_int_message(
            40_000, 357_185_000, -1_207_623_000, 290_000, 40_000, 0, 0, 0, 0
        ),
    )
    vs = reduce(reduce(VehicleState(1), att, 100.0), pos, 100.0)
    with_it = reduce(vs, geo_status(), 100.004)  # in the same burst: that telemetry's instant
    assert with_it.detection is not None
    assert with_it.detection.time_boot_ms == 40_000
    later = reduce(with_it, geo_status(), 100.063)  # 63 ms after it (a free-running camera)
    assert later.detection is not None
    assert later.detection.time_boot_ms == 40_063
    assert later.detection_interval_ms == 63
    stale_link = reduce(later, geo_status(), 105.0)  # extrapolated at most 1 s past the telemetry
    assert stale_link.detection is not None
    assert stale_link.detection.time_boot_ms == 41_000


def test_only_a_due_detection_is_waited_for() -> None:
    # a camera sampling with the telemetry at 5 Hz: its next one is due at the tick (t = 10 000)
    assert detection_due(9_800, 200, 10_000)
    # a free-running 10 Hz camera whose latest came 30 ms before the tick: the next is 70 ms away
    assert not detection_due(9_970, 100, 10_000)
    # ... and one whose next falls within 20 % of its period after the tick
    assert detection_due(9_915, 100, 10_000)
    # a camera gone silent, or whose period is unknown, is not waited for
    assert not detection_due(8_000, 200, 10_000)
    assert not detection_due(9_800, None, 10_000)


@pytest.mark.slow
@pytest.mark.timeout(120)
async def test_a_free_running_camera_does_not_make_the_ticks_wait(tmp_path: Path) -> None:
    # 2.5 Hz: the camera samples the tick's instant every other second only, so at every other tick
    # its latest detection is 200 ms old and the next one 200 ms away: nothing to wait for
    rig = Rig(
        tmp_path,
        duration_s=45.0,
        emulator_options={"camera_rate_hz": 2.5},
        real_time_factor=6.0,
        wall_limit_s=100.0,
    )
    result = await rig.run()
    stats = result.events[-1]["stats"]
    engaged = [t for t in result.ticks if t["commanded_sysids"] == [1, 2]]
    assert len(engaged) >= 15
    # the due ones came in the tick's burst; a wait that ran to its end is a rare loaded-machine event
    assert stats["detection_waits_timed_out"] <= 3
    ages = [d["age_s"] for t in engaged for d in t["detections"]]
    assert all(0.0 <= a <= 0.45 for a in ages)
    assert statistics.median(ages) < 0.25
