"""Tests of the coordinated standoff baseline, in closed loop with the truth simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.baselines import StandoffGains, StandoffPlanner, default_standoff_radius_m
from planner.errors import InvalidMeasurementError, InvalidParameterError
from planner.params import TrackingParams
from planner.simulation import ConstantVelocityTarget, EvasiveTarget, TruthSimulation
from planner.types import Measurement, Planner, PlanStatus

G = 9.81


def _closed_loop(
    params: TrackingParams,
    sim: TruthSimulation,
    planner: StandoffPlanner,
    steps: int,
) -> dict[str, np.ndarray]:
    n = params.n_aircraft
    log: dict[str, list[np.ndarray]] = {
        "r": [],
        "u": [],
        "phase": [],
        "horizontal": [],
        "target": [],
        "wind": [],
    }
    for _ in range(steps):
        result = planner.step(sim.measure())
        assert result.status is PlanStatus.CONVERGED
        assert result.roll_commands_rad is not None
        assert result.state_estimate is not None
        assert result.wind_estimate_mps is not None
        x = sim.truth_state
        relative = x[: 4 * n].reshape(n, 4)[:, :2] - x[4 * n : 4 * n + 2]
        log["r"].append(sim.true_distances_m())
        log["u"].append(result.roll_commands_rad)
        log["phase"].append(np.arctan2(relative[:, 1], relative[:, 0]))
        log["horizontal"].append(np.linalg.norm(relative, axis=1))
        log["target"].append(result.state_estimate[4 * n :] - x[4 * n :])
        log["wind"].append(result.wind_estimate_mps - sim.wind_mps)
        sim.advance(result.roll_commands_rad)
    return {k: np.array(v) for k, v in log.items()}


def test_standoff_planner_is_a_planner() -> None:
    planner: Planner = StandoffPlanner(TrackingParams())
    assert planner is not None


def test_default_radius_is_flyable_and_about_74_m() -> None:
    params = TrackingParams()
    radius = default_standoff_radius_m(params)
    assert radius == pytest.approx(22.5**2 / (G * math.tan(math.radians(35.0))), rel=1e-3)
    assert radius == pytest.approx(73.7, abs=0.1)
    assert radius > 15.0**2 / (G * math.tan(params.max_roll_rad))


def test_on_the_circle_it_commands_the_steady_turn_roll() -> None:
    """A still-air orbit about a stationary target needs tan(phi) = s^2 / (g r_d) exactly."""
    params = TrackingParams.for_aircraft(1)
    radius = 80.0
    planner = StandoffPlanner(params, standoff_radius_m=radius, gains=StandoffGains(estimate_wind=False))
    phase = 0.8
    roll = math.atan(15.0**2 / (G * radius))
    uav = np.array([[radius * math.cos(phase), radius * math.sin(phase), phase + math.pi / 2, roll]])
    result = planner.step(Measurement(uav, np.zeros(2), np.array([roll]), 1e-6 * np.eye(2)))
    assert result.roll_commands_rad is not None
    # the finite-difference feed-forward of the field's rate is accurate to O(dt^2)
    assert result.roll_commands_rad[0] == pytest.approx(roll, abs=math.radians(0.5))
    # off the circle, heading tangent: outside it turns in harder, inside it turns less
    outside = uav.copy()
    outside[0, :2] *= 1.3
    inside = uav.copy()
    inside[0, :2] *= 0.8
    u_out = StandoffPlanner(params, radius).step(Measurement(outside, np.zeros(2), np.array([roll])))
    u_in = StandoffPlanner(params, radius).step(Measurement(inside, np.zeros(2), np.array([roll])))
    assert u_out.roll_commands_rad is not None
    assert u_in.roll_commands_rad is not None
    assert u_out.roll_commands_rad[0] > roll > u_in.roll_commands_rad[0]


@pytest.mark.parametrize("wind", [(0.0, 0.0), (3.0, 0.0)])
def test_two_aircraft_orbit_a_7_5_mps_target_phase_separated(wind: tuple[float, float]) -> None:
    params = TrackingParams()
    sim = TruthSimulation(
        params, target=ConstantVelocityTarget(velocity_mps=(7.5, 0.0)), wind_mps=wind, seed=2
    )
    planner = StandoffPlanner(params)
    log = _closed_loop(params, sim, planner, steps=360)
    steady = slice(60, None)  # 300 s after 60 s of transient
    assert np.max(log["r"][steady]) < 150.0
    assert np.all(np.abs(log["u"]) <= params.max_roll_rad + 1e-12)
    horizontal = log["horizontal"][steady]
    assert np.mean(horizontal) == pytest.approx(planner.standoff_radius_m, rel=0.15)
    separation = np.abs(
        (log["phase"][steady, 0] - log["phase"][steady, 1] + math.pi) % (2 * math.pi) - math.pi
    )
    assert np.mean(separation) == pytest.approx(math.pi / 2, abs=0.3)
    # the Kalman filter's target estimate beats the raw fused measurement (~5-6 m) and finds 7.5 m/s
    target_error = log["target"][steady]
    assert np.mean(np.linalg.norm(target_error[:, :2], axis=1)) < 5.0
    assert np.mean(np.linalg.norm(target_error[:, 2:], axis=1)) < 1.3  # ~0.95 m/s
    assert np.max(np.linalg.norm(log["wind"][steady], axis=1)) < 1.0


def test_three_aircraft_spread_by_pi_over_3() -> None:
    params = TrackingParams.for_aircraft(3)
    sim = TruthSimulation(
        params, target=ConstantVelocityTarget(velocity_mps=(5.0, 2.0)), wind_mps=(0.0, 2.0), seed=5
    )
    log = _closed_loop(params, sim, StandoffPlanner(params), steps=240)
    steady = slice(80, None)
    for j in (1, 2):
        lag = (log["phase"][steady, 0] - log["phase"][steady, j]) % (2 * math.pi)
        assert np.mean(lag) == pytest.approx(j * math.pi / 3, abs=0.35)
    assert np.max(log["r"][steady]) < 150.0


def test_converges_to_the_orbit_from_far_away_without_wind_estimation() -> None:
    params = TrackingParams()
    # ~200 m out: further away the camera's range error (~ rho^2 / h sigma_theta) makes the target
    # estimate too poor for any guidance (hundreds of metres at 700 m)
    x0 = np.array([200.0, -100.0, 0.0, 0.0, -150.0, 150.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    sim = TruthSimulation(params, target=EvasiveTarget(), wind_mps=(2.0, 1.0), seed=3, initial_state=x0)
    planner = StandoffPlanner(params, gains=StandoffGains(estimate_wind=False))
    log = _closed_loop(params, sim, planner, steps=150)
    np.testing.assert_array_equal(log["wind"][-1], -sim.wind_mps)  # ignored: estimate stays zero
    assert np.all(log["r"][:3] > 200.0)
    # the unmodelled 2.2 m/s wind distorts the orbit: ~0.7-1.4 r_d
    assert np.max(log["horizontal"][-60:]) < 1.5 * planner.standoff_radius_m
    assert np.min(log["horizontal"][-60:]) > 0.6 * planner.standoff_radius_m


def test_reset_forgets_the_past() -> None:
    params = TrackingParams()
    sim = TruthSimulation(params, seed=1)
    measurements = []
    for _ in range(5):
        measurements.append(sim.measure())
        sim.advance([0.1, 0.1])
    used = StandoffPlanner(params)
    for y in measurements:
        used.step(y)
    used.reset()
    fresh = StandoffPlanner(params)
    a = used.step(measurements[0])
    b = fresh.step(measurements[0])
    assert a.roll_commands_rad is not None
    assert b.roll_commands_rad is not None
    np.testing.assert_array_equal(a.roll_commands_rad, b.roll_commands_rad)
    assert a.state_estimate is not None
    assert b.state_estimate is not None
    np.testing.assert_array_equal(a.state_estimate, b.state_estimate)


def test_invalid_configuration_and_measurements_are_rejected() -> None:
    params = TrackingParams()
    with pytest.raises(InvalidParameterError):
        StandoffPlanner(params, standoff_radius_m=20.0)  # below the minimum turn radius
    with pytest.raises(InvalidParameterError):
        StandoffGains(max_radius_change=1.5)
    planner = StandoffPlanner(params)
    with pytest.raises(InvalidMeasurementError):
        planner.step(Measurement(np.zeros((3, 4)), np.zeros(2), np.zeros(3)))
