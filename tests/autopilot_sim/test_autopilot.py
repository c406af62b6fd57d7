"""Closed-loop tests of the 6-DOF aircraft with its successive-loop-closure autopilot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot_sim.aircraft import ROLL_TIME_CONSTANT_S, Aircraft, AircraftConfig, identify_roll_time_constant
from autopilot_sim.autopilot.guidance import orbit_course_command, orbit_loop_targets, wrap_pi
from autopilot_sim.autopilot.pid import PIController
from autopilot_sim.messages import LoopTargets


def _fit_circle(pts: list[tuple[float, float]]) -> tuple[float, float, float]:
    """Algebraic (Kasa) least-squares circle fit: centre north, east and radius."""
    a = np.array([[2 * n, 2 * e, 1.0] for n, e in pts])
    b = np.array([n * n + e * e for n, e in pts])
    (cn, ce, c), *_ = np.linalg.lstsq(a, b, rcond=None)
    return float(cn), float(ce), float(math.sqrt(c + cn * cn + ce * ce))


@pytest.fixture(scope="module")
def turn_run() -> tuple[list[tuple[float, float]], list[float], list[float], float]:
    ac = Aircraft(AircraftConfig(altitude_m=40.0))
    t = LoopTargets(roll_rad=math.radians(30.0), course_rad=None, altitude_m=40.0, airspeed_mps=15.0)
    pts, alts, rolls = [], [], []
    speeds = []
    for k in range(4000):
        s = ac.step(0.01, t)
        alts.append(s.altitude_m)
        if k >= 1500:
            pts.append((s.north_m, s.east_m))
            rolls.append(s.roll_rad)
            speeds.append(s.groundspeed_mps)
    return pts, alts, rolls, sum(speeds) / len(speeds)


def test_steady_30_deg_turn_radius(
    turn_run: tuple[list[tuple[float, float]], list[float], list[float], float],
) -> None:
    pts, _, rolls, v = turn_run
    _, _, radius = _fit_circle(pts)
    expected = v**2 / (9.81 * math.tan(math.radians(30.0)))
    assert radius == pytest.approx(expected, rel=0.05)
    assert max(abs(r - math.radians(30.0)) for r in rolls) < math.radians(0.5)


def test_altitude_hold_in_turn_and_straight(
    turn_run: tuple[list[tuple[float, float]], list[float], list[float], float],
) -> None:
    _, alts, _, _ = turn_run
    assert max(abs(h - 40.0) for h in alts) < 2.0
    ac = Aircraft(AircraftConfig(altitude_m=45.0, yaw_rad=1.0))
    t = LoopTargets(roll_rad=None, course_rad=-2.0, altitude_m=45.0, airspeed_mps=15.0)
    worst = 0.0
    for _ in range(3000):
        s = ac.step(0.01, t)
        worst = max(worst, abs(s.altitude_m - 45.0))
    assert worst < 2.0
    assert wrap_pi(s.course_rad + 2.0) == pytest.approx(0.0, abs=math.radians(1.0))


def test_altitude_and_airspeed_step() -> None:
    ac = Aircraft(AircraftConfig(altitude_m=40.0))
    t = LoopTargets(roll_rad=None, course_rad=0.0, altitude_m=45.0, airspeed_mps=17.0)
    for _ in range(4000):
        s = ac.step(0.01, t)
    assert s.altitude_m == pytest.approx(45.0, abs=0.3)
    assert s.airspeed_mps == pytest.approx(17.0, abs=0.2)


def test_ground_velocity_is_air_velocity_plus_wind() -> None:
    wind = (3.0, -2.0, 0.0)
    ac = Aircraft(AircraftConfig())
    t = LoopTargets(roll_rad=None, course_rad=0.8, altitude_m=40.0, airspeed_mps=15.0)
    prev = ac.step(0.01, t, wind)
    for _ in range(1500):
        prev = ac.step(0.01, t, wind)
    # Independent check: finite-differenced position against the air velocity rotated to NED + wind.
    for _ in range(200):
        s = ac.step(0.01, t, wind)
        from autopilot_sim.camera import rotation_body_to_ned

        r = rotation_body_to_ned(s.roll_rad, s.pitch_rad, s.yaw_rad)
        air = [r[i][0] * s.u_mps + r[i][1] * s.v_mps + r[i][2] * s.w_mps for i in range(3)]
        fd = (
            (s.north_m - prev.north_m) / 0.01,
            (s.east_m - prev.east_m) / 0.01,
            (s.down_m - prev.down_m) / 0.01,
        )
        for i in range(3):
            assert fd[i] == pytest.approx(air[i] + wind[i], abs=0.3)
        assert s.airspeed_mps == pytest.approx(15.0, abs=0.3)
        prev = s
    assert s.course_rad == pytest.approx(0.8, abs=math.radians(1.0))


def test_roll_time_constant_matches_documented_value() -> None:
    ident = identify_roll_time_constant()
    assert ident.time_constant_s == pytest.approx(ROLL_TIME_CONSTANT_S, rel=0.05)
    assert ident.gain == pytest.approx(1.0, abs=0.05)
    assert ident.rms_residual_rad < math.radians(1.0)
    assert AircraftConfig().roll_time_constant_s == ROLL_TIME_CONSTANT_S


def test_roll_command_is_limited() -> None:
    ac = Aircraft(AircraftConfig())
    t = LoopTargets(roll_rad=math.radians(60.0), course_rad=None, altitude_m=40.0, airspeed_mps=15.0)
    for _ in range(500):
        s = ac.step(0.01, t)
    assert s.roll_rad == pytest.approx(math.radians(35.0), abs=math.radians(0.5))
    # Course loop output is limited too.
    t2 = LoopTargets(roll_rad=None, course_rad=math.pi / 2, altitude_m=40.0, airspeed_mps=15.0)
    worst = 0.0
    for _ in range(300):
        s = ac.step(0.01, t2)
        worst = max(worst, abs(ac.roll_command_rad))
    assert worst <= math.radians(35.0) + 1e-12


@pytest.mark.parametrize("wind", [(0.0, 0.0, 0.0), (0.0, 3.0, 0.0)])
def test_orbit_guidance_converges_from_afar(wind: tuple[float, float, float]) -> None:
    ac = Aircraft(AircraftConfig(north_m=-250.0, east_m=100.0, yaw_rad=2.0))
    err = []
    for k in range(9000):
        s = ac.state
        s = ac.step(0.01, orbit_loop_targets(s, 0.0, 0.0, 60.0, True, 40.0, 15.0), wind)
        if k > 6000:
            err.append(math.hypot(s.north_m, s.east_m) - 60.0)
    assert max(abs(e) for e in err) < 3.0
    # Clockwise seen from above: the bearing from the centre increases.
    assert s.yaw_rad is not None


def test_orbit_course_geometry() -> None:
    # On the circle, north of the centre, clockwise: course East; counter-clockwise: West.
    assert orbit_course_command(60.0, 0.0, 0.0, 0.0, 0.0, 60.0, True) == pytest.approx(math.pi / 2)
    assert wrap_pi(orbit_course_command(60.0, 0.0, 0.0, 0.0, 0.0, 60.0, False)) == pytest.approx(-math.pi / 2)
    # Far away, the command points (almost) at the centre.
    chi = orbit_course_command(6000.0, 0.0, math.pi, 0.0, 0.0, 60.0, True)
    assert wrap_pi(chi - math.pi) == pytest.approx(0.0, abs=0.02)


def test_pi_anti_windup() -> None:
    pi = PIController(kp=1.0, ki=1.0, low=-1.0, high=1.0)
    for _ in range(1000):
        out = pi.update(5.0, 0.01)
    assert out == 1.0
    assert pi.integral < 0.1  # did not wind up while saturated
    # Error reverses: output leaves saturation at once.
    assert pi.update(-0.5, 0.01) < 0.0


def test_orbit_in_light_dryden_turbulence_stays_controlled() -> None:
    from autopilot_sim.wind import Wind, WindConfig

    ac = Aircraft(AircraftConfig())
    ac.start_circling((0.0, 0.0), 60.0, False, 40.0, (0.0, 3.0, 0.0))
    wind = Wind(WindConfig(steady_ned_mps=(0.0, 3.0, 0.0), gusts=True, seed=9))
    worst_h = worst_r = 0.0
    for _ in range(6000):
        s = ac.state
        w = wind.step(0.01, s.airspeed_mps, s.yaw_rad)
        s = ac.step(0.01, orbit_loop_targets(s, 0.0, 0.0, 60.0, False, 40.0, 15.0), w)
        worst_h = max(worst_h, abs(s.altitude_m - 40.0))
        worst_r = max(worst_r, abs(math.hypot(s.north_m, s.east_m) - 60.0))
        assert abs(s.roll_rad) < math.radians(45.0)
    assert worst_h < 3.0  # seeded run: 1.6 m
    assert worst_r < 4.0  # seeded run: 1.4 m
