"""The tracking criterion: stage cost g(x) of eq. (9) and the MPC/MHE cost J_k of eq. (10).

Like :mod:`planner.models`, every function evaluates on numpy arrays and on CasADi symbols.

For N aircraft, eq. (9) generalises as ``g(x) = beta1 / sum_j r_j^-2 + beta2 sum_j r_j^2`` which is
exactly ``beta1 r1^2 r2^2 / (r1^2 + r2^2) + beta2 (r1^2 + r2^2)`` for N = 2 (the fused covariance
``(P_1^-1 + ... + P_N^-1)^-1`` with each P_j replaced by r_j^2). r_j is the 3-D distance from
aircraft j at altitude h_j to the target on the ground plane.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from planner.models import ProblemCoefficients, Vec, is_symbolic, output_map, simulate
from planner.params import TrackingParams

#: TrackingParams, or the same numbers as floats or symbols (planner.models.ProblemCoefficients)
Params = TrackingParams | ProblemCoefficients

__all__ = ["condensed_cost", "squared_distances", "stage_cost", "tracking_cost"]


def squared_distances(x: Vec, params: Params) -> list[Any]:
    """r_j^2 = ||p_j - p_g||^2 + h_j^2 for each aircraft j (eq. 9) [m^2]."""
    n = params.n_aircraft
    ge, gn = x[4 * n], x[4 * n + 1]
    out = []
    for j in range(n):
        de = x[4 * j] - ge
        dn = x[4 * j + 1] - gn
        out.append(de * de + dn * dn + params.altitudes_m[j] ** 2)
    return out


def stage_cost(x: Vec, params: Params) -> Any:
    """g(x) of eq. (9) [m^2] (generalised to N aircraft, see the module docstring)."""
    r2 = squared_distances(x, params)
    if len(r2) == 1:
        coordination = r2[0]
    elif len(r2) == 2:
        coordination = r2[0] * r2[1] / (r2[0] + r2[1])
    else:
        coordination = 1.0 / sum(1.0 / v for v in r2)
    return params.beta1 * coordination + params.beta2 * sum(r2)


def _sqnorm(v: Vec, n: int) -> Any:
    return sum(v[i] * v[i] for i in range(n))


def tracking_cost(
    states: Sequence[Vec],
    future_inputs: Sequence[Vec],
    accelerations: Sequence[Vec],
    outputs: Sequence[Vec],
    params: Params,
) -> Any:
    """J_k of eq. (10) given the state trajectory.

    Args:
        states: x_{k-L}, ..., x_{k+K} (L + K + 1 states).
        future_inputs: u_k, ..., u_{k+K-1} (K vectors of length N).
        accelerations: d_{k-L}, ..., d_{k+K-1} (L + K vectors of length 2).
        outputs: y_{k-L}, ..., y_k (L + 1 vectors of length 4N + 2), headings unwrapped consistently
            with the states.

    Returns:
        sum_{l=k}^{k+K} g(x_l) + lambda_u sum_{l=k}^{k+K-1} ||u_l - phi_l||^2
        - lambda_d sum_{l=k-L}^{k+K-1} ||d_l||^2 - lambda_n sum_{l=k-L}^{k} ||y_l - C x_l||_M^2, with M
        the identity (the paper) or, with ``params.mhe_residual_weights == "noise"``, weight
        ``params.angle_residual_weight`` on each aircraft's heading and roll residual.
    """
    n = params.n_aircraft
    big_l, big_k = params.past_horizon, params.future_horizon
    if len(states) != big_l + big_k + 1:
        raise ValueError(f"need L + K + 1 = {big_l + big_k + 1} states, got {len(states)}")
    if len(future_inputs) != big_k or len(accelerations) != big_l + big_k or len(outputs) != big_l + 1:
        raise ValueError("future_inputs, accelerations or outputs have the wrong length")
    m = 4 * n + 2
    total: Any = 0.0
    for ell in range(big_k + 1):
        total = total + stage_cost(states[big_l + ell], params)
    for ell in range(big_k):
        x = states[big_l + ell]
        u = future_inputs[ell]
        total = total + params.lambda_u * sum((u[j] - x[4 * j + 3]) ** 2 for j in range(n))
    for d in accelerations:
        total = total - params.lambda_d * _sqnorm(d, 2)
    # per-channel weights of the measurement residual: aircraft j's (E, N, psi, phi), then the target's;
    # a numeric weight 1 is left out of the expression (the paper's J_k stays the same expression), a
    # symbolic one (a runtime parameter) is always there
    w_angle = params.angle_residual_weight
    weighted = is_symbolic(w_angle) or w_angle != 1.0
    angle = [weighted and i < 4 * n and i % 4 >= 2 for i in range(m)]
    for ell in range(big_l + 1):
        cx = output_map(states[ell], n)
        y = outputs[ell]
        total = total - params.lambda_n * sum(w_angle * (y[i] - cx[i]) ** 2 if angle[i]
                                              else (y[i] - cx[i]) ** 2 for i in range(m))
    return total


def condensed_cost(
    initial_state: Vec,
    past_inputs: Sequence[Vec],
    future_inputs: Sequence[Vec],
    accelerations: Sequence[Vec],
    wind: Vec,
    outputs: Sequence[Vec],
    params: Params,
) -> Any:
    """J_k of eq. (10) with the states eliminated by forward simulation from x_{k-L} (eq. 11's arguments).

    Args:
        initial_state: x_{k-L}.
        past_inputs: u_{k-L}, ..., u_{k-1} (applied, known).
        future_inputs: u_k, ..., u_{k+K-1}.
        accelerations: d_{k-L}, ..., d_{k+K-1}.
        wind: w (2,).
        outputs: y_{k-L}, ..., y_k.
    """
    u_all = list(past_inputs) + list(future_inputs)
    states = simulate(initial_state, u_all, list(accelerations), wind, params)
    return tracking_cost(states, future_inputs, accelerations, outputs, params)
