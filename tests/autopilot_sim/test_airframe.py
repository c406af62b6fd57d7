"""Airframe tests: trim equilibria, kinematics identities, the kinematic model against eq. (2)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot_sim.airframe.kinematic import KinematicAirframe, KinematicParams
from autopilot_sim.airframe.params import MY_TWIN_DREAM, AirframeParams
from autopilot_sim.airframe.six_dof import SixDofAirframe, euler_from_quaternion, quaternion_from_euler, trim
from autopilot_sim.errors import InvalidConfigError, TrimError


def test_level_trim_at_15_mps_is_far_from_stall() -> None:
    t = trim(MY_TWIN_DREAM, 15.0)
    assert t.residual < 1e-9
    assert 0.0 < t.alpha_rad < math.radians(8.0) < MY_TWIN_DREAM.stall_alpha_rad
    assert 0.2 < t.throttle < 0.8
    assert t.roll_rad == 0.0
    assert abs(t.aileron_rad) < 1e-9
    assert abs(t.rudder_rad) < 1e-9
    # Lift balances weight: with alpha small, C_L ~ m g / (q S).
    q_s = 0.5 * MY_TWIN_DREAM.air_density_kgpm3 * 15.0**2 * MY_TWIN_DREAM.wing_area_m2
    cl = (
        MY_TWIN_DREAM.c_l_0
        + MY_TWIN_DREAM.c_l_alpha * t.alpha_rad
        + MY_TWIN_DREAM.c_l_delta_e * t.elevator_rad
    )
    assert cl * q_s == pytest.approx(MY_TWIN_DREAM.mass_kg * MY_TWIN_DREAM.gravity_mps2, rel=0.03)


def test_open_loop_trim_is_an_equilibrium() -> None:
    t = trim(MY_TWIN_DREAM, 15.0)
    af = SixDofAirframe(MY_TWIN_DREAM, t.state(0.0, 0.0, 40.0, 0.3))
    for _ in range(300):  # 3 s open loop (the airframe is not stable forever without feedback)
        af.step(0.01, t.aileron_rad, t.elevator_rad, t.rudder_rad, t.throttle)
    va, alpha, _ = af.air_data()
    assert va == pytest.approx(15.0, abs=1e-6)
    assert alpha == pytest.approx(t.alpha_rad, abs=1e-6)
    assert -af.x[2] == pytest.approx(40.0, abs=1e-5)
    assert math.hypot(af.x[0], af.x[1]) == pytest.approx(45.0, rel=1e-6)


def test_turn_trim_bank_matches_coordinated_turn() -> None:
    for radius, cw in ((60.0, True), (40.0, False), (120.0, True)):
        t = trim(MY_TWIN_DREAM, 15.0, radius, cw)
        expected = math.atan(15.0**2 / (MY_TWIN_DREAM.gravity_mps2 * radius))
        assert t.roll_rad == pytest.approx(expected if cw else -expected, abs=math.radians(0.3))
        af = SixDofAirframe(MY_TWIN_DREAM, t.state(0.0, 0.0, 40.0, 0.0))
        psi0 = af.euler()[2]
        for _ in range(100):
            af.step(0.01, t.aileron_rad, t.elevator_rad, t.rudder_rad, t.throttle)
        dpsi = math.remainder(af.euler()[2] - psi0, 2.0 * math.pi)
        assert dpsi == pytest.approx(t.turn_rate_radps * 1.0, rel=1e-4)


def test_trim_fails_when_impossible() -> None:
    with pytest.raises(TrimError):
        trim(MY_TWIN_DREAM, 6.0)  # below stall speed: no equilibrium within the envelope


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-3.0, 3.0),
    st.floats(-1.4, 1.4),
    st.floats(-3.1, 3.1),
)
def test_quaternion_euler_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = quaternion_from_euler(roll, pitch, yaw)
    assert math.fsum(c * c for c in q) == pytest.approx(1.0)
    r2, p2, y2 = euler_from_quaternion(*q)
    assert math.remainder(r2 - roll, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert p2 == pytest.approx(pitch, abs=1e-9)
    assert math.remainder(y2 - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_wind_change_keeps_inertial_velocity() -> None:
    t = trim(MY_TWIN_DREAM, 15.0)
    af = SixDofAirframe(MY_TWIN_DREAM, t.state(0.0, 0.0, 40.0, 0.7))
    before = af.ground_velocity()
    af.set_wind(2.0, -3.0, 0.5)
    after = af.ground_velocity()
    assert after == pytest.approx(before, abs=1e-12)
    va, _, _ = af.air_data()
    # Air-relative velocity = ground - wind.
    expect = math.dist(before, (2.0, -3.0, 0.5))
    assert va == pytest.approx(expect, rel=1e-12)


def test_params_validation() -> None:
    with pytest.raises(InvalidConfigError):
        AirframeParams(mass_kg=-1.0)
    with pytest.raises(InvalidConfigError):
        AirframeParams(jx_kgm2=0.01, jz_kgm2=0.01, jxz_kgm2=0.05)
    with pytest.raises(InvalidConfigError):
        KinematicParams(roll_time_constant_s=0.0)


def test_kinematic_constant_bank_radius_uses_tan_phi() -> None:
    phi = math.radians(30.0)
    af = KinematicAirframe(KinematicParams(), 0.0, 0.0, 40.0, 0.0, 15.0, roll_rad=phi)
    pts = []
    for _ in range(2000):
        af.step(0.01, phi, 40.0, 15.0)
        pts.append((af.north_m, af.east_m))
    r_expected = 15.0**2 / (9.81 * math.tan(phi))  # 39.73 m; the small-angle form would give 45.9 m
    # Starting at the origin heading North in a right turn, the circle's centre is (0, R) exactly.
    radii = [math.hypot(n, e - r_expected) for n, e in pts]
    assert max(abs(r - r_expected) for r in radii) < 1e-3 * r_expected


def test_kinematic_roll_is_first_order() -> None:
    tau = 0.7
    af = KinematicAirframe(KinematicParams(roll_time_constant_s=tau), 0.0, 0.0, 40.0, 0.0, 15.0)
    step = math.radians(20.0)
    for _ in range(70):
        af.step(0.01, step, 40.0, 15.0)
    assert af.roll_rad == pytest.approx(step * (1.0 - math.exp(-1.0)), rel=1e-6)
