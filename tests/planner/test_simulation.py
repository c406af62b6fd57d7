"""Tests of the truth simulation against analytic answers and Monte Carlo statistics (Table 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import InvalidParameterError
from planner.geolocation import camera_geolocation_covariance, fuse_geolocations
from planner.params import TrackingParams
from planner.simulation import (
    CasualDriverTarget,
    ConstantVelocityTarget,
    EvasiveTarget,
    TruthSimulation,
    default_initial_state,
    project_target_acceleration,
)
from planner.types import Measurement

G = 9.81


def _fit_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic least-squares circle fit (Kasa): x^2 + y^2 + D x + E y + F = 0."""
    a = np.column_stack([points[:, 0], points[:, 1], np.ones(len(points))])
    b = -(points[:, 0] ** 2 + points[:, 1] ** 2)
    (d, e, f), *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = np.array([-d / 2.0, -e / 2.0])
    return centre, float(math.sqrt(centre @ centre - f))


def _single_aircraft_state(psi: float, phi: float) -> np.ndarray:
    return np.array([0.0, 0.0, psi, phi, 500.0, 500.0, 0.0, 0.0])


@pytest.mark.parametrize("roll_deg", [10.0, 25.0, 35.0])
def test_steady_turn_radius_is_s2_over_g_tan_phi(roll_deg: float) -> None:
    params = TrackingParams.for_aircraft(1)
    roll = math.radians(roll_deg)
    sim = TruthSimulation(params, wind_mps=(0.0, 0.0), initial_state=_single_aircraft_state(0.3, roll))
    points = []
    for _ in range(30):
        sim.advance([roll])
        points.append(sim.truth_state[:2])
    _, radius = _fit_circle(np.array(points))
    expected = 15.0**2 / (G * math.tan(roll))
    assert radius == pytest.approx(expected, rel=1e-4)
    # heading rate (g / s) tan(phi): 30 s of turning
    assert sim.truth_state[2] - 0.3 == pytest.approx(30.0 * G / 15.0 * math.tan(roll), rel=1e-6)


def test_full_loop_at_max_roll_takes_the_papers_13_72_s() -> None:
    params = TrackingParams.for_aircraft(1)
    period = 2.0 * math.pi * 15.0 / (G * math.tan(params.max_roll_rad))
    assert period == pytest.approx(13.72, abs=0.01)  # paper, section 0.4


def test_ground_velocity_is_air_velocity_plus_wind() -> None:
    params = TrackingParams.for_aircraft(1)
    wind = np.array([3.0, -2.0])
    psi0 = 0.7
    straight = TruthSimulation(params, wind_mps=wind, initial_state=_single_aircraft_state(psi0, 0.0))
    straight.advance([0.0])
    expected = (15.0 * np.array([math.cos(psi0), math.sin(psi0)]) + wind) * params.sample_period_s
    np.testing.assert_allclose(straight.truth_state[:2], expected, rtol=1e-12)

    # In a steady turn with wind, the track minus the wind drift is the still-air circle.
    roll = math.radians(30.0)
    turning = TruthSimulation(params, wind_mps=wind, initial_state=_single_aircraft_state(psi0, roll))
    points = []
    for _ in range(25):
        turning.advance([roll])
        points.append(turning.truth_state[:2] - wind * turning.time_s)
    _, radius = _fit_circle(np.array(points))
    assert radius == pytest.approx(15.0**2 / (G * math.tan(roll)), rel=1e-4)


def test_roll_follows_first_order_lag_with_zero_order_hold() -> None:
    params = TrackingParams.for_aircraft(1, roll_bandwidth_per_s=(1.3,))
    sim = TruthSimulation(params, initial_state=_single_aircraft_state(0.0, 0.1))
    sim.advance([-0.4])
    expected = -0.4 + (0.1 + 0.4) * math.exp(-1.3 * params.sample_period_s)
    assert sim.truth_state[3] == pytest.approx(expected, rel=1e-6)  # RK4 at 20 substeps


def test_roll_commands_are_clipped_and_reported_as_applied() -> None:
    params = TrackingParams()
    sim = TruthSimulation(params)
    first = sim.measure()
    np.testing.assert_allclose(first.applied_roll_input_rad, sim.truth_state[[3, 7]])
    sim.advance([2.0, -2.0])
    np.testing.assert_allclose(
        sim.measure().applied_roll_input_rad, [params.max_roll_rad, -params.max_roll_rad]
    )
    assert sim.step_index == 1
    assert sim.time_s == pytest.approx(params.sample_period_s)


