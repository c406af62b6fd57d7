"""Models of eq. (2)-(4), (8) against independent answers: scipy expm, quadrature, RK4, matrices."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad, solve_ivp
from scipy.linalg import expm

from planner.models import (
    accel_set_constraints,
    measurement_matrix,
    orientation_zoh,
    output_map,
    project_to_accel_set,
    stacked_step,
    target_matrices,
    target_step,
    uav_step,
    wind_constraint,
)
from planner.params import TrackingParams


@pytest.mark.parametrize(("speed", "alpha", "ts"), [(15.0, 2.0, 1.0), (12.0, 0.7, 0.5), (20.0, 5.0, 2.0)])
def test_orientation_zoh_matches_expm_and_quadrature(speed: float, alpha: float, ts: float) -> None:
    g = 9.81
    a_o = np.array([[0.0, g / speed], [0.0, -alpha]])
    b_o = np.array([0.0, alpha])
    phi_m, gamma = orientation_zoh(speed, alpha, g, ts)
    np.testing.assert_allclose(phi_m, expm(a_o * ts), rtol=1e-12, atol=1e-14)
    gamma_q = [quad(lambda t, i=i: float((expm(a_o * t) @ b_o)[i]), 0.0, ts, epsabs=1e-13)[0]
               for i in range(2)]
    np.testing.assert_allclose(gamma, gamma_q, rtol=1e-9, atol=1e-12)


def _small_angle_rhs(speed: float, alpha: float, g: float, u: float, w: np.ndarray):  # type: ignore[no-untyped-def]
    def rhs(_t: float, xi: np.ndarray) -> np.ndarray:
        return np.array([speed * math.cos(xi[2]) + w[0], speed * math.sin(xi[2]) + w[1],
                         g / speed * xi[3], -alpha * (xi[3] - u)])
    return rhs


def _integrate(xi0: np.ndarray, u: float, w: np.ndarray, ts: float) -> np.ndarray:
    sol = solve_ivp(_small_angle_rhs(15.0, 2.0, 9.81, u, w), (0.0, ts), xi0, method="DOP853",
                    rtol=1e-12, atol=1e-12)
    return np.asarray(sol.y[:, -1])


def test_uav_step_orientation_exact_and_position_second_order() -> None:
    rng = np.random.default_rng(1)
    w = np.array([3.0, -1.0])
    for _ in range(5):
        xi0 = np.array([10.0, -5.0, rng.uniform(-3, 3), rng.uniform(-0.5, 0.5)])
        u = float(rng.uniform(-0.6, 0.6))
        errs = []
        for ts in (0.2, 0.1):
            exact = _integrate(xi0, u, w, ts)
            step = uav_step(xi0, u, w, 15.0, 2.0, 9.81, ts)
            # heading and roll: exact ZOH solution of the linear orientation dynamics
            np.testing.assert_allclose(step[2:], exact[2:], atol=1e-10)
            errs.append(float(np.linalg.norm(step[:2] - exact[:2])))
        # local error of a second-order Lie series is O(Ts^3): halving Ts divides it by ~8
        assert 5.0 < errs[0] / errs[1] < 11.0
        assert errs[1] < 1e-2


def test_lie_series_one_second_accuracy() -> None:
    # at Table 1's Ts = 1 s the position error stays metre-level or below for moderate turns
    xi0 = np.array([0.0, 0.0, 0.3, 0.3])
    exact = _integrate(xi0, 0.3, np.zeros(2), 1.0)
    step = uav_step(xi0, 0.3, np.zeros(2), 15.0, 2.0, 9.81, 1.0)
    assert np.linalg.norm(step[:2] - exact[:2]) < 1.0


def test_target_step_matches_matrices() -> None:
    a, b = target_matrices(0.7)
    eta = np.array([1.0, 2.0, 3.0, -4.0])
    d = np.array([0.5, -1.5])
    np.testing.assert_allclose(target_step(eta, d, 0.7), a @ eta + b @ d, atol=1e-14)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_stacked_step_symbolic_equals_numeric(n: int) -> None:
    params = TrackingParams.for_aircraft(n)
    rng = np.random.default_rng(n)
    x = rng.normal(size=4 * n + 4) * np.tile([50, 50, 2, 0.3], n + 1)
    u = rng.uniform(-0.5, 0.5, size=n)
    d = rng.uniform(-1, 1, size=2)
    w = rng.uniform(-3, 3, size=2)
    xs, us, ds, ws = ca.SX.sym("x", 4 * n + 4), ca.SX.sym("u", n), ca.SX.sym("d", 2), ca.SX.sym("w", 2)
    fn = ca.Function("f", [xs, us, ds, ws], [stacked_step(xs, us, ds, ws, params)])
    numeric = stacked_step(x, u, d, w, params)
    assert isinstance(numeric, np.ndarray)
    assert numeric.shape == (4 * n + 4,)
    np.testing.assert_allclose(np.asarray(fn(x, u, d, w)).ravel(), numeric, rtol=1e-13, atol=1e-12)
    # block structure: each aircraft evolves on its own, the target by eq. (4)
    for j in range(n):
        np.testing.assert_allclose(
            numeric[4 * j: 4 * j + 4],
            uav_step(x[4 * j: 4 * j + 4], u[j], w, 15.0, params.roll_bandwidth_per_s[j], 9.81, 1.0),
        )
    np.testing.assert_allclose(numeric[4 * n:], target_step(x[4 * n:], d, 1.0))


@pytest.mark.parametrize("n", [1, 2, 3])
def test_output_map_is_c_of_eq8(n: int) -> None:
    x = np.arange(4 * n + 4, dtype=float)
    np.testing.assert_allclose(output_map(x, n), measurement_matrix(n) @ x)
    assert measurement_matrix(n).shape == (4 * n + 2, 4 * n + 4)


@settings(max_examples=200, deadline=None)
@given(
    vx=st.floats(-9.0, 9.0), vy=st.floats(-9.0, 9.0), dx=st.floats(-4.0, 4.0), dy=st.floats(-4.0, 4.0),
)
def test_accel_set_constraints_define_d(vx: float, vy: float, dx: float, dy: float) -> None:
    params = TrackingParams()
    v, d = np.array([vx, vy]), np.array([dx, dy])
    c = accel_set_constraints(v, d, params)
    inside = (np.linalg.norm(v + d * params.sample_period_s) <= params.max_target_speed_mps
              and np.max(np.abs(d)) <= params.max_target_accel_mps2)
    assert bool(np.all(c >= 0.0)) == inside
    if np.linalg.norm(v) < params.max_target_speed_mps:
        dp = project_to_accel_set(v, d, params, shrink=0.01)
        assert np.all(accel_set_constraints(v, dp, params) > 0.0)


def test_wind_constraint() -> None:
    params = TrackingParams()
    assert wind_constraint(np.array([0.0, 0.0]), params)[0] == pytest.approx(1.0)
    assert wind_constraint(np.array([7.5, 0.0]), params)[0] == pytest.approx(0.0)
    assert wind_constraint(np.array([6.0, 5.0]), params)[0] < 0.0
