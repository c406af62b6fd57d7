"""Composite Aircraft tests: interface, sub-stepping, determinism, warm-up circling, conventions."""

from __future__ import annotations

import math

import pytest

from autopilot_sim import Aircraft, AircraftConfig, LoopTargets, orbit_loop_targets
from autopilot_sim.aircraft import fit_first_order
from autopilot_sim.errors import InvalidConfigError

LEVEL = LoopTargets(roll_rad=None, course_rad=0.0, altitude_m=40.0, airspeed_mps=15.0)


@pytest.mark.parametrize("kind", ["6dof", "kinematic"])
def test_starts_airborne_in_trim(kind: str) -> None:
    ac = Aircraft(AircraftConfig(airframe=kind, north_m=10.0, east_m=-5.0, altitude_m=45.0, yaw_rad=0.5))  # type: ignore[arg-type]
    s = ac.state
    assert (s.north_m, s.east_m, s.altitude_m) == (10.0, -5.0, 45.0)
    assert s.airspeed_mps == pytest.approx(15.0)
    assert s.yaw_rad == pytest.approx(0.5)
    assert ac.roll_limit_rad == pytest.approx(math.radians(35.0))
    t = LoopTargets(roll_rad=None, course_rad=0.5, altitude_m=45.0, airspeed_mps=15.0)
    for _ in range(100):
        s = ac.step(0.01, t)
    assert s.time_s == pytest.approx(1.0)
    assert s.altitude_m == pytest.approx(45.0, abs=0.01)
    assert s.roll_rad == pytest.approx(0.0, abs=1e-3)
    assert math.hypot(s.north_m - 10.0, s.east_m + 5.0) == pytest.approx(15.0, rel=1e-3)


@pytest.mark.parametrize("kind", ["6dof", "kinematic"])
def test_positive_roll_turns_right(kind: str) -> None:
    ac = Aircraft(AircraftConfig(airframe=kind))  # type: ignore[arg-type]
    t = LoopTargets(roll_rad=math.radians(20.0), course_rad=None, altitude_m=40.0, airspeed_mps=15.0)
    for _ in range(300):
        s = ac.step(0.01, t)
    assert s.roll_rad > 0.3
    assert s.yaw_rad > 0.2  # heading from North increased: right turn
    assert s.east_m > 0.0


def test_substeps_equal_repeated_small_steps() -> None:
    a, b = Aircraft(AircraftConfig()), Aircraft(AircraftConfig())
    for _ in range(20):
        sa = a.step(0.05, LEVEL, (1.0, 2.0, 0.0))
    for _ in range(100):
        sb = b.step(0.01, LEVEL, (1.0, 2.0, 0.0))
    assert sa.north_m == pytest.approx(sb.north_m, abs=1e-9)
    assert sa.east_m == pytest.approx(sb.east_m, abs=1e-9)
    assert sa.time_s == pytest.approx(sb.time_s)


def test_deterministic() -> None:
    runs = []
    for _ in range(2):
        ac = Aircraft(AircraftConfig())
        for k in range(300):
            s = ac.step(0.01, orbit_loop_targets(ac.state, 100.0, 0.0, 50.0, k % 2 == 0, 40.0, 15.0))
        runs.append(s)
    assert runs[0] == runs[1]


@pytest.mark.parametrize("kind", ["6dof", "kinematic"])
@pytest.mark.parametrize("clockwise", [True, False])
def test_start_circling_holds_the_circle(kind: str, clockwise: bool) -> None:
    ac = Aircraft(AircraftConfig(airframe=kind, north_m=300.0, east_m=300.0))  # type: ignore[arg-type]
    s0 = ac.start_circling((100.0, 100.0), 60.0, clockwise, 45.0)
    assert math.hypot(s0.north_m - 100.0, s0.east_m - 100.0) == pytest.approx(60.0)
    assert s0.altitude_m == 45.0
    assert (s0.roll_rad > 0.0) == clockwise
    worst_r = worst_h = 0.0
    for _ in range(1500):
        s = ac.step(0.01, orbit_loop_targets(ac.state, 100.0, 100.0, 60.0, clockwise, 45.0, 15.0))
        worst_r = max(worst_r, abs(math.hypot(s.north_m - 100.0, s.east_m - 100.0) - 60.0))
        worst_h = max(worst_h, abs(s.altitude_m - 45.0))
    assert worst_r < 1.5  # no transient: it starts trimmed on the circle
    assert worst_h < 0.5


def test_config_validation() -> None:
    with pytest.raises(InvalidConfigError):
        AircraftConfig(physics_rate_hz=50.0)
    with pytest.raises(InvalidConfigError):
        AircraftConfig(airframe="quad")  # type: ignore[arg-type]
    with pytest.raises(InvalidConfigError):
        AircraftConfig(altitude_m=-1.0)
    with pytest.raises(ValueError, match="dt_s"):
        Aircraft(AircraftConfig(airframe="kinematic")).step(0.0, LEVEL)


def test_first_order_fit_recovers_known_lag() -> None:
    ts = [0.01 * k for k in range(1, 400)]
    ys = [0.3 * 0.98 * (1.0 - math.exp(-t / 0.37)) for t in ts]
    fit = fit_first_order(ts, ys, 0.3)
    assert fit.time_constant_s == pytest.approx(0.37, rel=1e-4)
    assert fit.gain == pytest.approx(0.98, rel=1e-4)


def test_kinematic_roll_lag_matches_config() -> None:
    from autopilot_sim import identify_roll_time_constant

    fit = identify_roll_time_constant(AircraftConfig(airframe="kinematic", roll_time_constant_s=0.8))
    assert fit.time_constant_s == pytest.approx(0.8, rel=0.01)


@pytest.mark.parametrize(("command", "expected"), [(40.0, 25.0), (0.0, 10.0)])
def test_airspeed_command_is_clamped(command: float, expected: float) -> None:
    ac = Aircraft(AircraftConfig(airframe="kinematic"))
    t = LoopTargets(roll_rad=0.0, course_rad=None, altitude_m=40.0, airspeed_mps=command)
    for _ in range(300):
        s = ac.step(0.1, t)
    assert s.airspeed_mps == pytest.approx(expected, abs=0.01)
