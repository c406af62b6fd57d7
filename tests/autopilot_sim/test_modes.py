"""Mode logic: ArduPlane's SET_ATTITUDE_TARGET axis selection and 3 s hold, guided loiter, CIRCLE,
PX4 OFFBOARD entry and loss failsafe. Expected values are derived by hand from ArduPlane's and PX4's
documented behaviour (see autopilot_sim.modes), not from the implementation."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from autopilot_sim.messages import AircraftState
from autopilot_sim.modes import (
    AttitudeSetpoint,
    ModeLogic,
    ModeParams,
    Orbit,
    PlaneMode,
    Profile,
    euler_from_quaternion,
    px4_custom_mode,
    quaternion_from_euler,
)

LIMIT = math.radians(35.0)


def state_at(north: float = 0.0, east: float = 0.0, alt: float = 40.0, yaw: float = 0.0) -> AircraftState:
    return AircraftState(
        0.0,
        north,
        east,
        -alt,
        15.0 * math.cos(yaw),
        15.0 * math.sin(yaw),
        0.0,
        15.0,
        0.0,
        0.0,
        0.0,
        0.0,
        yaw,
        0.0,
        0.0,
        0.0,
        15.0,
        0.0,
        0.0,
        0.5,
    )


def plane(profile: Profile = Profile.ARDUPILOT) -> ModeLogic:
    return ModeLogic(profile, ModeParams(roll_limit_rad=LIMIT), Orbit(0.0, 0.0, 60.0, True, 40.0))


def sp(type_mask: int, roll: float = 0.3, pitch: float = 0.1, thrust: float = 0.7) -> AttitudeSetpoint:
    return AttitudeSetpoint(type_mask, roll, pitch, 0.0, thrust)


def forced_axes(ml: ModeLogic, s: AircraftState, t: float) -> tuple[bool, bool, bool]:
    lt = ml.loop_targets(s, t)
    return lt.roll_rad is not None, lt.pitch_rad is not None, lt.throttle is not None


# type_mask bits (set = ignore): 0 roll rate, 1 pitch rate, 2 yaw rate, 6 throttle, 7 attitude.
# ArduPlane forces roll if (attitude or roll-rate bit clear), pitch if (attitude or pitch-rate bit
# clear), throttle if the throttle bit is clear.
@pytest.mark.parametrize(
    ("type_mask", "expected"),
    [
        (0b11000110, (True, False, False)),  # 198, docs/INTERFACES.md: roll only
        (0b11000100, (True, True, False)),  # 196: roll and pitch
        (0b00000000, (True, True, True)),  # nothing ignored: everything
        (0b11111111, (False, False, False)),  # everything ignored
        (0b01111111, (True, True, False)),  # attitude used, throttle ignored
        (0b10111111, (False, False, True)),  # throttle only
        (0b11111101, (False, True, False)),  # pitch only
        (0b11000111, (False, False, False)),  # all rate bits set, attitude ignored
    ],
)
def test_type_mask_selects_axes_as_arduplane(type_mask: int, expected: tuple[bool, bool, bool]) -> None:
    ml = plane()
    s = state_at()
    assert ml.set_plane_mode(PlaneMode.GUIDED, s)
    assert ml.attitude_target(sp(type_mask), 1.0)
    assert forced_axes(ml, s, 1.5) == expected


def test_attitude_target_is_ignored_outside_guided() -> None:
    ml = plane()
    s = state_at()
    for mode in (PlaneMode.LOITER, PlaneMode.CIRCLE, PlaneMode.RTL):
        assert ml.set_plane_mode(mode, s)
        assert not ml.attitude_target(sp(198), 1.0)
    assert ml.set_plane_mode(PlaneMode.GUIDED, s)
    assert ml.attitude_target(sp(198), 1.0)


def test_forced_roll_lasts_3_s_then_guided_loiter_about_the_entry_point() -> None:
    ml = plane()
    entry = state_at(north=300.0, east=-200.0, alt=45.0)
    assert ml.set_plane_mode(PlaneMode.GUIDED, entry)
    assert ml.custom_mode == 15
    assert ml.is_externally_steered
    # Without setpoints: loiter about the entry point at WP_LOITER_RAD and the entry altitude.
    lt = ml.loop_targets(entry, 0.5)
    assert lt.roll_rad is None
    assert lt.course_rad is not None
    assert ml.orbit == Orbit(300.0, -200.0, 60.0, True, 45.0)
    assert ml.attitude_target(sp(198, roll=0.25), 10.0)
    assert ml.loop_targets(entry, 10.0).roll_rad == pytest.approx(0.25)
    assert ml.loop_targets(entry, 12.99).roll_rad == pytest.approx(0.25)
    released = ml.loop_targets(entry, 13.0)
    assert released.roll_rad is None
    assert released.course_rad is not None
    assert released.altitude_m == 45.0
    # A refresh before the 3 s elapse extends the hold.
    assert ml.attitude_target(sp(198, roll=-0.1), 14.0)
    assert ml.attitude_target(sp(198, roll=-0.2), 16.5)
    assert ml.loop_targets(entry, 19.4).roll_rad == pytest.approx(-0.2)
    assert ml.loop_targets(entry, 19.6).roll_rad is None


@given(st.floats(-3.0, 3.0))
def test_forced_roll_is_clamped_to_the_roll_limit(roll: float) -> None:
    ml = plane()
    s = state_at()
    ml.set_plane_mode(PlaneMode.GUIDED, s)
    ml.attitude_target(sp(198, roll=roll), 0.0)
    got = ml.loop_targets(s, 0.1).roll_rad
    assert got is not None
    assert abs(got) <= LIMIT + 1e-12
    assert got == pytest.approx(max(-LIMIT, min(LIMIT, roll)))


def test_roll_limit_follows_new_params() -> None:
    ml = plane()
    s = state_at()
    ml.set_plane_mode(PlaneMode.GUIDED, s)
    ml.set_params(ModeParams(roll_limit_rad=math.radians(20.0)))
    ml.attitude_target(sp(198, roll=math.radians(30.0)), 0.0)
    assert ml.loop_targets(s, 0.0).roll_rad == pytest.approx(math.radians(20.0))


def test_circle_banks_at_a_third_of_the_roll_limit_and_holds_altitude() -> None:
    ml = plane()
    s = state_at(alt=52.0)
    assert ml.set_plane_mode(PlaneMode.CIRCLE, s)
    lt = ml.loop_targets(s, 0.0)
    assert lt.roll_rad == pytest.approx(LIMIT / 3.0)
    assert lt.altitude_m == 52.0


def test_loiter_and_rtl_orbits() -> None:
    ml = plane()
    here = state_at(north=100.0, east=50.0, alt=42.0)
    assert ml.set_plane_mode(PlaneMode.LOITER, here)
    assert ml.orbit == Orbit(100.0, 50.0, 60.0, True, 42.0)
    assert ml.set_plane_mode(PlaneMode.RTL, here)
    assert ml.orbit.center_north_m == 0.0
    assert ml.orbit.center_east_m == 0.0
    assert ml.orbit.altitude_m == 100.0  # ALT_HOLD_RTL default 100 m


def test_unflown_and_unknown_modes_are_refused() -> None:
    ml = plane()
    s = state_at()
    for mode in (0, 2, 5, 10, 13, 99, -1):
        assert not ml.set_plane_mode(mode, s)
    assert ml.custom_mode == PlaneMode.LOITER


def test_px4_custom_mode_encoding() -> None:
    assert px4_custom_mode(6) == 6 << 16
    assert px4_custom_mode(4, 3) == (4 << 16) | (3 << 24)
    ml = plane(Profile.PX4)
    assert ml.custom_mode == px4_custom_mode(4, 3)  # starts in Hold (AUTO.LOITER)


def test_px4_offboard_needs_a_stream_above_2hz_for_more_than_1s() -> None:
    ml = plane(Profile.PX4)
    s = state_at()
    assert not ml.set_px4_mode(6, 0, s, 0.0)  # no stream at all
    t = 0.0
    while t < 0.8:  # 5 Hz for 0.8 s: too short
        ml.attitude_target(sp(0), t)
        t += 0.2
    assert not ml.set_px4_mode(6, 0, s, 0.8)
    while t < 1.3:
        ml.attitude_target(sp(0), t)
        t += 0.2
    assert ml.set_px4_mode(6, 0, s, t - 0.2)
    assert ml.is_externally_steered
    assert ml.custom_mode == px4_custom_mode(6)
    lt = ml.loop_targets(s, t)
    assert lt.roll_rad == pytest.approx(0.3)
    assert lt.pitch_rad == pytest.approx(0.1)
    assert lt.throttle == pytest.approx(0.7)  # attitude + thrust, no TECS


def test_px4_slow_stream_does_not_qualify() -> None:
    ml = plane(Profile.PX4)
    s = state_at()
    for i in range(6):  # 1 Hz for 5 s
        ml.attitude_target(sp(0), float(i))
    assert not ml.set_px4_mode(6, 0, s, 5.0)


def test_px4_offboard_loss_fails_safe_to_hold_after_com_of_loss_t() -> None:
    ml = plane(Profile.PX4)
    s = state_at(north=20.0, east=30.0)
    for i in range(8):
        ml.attitude_target(sp(0), i * 0.2)
    assert ml.set_px4_mode(6, 0, s, 1.4)
    assert ml.update(s, 2.3) is None  # 0.9 s since the last setpoint
    assert ml.update(s, 2.5) is not None  # > 1 s: failsafe
    assert ml.custom_mode == px4_custom_mode(4, 3)
    assert ml.orbit.center_north_m == 20.0
    assert ml.orbit.center_east_m == 30.0
    assert ml.offboard_failsafes == 1


@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_quaternion_euler_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = quaternion_from_euler(roll, pitch, yaw)
    assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
    e = euler_from_quaternion(q)
    assert e is not None
    r2, p2, y2 = e
    assert p2 == pytest.approx(pitch, abs=1e-6)
    if abs(pitch) < 1.5:  # away from gimbal lock roll and yaw are unique
        assert math.remainder(r2 - roll, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
        assert math.remainder(y2 - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)


def test_degenerate_quaternions_are_rejected() -> None:
    assert euler_from_quaternion((0.0, 0.0, 0.0, 0.0)) is None
    assert euler_from_quaternion((math.nan, 0.0, 0.0, 1.0)) is None
    assert euler_from_quaternion((math.inf, 0.0, 0.0, 1.0)) is None
    # Unnormalised quaternions are normalised (roll 0.4 scaled by 3).
    q = tuple(3.0 * c for c in quaternion_from_euler(0.4, 0.0, 0.0))
    e = euler_from_quaternion(q)  # type: ignore[arg-type]
    assert e is not None
    assert e[0] == pytest.approx(0.4)
