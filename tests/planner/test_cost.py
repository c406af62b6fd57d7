"""g(x) of eq. (9) and J_k of eq. (10) against direct numpy computations with the matrices of eq. (4), (8)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from planner.cost import condensed_cost, squared_distances, stage_cost, tracking_cost
from planner.models import measurement_matrix, simulate
from planner.params import TrackingParams


def _r2(x: np.ndarray, params: TrackingParams) -> np.ndarray:
    n = params.n_aircraft
    tgt = np.array([x[4 * n], x[4 * n + 1], 0.0])
    return np.array([np.linalg.norm(np.array([x[4 * j], x[4 * j + 1], params.altitudes_m[j]]) - tgt) ** 2
                     for j in range(n)])


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_stage_cost_against_fused_covariance_form(n: int) -> None:
    params = TrackingParams.for_aircraft(n)
    rng = np.random.default_rng(n)
    for _ in range(20):
        x = rng.normal(size=4 * n + 4) * 80.0
        r2 = _r2(x, params)
        np.testing.assert_allclose(squared_distances(x, params), r2, rtol=1e-12)
        # (sum_j (r_j^2 I)^-1)^-1 is the scalar fused-covariance analogue of eq. (7)
        fused = np.linalg.inv(sum(np.linalg.inv(r * np.eye(2)) for r in r2))[0, 0]
        expected = params.beta1 * fused + params.beta2 * r2.sum()
        assert stage_cost(x, params) == pytest.approx(expected, rel=1e-12)
        if n == 2:
            eq9 = params.beta1 * r2[0] * r2[1] / (r2[0] + r2[1]) + params.beta2 * (r2[0] + r2[1])
            assert stage_cost(x, params) == pytest.approx(eq9, rel=1e-12)


def _random_window(params: TrackingParams, seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    n, big_l, big_k = params.n_aircraft, params.past_horizon, params.future_horizon
    x0 = np.concatenate([np.concatenate([rng.normal(size=2) * 60, [rng.uniform(-3, 3), 0.1]])
                         for _ in range(n)] + [np.array([0.0, 0.0, 5.0, 1.0])])
    u_past = [rng.uniform(-0.5, 0.5, n) for _ in range(big_l)]
    u_fut = [rng.uniform(-0.5, 0.5, n) for _ in range(big_k)]
    d = [rng.uniform(-1, 1, 2) for _ in range(big_l + big_k)]
    w = rng.uniform(-3, 3, 2)
    ys = [rng.normal(size=4 * n + 2) * 30 for _ in range(big_l + 1)]
    return x0, u_past, u_fut, d, w, ys


@pytest.mark.parametrize("n", [1, 2, 3])
def test_tracking_cost_against_direct_sum(n: int) -> None:
    params = TrackingParams.for_aircraft(n)
    big_l, big_k = params.past_horizon, params.future_horizon
    x0, u_past, u_fut, d, w, ys = _random_window(params, 7 + n)
    states = simulate(x0, u_past + u_fut, d, w, params)
    c = measurement_matrix(n)
    expected = 0.0
    for ell in range(big_l, big_l + big_k + 1):
        r2 = _r2(states[ell], params)
        expected += params.beta1 / np.sum(1.0 / r2) + params.beta2 * r2.sum()
    for i in range(big_k):
        roll = states[big_l + i][3:4 * n:4]
        expected += params.lambda_u * float(np.sum((u_fut[i] - roll) ** 2))
    expected -= params.lambda_d * float(sum(np.sum(di**2) for di in d))
    expected -= params.lambda_n * float(sum(np.sum((ys[i] - c @ states[i]) ** 2) for i in range(big_l + 1)))
    assert tracking_cost(states, u_fut, d, ys, params) == pytest.approx(expected, rel=1e-12)
    assert condensed_cost(x0, u_past, u_fut, d, w, ys, params) == pytest.approx(expected, rel=1e-12)


def test_condensed_cost_symbolic_equals_numeric() -> None:
    params = TrackingParams()
    n, big_l, big_k = params.n_aircraft, params.past_horizon, params.future_horizon
    x0, u_past, u_fut, d, w, ys = _random_window(params, 3)
    xs = ca.SX.sym("x", 4 * n + 4)
    us = ca.SX.sym("u", n * big_k)
    ds = ca.SX.sym("d", 2 * (big_l + big_k))
    ws = ca.SX.sym("w", 2)
    expr = condensed_cost(xs, u_past, [us[n * i: n * i + n] for i in range(big_k)],
                          [ds[2 * i: 2 * i + 2] for i in range(big_l + big_k)], ws, ys, params)
    fn = ca.Function("j", [xs, us, ds, ws], [expr])
    value = float(fn(x0, np.concatenate(u_fut), np.concatenate(d), w))
    assert value == pytest.approx(condensed_cost(x0, u_past, u_fut, d, w, ys, params), rel=1e-12)


def test_tracking_cost_rejects_wrong_lengths() -> None:
    params = TrackingParams()
    with pytest.raises(ValueError, match="states"):
        tracking_cost([np.zeros(12)] * 3, [], [], [], params)


@pytest.mark.parametrize("n", [1, 2])
def test_noise_weighted_residuals_are_the_aircraft_channels_whitened_by_their_noise(n: int) -> None:
    # independent form: lambda_n sigma_pos^2 (y - C x)^T R^-1 (y - C x) with R the covariance of the
    # aircraft's measured (E, N, psi, phi) and the target channels at sigma_pos^2 (weight 1)
    params = TrackingParams.for_aircraft(n, mhe_residual_weights="noise")
    paper = TrackingParams.for_aircraft(n)
    big_l = params.past_horizon
    x0, u_past, u_fut, d, w, ys = _random_window(params, 11 + n)
    states = simulate(x0, u_past + u_fut, d, w, params)
    c = measurement_matrix(n)
    sp, se = params.noise.sigma_position_m, params.noise.sigma_euler_rad
    r_diag = np.array([sp**2, sp**2, se**2, se**2] * n + [sp**2, sp**2])
    weighted = sum(float(np.sum((ys[i] - c @ states[i]) ** 2 * sp**2 / r_diag)) for i in range(big_l + 1))
    plain = sum(float(np.sum((ys[i] - c @ states[i]) ** 2)) for i in range(big_l + 1))
    j_paper = tracking_cost(states, u_fut, d, ys, paper)
    j_noise = tracking_cost(states, u_fut, d, ys, params)
    assert j_noise - j_paper == pytest.approx(-params.lambda_n * (weighted - plain), rel=1e-10)
    assert params.angle_residual_weight == pytest.approx((2.5 / np.radians(3.0)) ** 2)
    assert paper.angle_residual_weight == 1.0


def test_residual_weights_are_validated() -> None:
    from planner.errors import InvalidParameterError
    from planner.params import GeolocationNoise

    with pytest.raises(InvalidParameterError, match="mhe_residual_weights"):
        TrackingParams(mhe_residual_weights="whitened")
    for noise in (GeolocationNoise(sigma_euler_rad=0.0), GeolocationNoise(sigma_position_m=0.0)):
        with pytest.raises(InvalidParameterError, match="sigma_position_m > 0 and sigma_euler_rad > 0"):
            TrackingParams(mhe_residual_weights="noise", noise=noise)
    assert TrackingParams(noise=GeolocationNoise(sigma_euler_rad=0.0)).angle_residual_weight == 1.0
