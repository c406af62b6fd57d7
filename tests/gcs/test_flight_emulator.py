"""The daemon's flight behaviour against the real emulator over loopback UDP (lockstep, kinematic
airframe, in-process so emulator truth can be read), with the min-max MPC/MHE planner: a lost aircraft,
a 2 s detection dropout and its return cost no warm-up (setpoints at the next tick, the estimation
window kept, gcs.window). Assertions use the run log, the .tlog and the emulator's truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from emulator_kit import ID_CAMERA_TRACKING_GEO_STATUS, Packet, Rig, message_dropout, outage
from test_faults_emulator import assert_common_safety, dump, modes_between, setpoint_stamps, ticks_between

from autopilot_sim.world import TargetConfig

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

L = 8  # the planner's past horizon (default config)


async def test_lost_aircraft_and_detection_dropout_cost_no_warm_up(tmp_path: Path) -> None:
    lose_2 = outage(2, 35_000, 40_000)
    no_camera = message_dropout(ID_CAMERA_TRACKING_GEO_STATUS, 49_000, 51_000)

    def drop(p: Packet) -> bool:
        return lose_2(p) or no_camera(p)

    rig = Rig(
        tmp_path,
        duration_s=68.0,
        relay=True,
        drop=drop,
        daemon_overrides={"planner": {"kind": "minmax", "worker": "thread", "altitudes_m": (40.0, 45.0)}},
        real_time_factor=6.0,
        wall_limit_s=110.0,
    )
    result = await rig.run()
    dump(result)
    assert rig.relay_obj is not None
    assert rig.relay_obj.stats.dropped_by_msgid[ID_CAMERA_TRACKING_GEO_STATUS] >= 15
    events = result.events
    stale = [e for e in events if e["what"].startswith("aircraft telemetry stale") and e["sysid"] == 2]
    assert stale
    t_lost = stale[0]["t_s"]
    assert 35.0 <= t_lost <= 37.5
    # aircraft 1 was commanded at every tick from its engagement (before the outage) to the end: the
    # loss, the return of aircraft 2 and the camera dropout each cost no tick of its setpoints
    t_engaged = min(t["t_s"] for t in result.ticks if t["commanded_sysids"] == [1, 2])
    assert t_engaged < 33.0
    served = ticks_between(result, t_engaged, 68.0)
    assert len(served) >= 68.0 - t_engaged - 2
    assert [t["k"] for t in served if 1 not in t["commanded_sysids"]] == []
    # the plan for aircraft 1 alone was seeded with L ticks of its window (no warm-up)
    restarts = [e for e in events if e["what"] == "planner restarted" and e["sysids"] == [1]]
    assert restarts
    assert restarts[0]["seeded_ticks"] == L
    assert not [t for t in ticks_between(result, t_lost, 68.0) if t["status"] == "warming_up"]
    # aircraft 2 rejoined the plan once it had L ticks of window again, and was commanded to the end
    rejoined = [e for e in events if e["what"] == "planner restarted" and e["sysids"] == [1, 2]]
    assert rejoined
    assert 40.0 < rejoined[-1]["t_s"] <= 40.0 + L + 3.0
    after = ticks_between(result, rejoined[-1]["t_s"] + 1.0, 68.0)
    assert all(t["commanded_sysids"] == [1, 2] for t in after)
    # the dropout: ticks without a detection of their own carried the planner's prediction
    gap = ticks_between(result, 49.5, 51.0)
    assert gap
    assert all(not t["target_measured"] for t in gap)
    # truth: setpoints reached aircraft 1 through the outage and the dropout; both stayed in GUIDED
    stamps = [t for s, t in setpoint_stamps(tmp_path / "run.tlog", with_target=True) if s == 1]
    for t_ms in range(35_000, 52_000, 1000):
        assert any(t_ms <= t < t_ms + 1000 for t in stamps), t_ms
    for s in (1, 2):
        assert modes_between(result, s, t_engaged, 68.0) == {"GUIDED"}
    assert_common_safety(result)


def circle_centre(points: list[tuple[float, float]]) -> tuple[float, float]:
    """Least-squares (algebraic) circle centre through points on an arc [m]."""
    p = np.array(points)
    a = np.column_stack([2.0 * p, np.ones(len(p))])
    (ce, cn, _), *_ = np.linalg.lstsq(a, np.sum(p * p, axis=1), rcond=None)
    return float(ce), float(cn)


async def test_fallback_loiter_is_centred_on_the_last_target_estimate(tmp_path: Path) -> None:
    # detections stop for good at 40 s: commanding stops (stale detections) and, after ArduPlane's
    # 3 s hold, each aircraft's own GUIDED loiter takes over: centred where DO_REPOSITION last put
    # it (the target estimate), not where GUIDED was entered (the target drives East at 8 m/s)
    rig = Rig(
        tmp_path,
        duration_s=70.0,
        relay=True,
        drop=message_dropout(ID_CAMERA_TRACKING_GEO_STATUS, 40_000, 10**9),
        emulator_options={"target": TargetConfig(speed_mps=8.0, heading_deg=90.0, start_time_s=20.0)},
        real_time_factor=6.0,
        wall_limit_s=110.0,
    )
    result = await rig.run()
    dump(result)
    stats = result.events[-1]["stats"]
    ticks = [t for t in result.ticks if t["commanded_sysids"] == [1, 2]]
    assert len(ticks) >= 15
    assert stats["repositions"]["accepted"] >= len(ticks)
    for slot in result.emulator.world.slots:
        assert slot.endpoint.stats.repositions >= len(ticks) // 2
    last = ticks[-1]
    assert 38.0 <= last["t_s"] <= 43.0
    target_e, target_n = last["target_estimate_en_m"]
    confirmed = [e for e in result.events if e["what"] == "control mode confirmed by HEARTBEAT"]
    t_guided = max(e["t_s"] for e in confirmed)
    for s in (1, 2):
        # its own loiter from 3 s after the last setpoint (a stale-detection stop at 42.5 s at most)
        arc = [(r["east_m"], r["north_m"]) for r in result.truth_aircraft(s) if 52.0 <= r["t_s"] < 70.0]
        centre = circle_centre(arc)
        entered = min(result.truth_aircraft(s), key=lambda r: abs(r["t_s"] - t_guided))
        from_entry = math.hypot(entered["east_m"] - centre[0], entered["north_m"] - centre[1])
        from_target = math.hypot(centre[0] - target_e, centre[1] - target_n)
        # within the target's motion over the last repositions and the loiter's capture of its
        # circle (8 m/s target; 60 m loiter radius), far from where GUIDED was entered
        assert from_target < 40.0, (s, centre, target_e, target_n)
        assert from_entry > 100.0
        assert from_target < 0.3 * from_entry
        assert modes_between(result, s, t_guided + 1.0, 70.0) == {"GUIDED"}
    # the repositions did not disturb the roll override: while commanded, the truth roll followed
    # each command (0.9 s later), as without them (test_faults_emulator's bound)
    rolls = {round(r["t_s"], 1): r["roll_rad"] for r in result.truth_aircraft(1)}
    diffs = [
        abs(rolls[round(t["t_s"] + 0.9, 1)] - t["roll_cmd_mav_rad"][0])
        for t in ticks
        if t["t_s"] >= t_guided + 2.0 and round(t["t_s"] + 0.9, 1) in rolls
    ]
    assert len(diffs) >= 10
    assert max(diffs) < math.radians(10.0)
    assert_common_safety(result)
