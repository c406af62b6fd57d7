"""The worst of the max player's local maxima (planner.minmax.worst_maxima) against brute force.

Small problems whose max player has two competing local maxima on the boundary of its box (its
objective is convex in z1), so min_u max_z has no smooth local saddle at the answer: the min-max
sits on the kink where both maxima are equal. The independent answer is a dense grid over u and
z; the single-saddle solver (MinMaxProblem) is shown not to reach it.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from planner.minmax import MinMaxProblem, MinMaxSettings
from planner.minmax.worst_maxima import WorstMaximaSettings, WorstMaximaSolver, solve_qp

Z1 = np.linspace(-1.0, 1.0, 2001)
Z2 = np.linspace(-1.0, 1.0, 2001)


def _one_input() -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    """f = z1^2 + u z1 + (u - 0.3)^2 - z2^2 on |u| <= 1, |z| <= 1: the max player's maxima are
    z1 = +-1 (values 1 +- u + (u - 0.3)^2), the min-max is u = 0 with both maxima at 1.09."""
    u = ca.SX.sym("u", 1)
    z = ca.SX.sym("z", 2)
    f = z[0] ** 2 + u[0] * z[0] + (u[0] - 0.3) ** 2 - z[1] ** 2
    return u, z, f, ca.vertcat(1 - u, 1 + u), ca.vertcat(1 - z, 1 + z)


def _one_input_worst(u: float) -> float:
    """max over the z grid of f(u, z) (z2 = 0 is on the grid)."""
    return float(np.max(Z1 ** 2 + u * Z1)) + (u - 0.3) ** 2


C = (0.4, -0.3)


def _two_inputs() -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    """f = 0.5 z1^2 + z1 (u1 + 0.5 u2 - 0.2) - z2^2 + z2 u2 + |u - C|^2 on |u|, |z| <= 1 (box)."""
    u = ca.SX.sym("u", 2)
    z = ca.SX.sym("z", 2)
    b = u[0] + 0.5 * u[1] - 0.2
    f = 0.5 * z[0] ** 2 + z[0] * b - z[1] ** 2 + z[1] * u[1] + (u[0] - C[0]) ** 2 + (u[1] - C[1]) ** 2
    return u, z, f, ca.vertcat(1 - u, 1 + u), ca.vertcat(1 - z, 1 + z)


def _two_inputs_worst(u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """max over the z grid of f for arrays of u (f is separable in z1 and z2, so the grid maximum
    is the sum of the two grid maxima)."""
    u1, u2 = np.asarray(u1, float).reshape(-1), np.asarray(u2, float).reshape(-1)
    z1, z2 = Z1[::5], Z2[::5]  # 401 points each, +-1 and 0 included
    out = np.empty(u1.size)
    for start in range(0, u1.size, 512):
        sl = slice(start, start + 512)
        b = (u1[sl] + 0.5 * u2[sl] - 0.2)[:, None]
        m1 = np.max(0.5 * z1[None, :] ** 2 + z1[None, :] * b, axis=1)
        m2 = np.max(-z2[None, :] ** 2 + z2[None, :] * u2[sl, None], axis=1)
        out[sl] = m1 + m2
    return out + (u1 - C[0]) ** 2 + (u2 - C[1]) ** 2


def test_qp_against_a_hand_solution() -> None:
    # min 0.5 (x1^2 + x2^2) - x1 - x2 s.t. x1 + x2 <= 1: x = (0.5, 0.5), multiplier 0.5
    x, y = solve_qp(np.eye(2), np.array([-1.0, -1.0]), np.array([[1.0, 1.0]]), np.array([1.0]))
    assert np.allclose(x, [0.5, 0.5], atol=1e-8)
    assert y[0] == pytest.approx(0.5, abs=1e-8)


def test_one_input_two_maxima_matches_brute_force() -> None:
    u, z, f, fu, fz = _one_input()
    grid = np.linspace(-1.0, 1.0, 2001)
    worst = np.array([_one_input_worst(x) for x in grid])
    u_star, v_star = float(grid[np.argmin(worst)]), float(worst.min())
    assert u_star == pytest.approx(0.0, abs=1e-9)
    assert v_star == pytest.approx(1.09, abs=1e-9)

    solver = WorstMaximaSolver.build(u, z, f, fu, fz, compile="none", name="wm_one")
    starts = [np.array([0.1, 0.2]), np.array([0.9, 0.0]), np.array([-0.9, 0.0])]
    res = solver.solve(np.array([0.5]), starts)
    assert res.certified
    assert float(res.u[0]) == pytest.approx(u_star, abs=1e-3)
    assert res.value == pytest.approx(v_star, abs=1e-3)
    # both maxima kept, at z1 = +-1, equal in value and both carrying weight
    assert sorted(round(float(m.z[0])) for m in res.maxima) == [-1, 1]
    assert all(m.verified for m in res.maxima)
    assert abs(res.maxima[0].value - res.maxima[1].value) < 1e-4
    assert min(res.weights) > 0.1

    # the single-saddle solver from the same start (with and without curvature steps) ends at a
    # verified local saddle, u = -0.2 with z1 = +1: a local maximum, but not the worst one, and the
    # worst case over z there is 1.45, not the min-max 1.09
    saddle = MinMaxProblem(u, z, f, fu, fz, compile="none", name="wm_one_saddle")
    for settings in (MinMaxSettings(), MinMaxSettings(acceptance="first_order", curvature_steps=False)):
        r = saddle.solve(np.array([0.5]), np.array([0.1, 0.2]), None, settings)
        assert r.converged
        assert float(r.z[0]) == pytest.approx(1.0, abs=1e-3)
        assert float(r.u[0]) == pytest.approx(-0.2, abs=1e-3)
        assert _one_input_worst(float(r.u[0])) == pytest.approx(1.45, abs=1e-3)


def test_two_inputs_two_maxima_matches_brute_force() -> None:
    u, z, f, fu, fz = _two_inputs()
    g = np.linspace(-1.0, 1.0, 401)
    u1, u2 = np.meshgrid(g, g, indexing="ij")
    worst = _two_inputs_worst(u1, u2)
    k = int(np.argmin(worst))
    u_star = np.array([u1.reshape(-1)[k], u2.reshape(-1)[k]])
    v_star = float(worst[k])

    solver = WorstMaximaSolver.build(u, z, f, fu, fz, compile="none", name="wm_two")
    starts = [np.array([0.05, 0.0]), np.array([0.9, 0.0]), np.array([-0.9, 0.0])]
    res = solver.solve(np.array([-0.5, 0.5]), starts, None, WorstMaximaSettings(max_outer_iterations=40))
    assert res.certified
    # the grid's spacing is 0.005 and Phi is Lipschitz with constant < 4 here
    assert np.max(np.abs(res.u - u_star)) < 0.02
    assert res.value == pytest.approx(v_star, abs=0.01)
    assert res.value <= v_star + 1e-6  # the grid cannot beat the true minimum
    # the answer is on the kink: both boundary maxima z1 = +-1 active
    assert sorted(round(float(m.z[0])) for m in res.maxima) == [-1, 1]
    assert abs(float(res.u[0] + 0.5 * res.u[1] - 0.2)) < 1e-4
    # the brute-force worst case at the returned u equals the returned value
    worst_here = float(_two_inputs_worst(res.u[:1], res.u[1:])[0])
    assert worst_here == pytest.approx(res.value, abs=1e-5)

    # the single-saddle solver (with and without curvature steps) converges to a verified local saddle
    # on one branch, the minimiser of that maximum alone, where the other maximum is far higher
    # (worst case 1.34-1.50 against the min-max 0.52)
    saddle = MinMaxProblem(u, z, f, fu, fz, compile="none", name="wm_two_saddle")
    for settings in (MinMaxSettings(), MinMaxSettings(acceptance="first_order", curvature_steps=False)):
        r = saddle.solve(np.array([-0.5, 0.5]), starts[0], None, settings)
        assert r.converged
        assert abs(float(r.z[0])) == pytest.approx(1.0, abs=1e-3)
        assert float(_two_inputs_worst(r.u[:1], r.u[1:])[0]) > v_star + 0.5


def test_the_certificate_is_relative_to_the_maxima_found() -> None:
    """Searched from one start only, the set holds one maximum: the answer is certified as the
    minimum of that branch alone, which is not the min-max (what certification does not claim)."""
    u, z, f, fu, fz = _one_input()
    solver = WorstMaximaSolver.build(u, z, f, fu, fz, compile="none", name="wm_one_single_start")
    blind = solver.solve(np.array([0.5]), [np.array([0.9, 0.0])])
    # z1 = +1 alone: 1 + u + (u - 0.3)^2 is least at u = -0.2, where z1 = -1 is worth 1.45
    assert blind.certified
    assert len(blind.maxima) == 1
    assert float(blind.u[0]) == pytest.approx(-0.2, abs=1e-3)
    assert _one_input_worst(float(blind.u[0])) == pytest.approx(1.45, abs=1e-3)
    res = solver.solve(np.array([0.5]), [np.array([0.9, 0.0]), np.array([-0.9, 0.0])])
    assert res.certified
    assert res.value == pytest.approx(1.09, abs=1e-3)


def test_the_planner_in_multi_mode_applies_only_certified_worst_maxima() -> None:
    """MpcMhe with inner_maxima = "multi" at Table 1's lambda_d = 10: a CONVERGED step is certified,
    and each maximum it kept is, checked independently from the problem's derivatives, a strict
    local maximiser of the target's problem (KKT residuals within tolerance, W_zz negative definite
    by its eigenvalues)."""
    from planner.mpcmhe import MpcMhe, MpcMheProblem
    from planner.params import SolverOptions, TrackingParams
    from planner.simulation import ConstantVelocityTarget, TruthSimulation
    from planner.types import PlanStatus

    params = TrackingParams()
    assert params.lambda_d == 10.0
    problem = MpcMheProblem(params)
    # a wall budget that never binds: the test does not depend on the machine's load
    ctl = MpcMhe(params, SolverOptions(inner_maxima="multi", time_budget_s=60.0), problem=problem)
    sim = TruthSimulation(params, target=ConstantVelocityTarget(velocity_mps=(7.5, 0.0)), wind_mps=(3.0, 0.0),
                          seed=0)
    solver = problem.solver
    n_u = solver.n_u
    rows = slice(solver.n_fu, solver.n_fu + solver.n_fz)
    u = sim.truth_state[3:8:4].copy()
    certified = 0
    for _k in range(params.past_horizon + 6):
        res = ctl.step(sim.measure())
        if res.status is not PlanStatus.WARMING_UP:
            assert res.certified == (res.status is PlanStatus.CONVERGED)
            assert not res.verified_minmax
        if res.certified:
            certified += 1
            wm = ctl.last_worst_maxima
            assert wm is not None
            assert ctl.last_solution is not None
            _, _, p = ctl.last_solution
            assert res.n_maxima == len(wm.maxima) >= 1
            for m in wm.maxima:
                lam = np.zeros(solver.n_fu + solver.n_fz)
                lam[rows] = m.lam
                _, g, big_f, jac, hess = solver.derivatives(wm.u, m.z, lam, p)
                fz, jz = big_f[rows], jac[rows, n_u:]
                assert np.all(fz > 0.0)
                assert np.max(np.abs(g[n_u:] + jz.T @ m.lam)) <= 1e-4
                assert np.max(m.lam * fz) <= 1e-5
                w_zz = hess[n_u:, n_u:] - (jz.T * (m.lam / fz)) @ jz
                assert np.max(np.linalg.eigvalsh(w_zz)) < 0.0
            assert np.all(np.abs(res.planned_roll_commands_rad) <= params.max_roll_rad)
        if res.roll_commands_rad is not None:
            u = res.roll_commands_rad
        sim.advance(u)
    assert certified >= 1


def test_the_multi_mode_under_the_apply_policy_flies_first_order_points_when_not_certified() -> None:
    """With first_order_policy = "apply" a step that is not certified flies the saddle attempt's
    first-order point (STATIONARY, its own d*), as the single-saddle mode does."""
    from planner.mpcmhe import MpcMhe, MpcMheProblem
    from planner.params import SolverOptions, TrackingParams
    from planner.simulation import ConstantVelocityTarget, TruthSimulation
    from planner.types import PlanStatus

    params = TrackingParams()
    problem = MpcMheProblem(params)
    ctl = MpcMhe(params, SolverOptions(inner_maxima="multi", first_order_policy="apply", time_budget_s=60.0),
                 problem=problem)
    sim = TruthSimulation(params, target=ConstantVelocityTarget(velocity_mps=(7.5, 0.0)), wind_mps=(3.0, 0.0),
                          seed=1)
    u = sim.truth_state[3:8:4].copy()
    statuses = []
    for _k in range(params.past_horizon + 8):
        res = ctl.step(sim.measure())
        if res.status is not PlanStatus.WARMING_UP:
            statuses.append(res.status)
            assert res.certified == (res.status is PlanStatus.CONVERGED)
            if res.status is PlanStatus.STATIONARY:
                assert res.first_order_stationary
                assert res.worst_case_source == "solve"
                assert np.isfinite(res.cost)
        if res.roll_commands_rad is not None:
            u = res.roll_commands_rad
        sim.advance(u)
    # this run has both kinds of applied steps (and fallbacks where neither answer was found)
    assert PlanStatus.CONVERGED in statuses
    assert PlanStatus.STATIONARY in statuses
