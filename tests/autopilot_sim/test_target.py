"""Target behaviour tests: Table 1 limits in every behaviour, replay fidelity, generator properties."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot_sim.errors import DriveLogError, InvalidConfigError
from autopilot_sim.messages import TargetState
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
    TargetLimits,
    limit_acceleration,
)

LIM = TargetLimits()
DMAX = 3.0 / math.sqrt(2.0)


def _check_limits(states: list[TargetState]) -> None:
    for s in states:
        assert math.hypot(s.v_north_mps, s.v_east_mps) <= 10.0 + 1e-9
        assert abs(s.a_north_mps2) <= DMAX + 1e-9
        assert abs(s.a_east_mps2) <= DMAX + 1e-9


@settings(max_examples=300, deadline=None)
@given(
    st.floats(0.0, 10.0),
    st.floats(-math.pi, math.pi),
    st.floats(-50.0, 50.0),
    st.floats(-50.0, 50.0),
    st.sampled_from([0.01, 0.1, 1.0]),
)
def test_limited_acceleration_is_in_D(speed: float, heading: float, an: float, ae: float, dt: float) -> None:
    vn, ve = speed * math.cos(heading), speed * math.sin(heading)
    a, b = limit_acceleration(vn, ve, an, ae, dt, LIM)
    assert abs(a) <= DMAX + 1e-12
    assert abs(b) <= DMAX + 1e-12
    assert math.hypot(vn + a * dt, ve + b * dt) <= 10.0 + 1e-9
    if abs(an) <= DMAX and abs(ae) <= DMAX and math.hypot(vn + an * dt, ve + ae * dt) <= 10.0:
        assert (a, b) == (an, ae)  # admissible commands pass unchanged


def test_constant_velocity_exact_and_delayed_start() -> None:
    t = ConstantVelocityTarget(ConstantVelocityConfig(north_m=5.0, v_north_mps=0.0, v_east_mps=7.5))
    for _ in range(100):
        s = t.step(0.1)
    assert (s.north_m, s.east_m) == pytest.approx((5.0, 75.0))
    t2 = ConstantVelocityTarget(ConstantVelocityConfig(v_east_mps=7.5, start_time_s=30.0))
    states = [t2.step(0.1) for _ in range(400)]
    _check_limits(states)
    assert states[299].east_m == pytest.approx(0.0)
    assert states[-1].v_east_mps == pytest.approx(7.5)
    # Ramp at the maximum acceleration: 7.5 / 2.1213 = 3.54 s.
    moving = [s for s in states if 0.0 < s.v_east_mps < 7.5 - 1e-9]
    assert len(moving) == pytest.approx(7.5 / DMAX / 0.1, abs=1.5)
    with pytest.raises(InvalidConfigError):
        ConstantVelocityConfig(v_east_mps=12.0)


def test_evasive_holds_last_command_within_limits() -> None:
    t = EvasiveTarget(EvasiveConfig())
    t.command_acceleration(1.0, -0.5)
    s = None
    for _ in range(20):
        s = t.step(0.1)
    assert s is not None
    assert (s.a_north_mps2, s.a_east_mps2) == pytest.approx((1.0, -0.5))
    assert (s.v_north_mps, s.v_east_mps) == pytest.approx((2.0, -1.0))
    assert s.north_m == pytest.approx(0.5 * 1.0 * 2.0**2)
    t.command_acceleration(100.0, 100.0)
    states = [t.step(0.1) for _ in range(200)]
    _check_limits(states)
    assert math.hypot(states[-1].v_north_mps, states[-1].v_east_mps) == pytest.approx(10.0, abs=1e-6)


def test_bundled_log_replays_the_generator() -> None:
    replay = ReplayTarget(ReplayConfig(path=CASUAL_DRIVE_CSV))
    gen = CasualDriverTarget(CasualDriverConfig(seed=2012))
    worst = 0.0
    states = []
    for _ in range(6000):
        a, b = replay.step(0.1), gen.step(0.1)
        states.append(a)
        worst = max(worst, math.hypot(a.north_m - b.north_m, a.east_m - b.east_m))
    assert worst < 1.0
    _check_limits(states)


def test_replay_of_violating_log_is_limited(tmp_path: Path) -> None:
    # 20 m/s with a 30 m GPS jump: both violate Table 1.
    rows = ["t,east,north"] + [f"{i},{20.0 * i + (30.0 if i == 10 else 0.0)},0.0" for i in range(30)]
    p = tmp_path / "fast.csv"
    p.write_text("\n".join(rows) + "\n")
    t = ReplayTarget(ReplayConfig(path=str(p), start_north_m=100.0, start_east_m=-50.0))
    states = [t.step(0.05) for _ in range(700)]
    _check_limits(states)
    assert states[0].north_m == pytest.approx(100.0, abs=0.01)
    assert states[-1].v_east_mps == pytest.approx(0.0, abs=1e-9)  # stopped after the end


def test_replay_gpx_geodetic(tmp_path: Path) -> None:
    lat0, lon0 = 35.7185, -120.7623
    dlat = 5.0 / 111_000.0  # ~5 m north per second
    pts = "".join(
        f'<trkpt lat="{lat0 + i * dlat:.9f}" lon="{lon0:.9f}"><time>2024-05-01T10:00:{i:02d}Z</time></trkpt>'
        for i in range(40)
    )
    gpx = f'<?xml version="1.0"?><gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>{pts}'
    gpx += "</trkseg></trk></gpx>"
    p = tmp_path / "drive.gpx"
    p.write_text(gpx)
    t = ReplayTarget(ReplayConfig(path=str(p), origin_lat_deg=lat0, origin_lon_deg=lon0))
    for _ in range(200):
        s = t.step(0.1)
    assert s.north_m == pytest.approx(100.0, rel=0.02)
    assert s.east_m == pytest.approx(0.0, abs=0.05)
    assert s.v_north_mps == pytest.approx(100.0 / 20.0, rel=0.02)


def test_replay_errors(tmp_path: Path) -> None:
    p = tmp_path / "bad.csv"
    p.write_text("time,x\n0,1\n1,2\n")
    with pytest.raises(DriveLogError):
        ReplayTarget(ReplayConfig(path=str(p)))
    p.write_text("t,east,north\n0,0,0\n0,1,1\n")
    with pytest.raises(DriveLogError):
        ReplayTarget(ReplayConfig(path=str(p)))
    with pytest.raises(DriveLogError):
        ReplayTarget(ReplayConfig(path=str(tmp_path / "missing.csv")))


def test_casual_driver_is_seeded_smooth_and_varied() -> None:
    def run(seed: int) -> list[TargetState]:
        t = CasualDriverTarget(CasualDriverConfig(seed=seed))
        return [t.step(0.1) for _ in range(6000)]

    a, b, c = run(3), run(3), run(4)
    assert a == b
    assert a != c
    _check_limits(a)
    speeds = [math.hypot(s.v_north_mps, s.v_east_mps) for s in a]
    assert min(speeds) < 0.05  # it stops
    assert max(speeds) > 7.0
    headings = [math.atan2(s.v_east_mps, s.v_north_mps) for s, v in zip(a, speeds, strict=True) if v > 2.0]
    turned = sum(abs(math.remainder(h1 - h0, 2 * math.pi)) for h0, h1 in itertools.pairwise(headings))
    assert turned > 4 * math.pi  # turns a lot over 10 minutes
    jerk = max(
        math.hypot(s1.a_north_mps2 - s0.a_north_mps2, s1.a_east_mps2 - s0.a_east_mps2) / 0.1
        for s0, s1 in itertools.pairwise(a)
        if math.hypot(s0.v_north_mps, s0.v_east_mps) > 0.5
    )
    assert jerk < 5.0  # smooth while driving
    assert max(math.hypot(s.north_m, s.east_m) for s in a) < 1000.0  # stays in its area