def test_constant_velocity_target_moves_in_a_straight_line() -> None:
    sim = TruthSimulation(TrackingParams(), target=ConstantVelocityTarget(velocity_mps=(7.5, 0.0)))
    for _ in range(10):
        sim.advance([0.0, 0.0], target_accel_mps2=[1.0, 1.0])  # ignored by this behaviour
    np.testing.assert_allclose(sim.truth_state[8:], [75.0, 0.0, 7.5, 0.0], atol=1e-12)


def test_evasive_target_applies_a_feasible_request_exactly_per_eq_4() -> None:
    params = TrackingParams()
    sim = TruthSimulation(params, target=EvasiveTarget())
    d = np.array([1.0, -0.5])
    for _ in range(3):
        sim.advance([0.0, 0.0], target_accel_mps2=d)
    t = 3.0 * params.sample_period_s
    np.testing.assert_allclose(sim.truth_state[8:10], 0.5 * d * t * t, atol=1e-12)
    np.testing.assert_allclose(sim.truth_state[10:], d * t, atol=1e-12)


_velocity = st.tuples(st.floats(-10.0, 10.0), st.floats(-10.0, 10.0)).filter(lambda v: math.hypot(*v) <= 10.0)
_request = st.tuples(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0))


@settings(max_examples=300, deadline=None)
@given(v=_velocity, a=_request, probe=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)))
def test_projection_onto_d_is_feasible_and_optimal(
    v: tuple[float, float], a: tuple[float, float], probe: tuple[float, float]
) -> None:
    params = TrackingParams()
    d_bar, v_bar, ts = params.max_target_accel_mps2, params.max_target_speed_mps, params.sample_period_s
    d = project_target_acceleration(a, v, d_bar, v_bar, ts)
    assert np.max(np.abs(d)) <= d_bar + 1e-12
    assert np.linalg.norm(np.array(v) + d * ts) <= v_bar + 1e-9
    # Variational inequality of a projection onto a convex set: (a - d) . (q - d) <= 0 for all q in D.
    q = np.array(probe) * d_bar
    if np.linalg.norm(np.array(v) + q * ts) <= v_bar:
        assert (np.array(a) - d) @ (q - d) <= 1e-7 * (1.0 + np.linalg.norm(np.array(a)))
    # A feasible request is returned unchanged (projection is idempotent).
    np.testing.assert_allclose(project_target_acceleration(d, v, d_bar, v_bar, ts), d, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(requests=st.lists(_request, min_size=5, max_size=30))
def test_evasive_target_never_exceeds_the_bounds_of_d(requests: list[tuple[float, float]]) -> None:
    params = TrackingParams()
    sim = TruthSimulation(params, target=EvasiveTarget(), substeps=1)
    for request in requests:
        before = sim.truth_state[10:]
        sim.advance([0.0, 0.0], target_accel_mps2=request)
        after = sim.truth_state[10:]
        applied = (after - before) / params.sample_period_s
        assert np.max(np.abs(applied)) <= params.max_target_accel_mps2 + 1e-9
        assert np.linalg.norm(after) <= params.max_target_speed_mps + 1e-9


def test_casual_driver_is_bounded_smooth_varied_and_seeded() -> None:
    params = TrackingParams()
    velocities = []
    for seed in (1, 1, 2):
        sim = TruthSimulation(params, target=CasualDriverTarget(seed=seed), substeps=1)
        v = []
        for _ in range(600):
            sim.advance([0.0, 0.0])
            v.append(sim.truth_state[10:])
        velocities.append(np.array(v))
    v = velocities[0]
    np.testing.assert_array_equal(v, velocities[1])
    assert not np.array_equal(v, velocities[2])
    speed = np.linalg.norm(v, axis=1)
    accel = np.diff(v, axis=0) / params.sample_period_s
    assert speed.max() <= params.max_target_speed_mps + 1e-9
    assert np.abs(accel).max() <= params.max_target_accel_mps2 + 1e-9
    assert speed.max() > 4.0  # it cruises
    moving = speed > 2.0
    course = np.unwrap(np.arctan2(v[moving, 1], v[moving, 0]))
    assert np.ptp(course) > math.radians(45.0)  # it turns
    assert np.any(speed[60:] < 0.5)  # it stops (after having started)


def test_default_initial_state_is_the_warm_up_circle() -> None:
    for n in (1, 2, 3):
        params = TrackingParams.for_aircraft(n)
        x0 = default_initial_state(params)
        uav = x0[: 4 * n].reshape(n, 4)
        np.testing.assert_allclose(np.linalg.norm(uav[:, :2], axis=1), 60.0)
        np.testing.assert_allclose(np.tan(uav[:, 3]), 15.0**2 / (G * 60.0))
        # heading tangent (counter-clockwise): velocity perpendicular to the radius
        heading = np.column_stack([np.cos(uav[:, 2]), np.sin(uav[:, 2])])
        np.testing.assert_allclose(np.sum(heading * uav[:, :2], axis=1), 0.0, atol=1e-9)
        # holding the steady roll keeps every aircraft on the circle about a stationary target
        sim = TruthSimulation(params, target=EvasiveTarget(), initial_state=x0)
        for _ in range(40):
            sim.advance(uav[:, 3])
            np.testing.assert_allclose(sim.true_distances_m(), np.hypot(60.0, params.altitudes_m), rtol=1e-6)
        assert isinstance(sim.measure(), Measurement)
        assert sim.measure().uav_states.shape == (n, 4)


def test_runs_are_deterministic_for_a_seed() -> None:
    def run(seed: int) -> np.ndarray:
        sim = TruthSimulation(
            TrackingParams(), target=CasualDriverTarget(seed=3), wind_mps=(3.0, 0.0), seed=seed
        )
        out = []
        for k in range(20):
            y = sim.measure()
            out.append(y.output_vector())
            sim.advance([0.1 * math.sin(k), -0.2])
        return np.array(out)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_aircraft_measurement_noise_matches_table_1() -> None:
    params = TrackingParams()
    sim = TruthSimulation(params, seed=11)
    truth = sim.truth_state[:8].reshape(2, 4)
    errors = np.array([sim.measure().uav_states - truth for _ in range(4000)]).reshape(-1, 4)
    std = errors.std(axis=0)
    # 8000 samples per column: the standard error of a standard deviation is ~0.8 %.
    np.testing.assert_allclose(std, [2.5, 2.5, math.radians(3.0), math.radians(3.0)], rtol=0.04)
    np.testing.assert_allclose(errors.mean(axis=0) / std, 0.0, atol=0.05)
    assert abs(np.corrcoef(errors[:, 0], errors[:, 1])[0, 1]) < 0.05


def test_fused_target_noise_matches_the_fused_covariance_of_eq_7() -> None:
    params = TrackingParams()
    x0 = default_initial_state(params)
    x0[0:2] = [30.0, 40.0]  # aircraft 1 at 50 m horizontal range, aircraft 2 at 60 m on the far side
    sim = TruthSimulation(params, initial_state=x0, seed=4)
    truth = sim.truth_state
    true_covariances = np.array(
        [
            camera_geolocation_covariance(
                np.array([*truth[4 * j : 4 * j + 2], params.altitudes_m[j]]), truth[8:10], params.noise
            )
            for j in range(2)
        ]
    )
    _, fused_true = fuse_geolocations(np.zeros((2, 2)), true_covariances)
    noise = []
    reported = []
    for _ in range(5000):
        y = sim.measure()
        noise.append(sim.last_fused_noise_m)
        np.testing.assert_allclose(y.target_position_m - truth[8:10], noise[-1])
        reported.append(y.target_covariance_m2)
    noise_arr = np.array(noise)
    sample = np.cov(noise_arr.T)
    # the sample covariance of n_g is the fused P of the true geometry (weights from noisy P_hat
    # cost almost nothing), and the reported P_hat averages close to it
    assert np.linalg.norm(sample - fused_true) / np.linalg.norm(fused_true) < 0.08
    assert np.linalg.norm(np.mean(reported, axis=0) - fused_true) / np.linalg.norm(fused_true) < 0.15
    # P_hat_j is evaluated at the camera's own (noisy) geolocation, so the weights correlate with
    # the errors: a small bias towards the aircraft (documented); it must stay small.
    assert np.all(np.abs(noise_arr.mean(axis=0)) < 0.15 * np.sqrt(np.diag(fused_true)))
    # Mahalanobis norm w.r.t. the optimal (true-P) BLUE covariance: chi-square with 2 dof would have
    # mean 2; weights from P_hat can only do a little worse than the optimum, never much better.
    mahalanobis = np.einsum("ki,ij,kj->k", noise_arr, np.linalg.inv(fused_true), noise_arr)
    assert 1.9 < mahalanobis.mean() < 2.3


def test_invalid_inputs_are_rejected() -> None:
    params = TrackingParams()
    with pytest.raises(InvalidParameterError):
        TruthSimulation(params, initial_state=np.zeros(5))
    with pytest.raises(InvalidParameterError):
        TruthSimulation(params, target=ConstantVelocityTarget(velocity_mps=(20.0, 0.0)))
    with pytest.raises(InvalidParameterError):
        TruthSimulation(params, wind_mps=(np.nan, 0.0))
    sim = TruthSimulation(params)
    with pytest.raises(InvalidParameterError):
        sim.advance([0.0])
    with pytest.raises(InvalidParameterError):
        sim.advance([0.0, np.inf])
    with pytest.raises(InvalidParameterError):
        sim.advance([0.0, 0.0], target_accel_mps2=[1.0])
