"""The min-max interior-point solver against independently computed saddle points."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from planner.errors import InvalidParameterError
from planner.minmax import MinMaxProblem, MinMaxSettings, MinMaxStatus


def _box_qp_problem(a: np.ndarray, b: np.ndarray, c: np.ndarray, ga: np.ndarray, gc: np.ndarray,
                    bound: float) -> MinMaxProblem:
    nu, nz = a.shape[0], c.shape[0]
    u, z = ca.SX.sym("u", nu), ca.SX.sym("z", nz)
    f = 0.5 * ca.mtimes([u.T, ca.DM(a), u]) + ca.mtimes([u.T, ca.DM(b), z]) \
        - 0.5 * ca.mtimes([z.T, ca.DM(c), z]) + ca.dot(ca.DM(ga), u) + ca.dot(ca.DM(gc), z)
    return MinMaxProblem(u, z, f, ca.vertcat(bound - u, bound + u), ca.vertcat(bound - z, bound + z),
                         compile="none")


def _nested_saddle(a: np.ndarray, b: np.ndarray, c: np.ndarray, ga: np.ndarray, gc: np.ndarray,
                   bound: float) -> tuple[np.ndarray, np.ndarray]:
    """Independent answer: min_u phi(u), phi(u) = max_z f (a box-constrained concave QP), by L-BFGS-B
    in both levels; the envelope theorem gives grad phi = A u + B z*(u) + a."""
    nz = c.shape[0]
    zb = [(-bound, bound)] * nz

    def inner(u: np.ndarray) -> np.ndarray:
        def neg(z: np.ndarray) -> tuple[float, np.ndarray]:
            val = u @ b @ z - 0.5 * z @ c @ z + gc @ z
            return -val, -(b.T @ u - c @ z + gc)
        return np.asarray(minimize(neg, np.zeros(nz), jac=True, bounds=zb, method="L-BFGS-B",
                                   options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 2000}).x)

    def phi(u: np.ndarray) -> tuple[float, np.ndarray]:
        z = inner(u)
        val = 0.5 * u @ a @ u + u @ b @ z - 0.5 * z @ c @ z + ga @ u + gc @ z
        return val, a @ u + b @ z + ga

    res = minimize(phi, np.zeros(a.shape[0]), jac=True, bounds=[(-bound, bound)] * a.shape[0],
                   method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 2000})
    return np.asarray(res.x), inner(np.asarray(res.x))


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    m = rng.normal(size=(n, n))
    return m @ m.T + 0.5 * np.eye(n)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), nu=st.integers(1, 4), nz=st.integers(1, 4))
def test_convex_concave_box_qp_matches_nested_optimisation(seed: int, nu: int, nz: int) -> None:
    rng = np.random.default_rng(seed)
    a, c = _spd(rng, nu), _spd(rng, nz)
    b = rng.normal(size=(nu, nz))
    ga, gc = rng.normal(size=nu) * 3, rng.normal(size=nz) * 3
    prob = _box_qp_problem(a, b, c, ga, gc, 1.0)
    res = prob.solve(np.zeros(nu), np.zeros(nz), settings=MinMaxSettings(gradient_tolerance=1e-9,
                                                                         complementarity_tolerance=1e-9))
    assert res.status is MinMaxStatus.CONVERGED
    u_ref, z_ref = _nested_saddle(a, b, c, ga, gc, 1.0)
    np.testing.assert_allclose(res.u, u_ref, atol=2e-5)
    np.testing.assert_allclose(res.z, z_ref, atol=2e-5)
    assert res.gradient_norm <= 1e-9
    assert res.complementarity <= 1e-9
    assert res.eps_u <= 1e-6
    assert res.eps_z <= 1e-6


def test_active_bounds_on_both_players() -> None:
    # f = (u - 2)^2 + 0.1 u z - (z - 3)^2 on [-1, 1]^2: z* = 1 (3 + 0.05 u > 1), then u* = 1 (1.95 > 1)
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 1)
    f = (u - 2) ** 2 + 0.1 * u * z - (z - 3) ** 2
    prob = MinMaxProblem(u, z, f, ca.vertcat(1 - u, 1 + u), ca.vertcat(1 - z, 1 + z), compile="none")
    res = prob.solve(np.array([0.0]), np.array([0.0]))
    assert res.converged
    assert res.u[0] == pytest.approx(1.0, abs=1e-5)
    assert res.z[0] == pytest.approx(1.0, abs=1e-5)
    # KKT multipliers of the active upper bounds: grad_u f = 2(u-2) + 0.1 z = -1.9 = -lam_u;
    # grad_z f = 0.1 u - 2 (z - 3) = 4.1 = lam_z
    assert res.lambda_u[0] == pytest.approx(1.9, rel=1e-3)
    assert res.lambda_z[0] == pytest.approx(4.1, rel=1e-3)
    assert res.objective == pytest.approx(1.0 + 0.1 - 4.0, abs=1e-4)


def _double_well() -> tuple[MinMaxProblem, ca.Function]:
    # f = u^4/4 - u^2/2 - z^4/4 + z^2/2 + u z / 10: stationary points near u, z in {0, +-1}; the local
    # min-max points are the ones with u ~ +-1 (f_uu = 3u^2 - 1 > 0) and z ~ +-1 (f_zz = 1 - 3z^2 < 0).
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 1)
    f = u**4 / 4 - u**2 / 2 - z**4 / 4 + z**2 / 2 + u * z / 10
    grad = ca.Function("g", [u, z], [ca.gradient(f, ca.vertcat(u, z)), ca.hessian(f, ca.vertcat(u, z))[0]])
    prob = MinMaxProblem(u, z, f, ca.vertcat(3 - u, 3 + u), ca.vertcat(3 - z, 3 + z), compile="none")
    return prob, grad


def test_nonconvex_nonconcave_finds_local_minmax_where_newton_does_not() -> None:
    prob, grad = _double_well()
    # plain Newton on the gradient from near the origin converges to the stationary point near (0, 0),
    # which is a local max in u and a local min in z: not a local min-max
    v = np.array([0.1, 0.1])
    for _ in range(50):
        g, h = grad(v[:1], v[1:])
        v = v - np.linalg.solve(np.asarray(h), np.asarray(g).ravel())
    g, h = grad(v[:1], v[1:])
    assert np.linalg.norm(np.asarray(g)) < 1e-12
    assert np.max(np.abs(v)) < 0.2
    h = np.asarray(h)
    assert h[0, 0] < 0.0
    assert h[1, 1] > 0.0
    # the interior-point method with inertia control from the same start does not stop there
    res = prob.solve(np.array([0.1]), np.array([0.1]))
    assert res.converged
    assert abs(abs(res.u[0]) - 1.0) < 0.1
    assert abs(abs(res.z[0]) - 1.0) < 0.1
    g, h = grad(res.u, res.z)
    h = np.asarray(h)
    assert np.max(np.abs(np.asarray(g))) < 1e-4
    assert h[0, 0] > 0.0
    assert h[1, 1] < 0.0


def test_infeasible_start_and_statuses() -> None:
    prob, _ = _double_well()
    res = prob.solve(np.array([5.0]), np.array([0.0]))
    assert res.status is MinMaxStatus.INFEASIBLE_START
    assert not res.converged
    res = prob.solve(np.array([0.5]), np.array([0.5]), settings=MinMaxSettings(max_iterations=1))
    assert res.status is MinMaxStatus.MAX_ITERATIONS
    assert res.iterations == 1


def test_unconstrained_and_parametrised() -> None:
    u, z, p = ca.SX.sym("u", 2), ca.SX.sym("z", 1), ca.SX.sym("p", 3)
    f = ca.sumsqr(u - p[:2]) - (z - p[2]) ** 2 + u[0] * z
    prob = MinMaxProblem(u, z, f, parameters=p, compile="none")
    pv = np.array([1.0, -2.0, 0.5])
    res = prob.solve(np.zeros(2), np.zeros(1), pv)
    assert res.converged
    # stationarity: 2(u - p) + (z, 0) = 0, -2 (z - p3) + u0 = 0
    m = np.array([[2.0, 0.0, 1.0], [0.0, 2.0, 0.0], [1.0, 0.0, -2.0]])
    rhs = np.array([2 * pv[0], 2 * pv[1], -2 * pv[2]])
    np.testing.assert_allclose(np.concatenate([res.u, res.z]), np.linalg.solve(m, rhs), atol=1e-8)


def test_compiled_matches_sx() -> None:
    rng = np.random.default_rng(5)
    a, c = _spd(rng, 3), _spd(rng, 2)
    b = rng.normal(size=(3, 2))
    ga, gc = rng.normal(size=3), rng.normal(size=2)
    u, z = ca.SX.sym("u", 3), ca.SX.sym("z", 2)
    f = 0.5 * ca.mtimes([u.T, ca.DM(a), u]) + ca.mtimes([u.T, ca.DM(b), z]) \
        - 0.5 * ca.mtimes([z.T, ca.DM(c), z]) + ca.dot(ca.DM(ga), u) + ca.dot(ca.DM(gc), z)
    cons_u, cons_z = ca.vertcat(1 - u, 1 + u), ca.vertcat(1 - z, 1 + z)
    sx = MinMaxProblem(u, z, f, cons_u, cons_z, compile="none")
    cc = MinMaxProblem(u, z, f, cons_u, cons_z, compile="auto", name="test_qp")
    r1 = sx.solve(np.zeros(3), np.zeros(2))
    r2 = cc.solve(np.zeros(3), np.zeros(2))
    assert r1.converged
    assert r2.converged
    np.testing.assert_allclose(r1.u, r2.u, atol=1e-9)
    np.testing.assert_allclose(r1.z, r2.z, atol=1e-9)


def _convex_max_player() -> MinMaxProblem:
    """f = (u - 0.3)^2 + 0.5 z^2 + 0.1 u z on [-1, 1]^2: convex in z, so the max player's local maxima
    are the box ends z = +-1 (the pitchfork of the MPC/MHE with a small lambda_d, in one dimension)."""
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 1)
    f = (u[0] - 0.3) ** 2 + 0.5 * z[0] ** 2 + 0.1 * u[0] * z[0]
    return MinMaxProblem(u, z, f, ca.vertcat(1 - u, 1 + u), ca.vertcat(1 - z, 1 + z), compile="none")


def test_max_player_leaves_an_interior_stationary_point_for_a_boundary_maximum() -> None:
    prob = _convex_max_player()
    # (u, z) = (0, 0) is stationary (df/dz = z + 0.1 u = 0) and a minimum for the max player
    res = prob.solve(np.array([0.0]), np.array([0.0]))
    assert res.converged
    assert res.eps_z <= 1e-6
    assert abs(abs(res.z[0]) - 1.0) < 1e-4
    # analytic local min-max of the branch found: z = 1 -> u = 0.25, z = -1 -> u = 0.35
    u_ref = 0.25 if res.z[0] > 0 else 0.35
    assert abs(res.u[0] - u_ref) < 1e-4
    # the same from a start where the max player's gradient is zero and u cannot break the symmetry
    # at once (u already at its unconstrained optimum for z = 0)
    res = prob.solve(np.array([0.3]), np.array([-0.03]))
    assert res.converged
    assert abs(abs(res.z[0]) - 1.0) < 1e-4


def test_curved_max_player_constraint_active_at_the_solution() -> None:
    # max over the unit disc of -|z - c|^2 with c outside: z* = c / |c| (the speed bound of the target
    # is such a concave quadratic constraint); the min player only shifts c
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 2)
    c = ca.vertcat(2.0 + 0.1 * u[0], 1.0)
    f = u[0] ** 2 - ca.sumsqr(z - c)
    prob = MinMaxProblem(u, z, f, ca.vertcat(1 - u, 1 + u), 1 - ca.sumsqr(z), compile="none")
    res = prob.solve(np.array([0.5]), np.array([0.0, 0.0]))
    assert res.converged
    # independent answer: phi(u) = u^2 - (|c(u)| - 1)^2, minimised by a fine grid search
    grid = np.linspace(-1.0, 1.0, 200001)
    cx = 2.0 + 0.1 * grid
    phi = grid**2 - (np.hypot(cx, 1.0) - 1.0) ** 2
    u_ref = grid[np.argmin(phi)]
    c_ref = np.array([2.0 + 0.1 * u_ref, 1.0])
    assert abs(res.u[0] - u_ref) < 1e-4
    np.testing.assert_allclose(res.z, c_ref / np.linalg.norm(c_ref), atol=1e-4)


def test_structured_condensed_matrix_matches_the_dense_product() -> None:
    # W = hess L - J^T diag(S lam / F) J assembled from J's structure (single-entry rows on the
    # diagonal, the others densely over their column span) against the plain dense product
    u, z = ca.SX.sym("u", 3), ca.SX.sym("z", 4)
    f = ca.sumsqr(u) - ca.sumsqr(z) + u[0] * z[1] * z[2] + ca.sin(u[1]) * z[3]
    fu = ca.vertcat(1 - u, 1 + u, 2 - u[0] * u[2])
    fz = ca.vertcat(1 - z, 1 + z, 3 - ca.sumsqr(z[1:3]) - u[1] * z[1], 2 - z[2] * z[3])
    prob = MinMaxProblem(u, z, f, fu, fz, compile="none")
    rng = np.random.default_rng(11)
    for _ in range(3):
        uu, zz = rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.5, 0.5, 4)
        lam = rng.uniform(0.1, 2.0, prob.n_fu + prob.n_fz)
        _, _, big_f, jac, hess = prob.derivatives(uu, zz, lam)
        sd = prob._sign * lam / big_f
        dense = hess - jac.T @ np.diag(sd) @ jac
        np.testing.assert_allclose(prob._condensed(hess, jac, sd), dense, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("modification", ["shift", "flip"])
def test_curvature_run_limit_stops_a_max_player_that_stays_convex(modification: str) -> None:
    # f = u^2 + u z1 + |z|^2 on boxes: convex in z, so the max player's maxima are box corners
    # (z = (2, 2) for u near 0) and the first iterations are curvature steps (W_zz not negative definite)
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 2)
    f = u**2 + u * z[0] + ca.dot(z, z)
    prob = MinMaxProblem(u, z, f, ca.vertcat(1 - u, 1 + u), ca.vertcat(2 - z, 2 + z), compile="none")
    u0, z0 = np.array([0.2]), np.array([0.01, 0.02])
    base = MinMaxSettings(curvature_modification=modification)  # type: ignore[arg-type]
    free = prob.solve(u0, z0, settings=base, record_history=True)
    assert free.converged
    np.testing.assert_allclose(free.z, [2.0, 2.0], atol=1e-5)
    # then min over u of (u + 1)^2 + 7 on [-1, 1]: u* = -1 (a degenerate bound: the barrier's
    # O(sqrt(mu)) offset remains at the complementarity tolerance)
    np.testing.assert_allclose(free.u, [-1.0], atol=1e-2)
    run = 0
    for h in free.history:  # consecutive curvature steps (negative alpha) at the start
        if not (h[3] == h[3] and h[3] < 0.0):
            break
        run += 1
    assert run >= 2
    stalled = prob.solve(u0, z0, settings=replace(base, curvature_run_limit=run - 1))
    assert stalled.status is MinMaxStatus.CURVATURE_STALL
    assert stalled.iterations == run - 1
    same = prob.solve(u0, z0, settings=replace(base, curvature_run_limit=run))
    assert same.converged
    np.testing.assert_array_equal(same.z, free.z)
    with pytest.raises(ValueError, match="curvature_run_limit"):
        MinMaxSettings(curvature_run_limit=-1)


def _kernel_inputs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = rng.uniform(1e-6, 2.0, n)
    jdv = rng.normal(0.0, 1.0, n)
    jdv[rng.random(n) < 0.2] = 0.0
    # F(v + dv): some rows linear (exact), some curved (below the linearisation), some above
    f1 = f + jdv - rng.choice([0.0, 1.0, -1.0], n) * rng.uniform(0.0, 2.0, n)
    return f, jdv, f1


def test_c_kernels_reproduce_their_numpy_twins_bitwise() -> None:
    """The compiled scalar loops (if gcc is available) give exactly the numpy fallback's answers."""
    from planner.minmax import _Kernels, _load_kernels

    if _load_kernels() is None:
        pytest.skip("no C compiler: only the numpy kernels exist")
    ck, nk = _Kernels(80), _Kernels(80, use_c=False)
    assert ck.use_c
    assert not nk.use_c
    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(1, 64))
        f, jdv, f1 = _kernel_inputs(rng, n)
        lam = rng.uniform(1e-8, 3.0, n)
        dlam = rng.normal(0.0, 1.0, n)
        assert ck.ratios(f, jdv, lam, dlam) == nk.ratios(f, jdv, lam, dlam)
        assert ck.ratios(f, None, lam, dlam) == nk.ratios(f, None, lam, dlam)
        assert ck.curved(f, jdv, f1) == nk.curved(f, jdv, f1)
        assert ck.positive(f1) == nk.positive(f1)
        # the fused elementwise kernels (outputs in registered buffers)
        sign = np.where(rng.random(n) < 0.3, -1.0, 1.0)
        grad = rng.normal(size=n + 3)
        hess = rng.normal(size=(5, 5))
        if rng.random() < 0.2:
            hess[2, 3] = np.inf
        res = []
        for k in (ck, nk):
            bufs = [np.zeros(n) for _ in range(11)]
            k.register(*bufs)
            dscale, sd, inv_f, daff, o1, o2, dl, q, sdq, dl2, new_lam = bufs
            top = k.top(lam, f, sign, grad, hess, dscale, sd, inv_f)
            aff = k.affine(lam, f, dscale, jdv, daff)
            k.axpy2(0.37, lam, daff, o1, f, jdv, o2)
            k.dlam(0.01, inv_f, lam, dscale, jdv, None, dl)
            flag = k.soc(f1, f, jdv, sd, q, sdq)
            k.dlam(0.01, inv_f, lam, dscale, jdv, q, dl2)
            k.lam_update(0.9, lam, dlam, new_lam)
            res.append((top, aff, flag, bufs, dl2, new_lam))
        (ta, aa, fa, ba, da, la), (tb, ab, fb, bb, db, lb) = res
        assert ta == tb
        assert aa == ab
        assert fa == fb
        for x, y in zip(ba, bb, strict=True):
            assert np.array_equal(x, y)
        assert np.array_equal(da, db)
        assert np.array_equal(la, lb)
        np.testing.assert_array_equal(ba[0], lam / f)
        assert ta[0] == np.abs(grad).max()
        assert ta[2] == bool(np.isfinite(hess).all())
    # the special answers: not finite, no curved row, no negative direction
    f, jdv, _ = _kernel_inputs(rng, 10)
    bad = f.copy()
    bad[3] = np.inf
    assert ck.curved(f, jdv, bad) == nk.curved(f, jdv, bad) == -1.0
    assert ck.curved(f, jdv, f + jdv) == nk.curved(f, jdv, f + jdv) == -2.0
    assert ck.ratios(f, np.abs(jdv), f, np.abs(jdv)) == (np.inf, np.inf)
    assert not ck.positive(bad)
    bad[3] = np.nan
    assert not ck.positive(bad)
    # the diagonal part of J^T diag(sd) J for single-entry rows, against the dense product
    m, n = 30, 12
    rows = np.arange(m, dtype=np.intp)
    cols = rng.integers(0, n, m).astype(np.intp)
    jac = np.zeros((m, n))
    jac[rows, cols] = rng.normal(size=m)
    sd = rng.normal(size=m)
    for order in ("C", "F"):
        w_c, w_n = rng.normal(size=(n, n)), None
        w_c = np.array(w_c, order=order)
        w_n = w_c.copy(order=order)
        expect = w_c - jac.T @ (sd[:, None] * jac)
        ck.register(rows, cols, w_c)
        ck.condense_diag(rows, cols, jac, sd, w_c, np.zeros(n))
        nk.condense_diag(rows, cols, jac, sd, w_n, np.zeros(n))
        assert np.array_equal(w_c, w_n)
        np.testing.assert_allclose(w_c, expect, rtol=1e-12, atol=1e-12)


def test_solves_with_and_without_c_kernels_are_identical() -> None:
    """Same iterates, bit for bit, whether the scalar loops run compiled or as numpy (a second
    implementation): on a problem with curved constraints of both players and max-player curvature
    steps (convex in z near the start)."""
    from planner.minmax import _Kernels, _load_kernels

    if _load_kernels() is None:
        pytest.skip("no C compiler: only the numpy kernels exist")
    u, z = ca.SX.sym("u", 3), ca.SX.sym("z", 4)
    f = ca.sumsqr(u) + 0.3 * ca.sumsqr(z) - 0.8 * ca.sumsqr(z[:2]) + u[0] * z[1] * z[2] + ca.sin(u[1]) * z[3]
    fu = ca.vertcat(1 - u, 1 + u, 2 - u[0] * u[2])
    fz = ca.vertcat(1 - z, 1 + z, 3 - ca.sumsqr(z[1:3]) - u[1] * z[1], 2 - z[2] * z[3])
    with_c = MinMaxProblem(u, z, f, fu, fz, compile="none")
    numpy_only = MinMaxProblem(u, z, f, fu, fz, compile="none")
    numpy_only._kern = _Kernels(numpy_only.n_fu + numpy_only.n_fz + 7, use_c=False)
    assert with_c._kern.use_c
    rng = np.random.default_rng(5)
    curvature_steps = 0
    for _ in range(6):
        u0, z0 = rng.uniform(-0.4, 0.4, 3), rng.uniform(-0.4, 0.4, 4)
        a = with_c.solve(u0, z0, record_history=True)
        b = numpy_only.solve(u0, z0, record_history=True)
        assert a.status is b.status
        assert a.iterations == b.iterations
        for x, y in ((a.u, b.u), (a.z, b.z), (a.lambda_u, b.lambda_u), (a.lambda_z, b.lambda_z)):
            assert np.array_equal(x, y)
        curvature_steps += sum(1 for h in a.history if not np.isnan(h[3]) and h[3] < 0.0)
    assert curvature_steps > 0  # the curvature-step path was exercised


def _symmetric_convex_max_player() -> MinMaxProblem:
    """f = (u - 0.3)^2 + 0.5 z^2 on [-1, 1]^2: (0.3, 0) is first-order stationary (and stays so under
    the symmetric barrier) but a minimum for the max player; the local min-max points are (0.3, +-1)."""
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 1)
    f = (u[0] - 0.3) ** 2 + 0.5 * z[0] ** 2
    return MinMaxProblem(u, z, f, ca.vertcat(1 - u, 1 + u), ca.vertcat(1 - z, 1 + z), compile="none")


def test_first_order_acceptance_reports_a_stationary_point_that_is_not_a_local_minmax() -> None:
    prob = _symmetric_convex_max_player()
    first_order = MinMaxSettings(acceptance="first_order", curvature_steps=False, eps_max=1e6)
    res = prob.solve(np.array([0.0]), np.array([0.0]), settings=first_order)
    assert res.status is MinMaxStatus.STATIONARY
    assert res.first_order
    assert not res.converged
    assert res.gradient_norm <= 1e-4
    assert res.complementarity <= 1e-5
    # the analytic stationary point
    assert abs(res.u[0] - 0.3) < 1e-4
    assert abs(res.z[0]) < 1e-6
    # the default (verified) test leaves it for a boundary maximum: a local min-max, also first-order
    res = prob.solve(np.array([0.0]), np.array([0.0]))
    assert res.status is MinMaxStatus.CONVERGED
    assert res.first_order
    assert abs(res.u[0] - 0.3) < 1e-4
    assert abs(abs(res.z[0]) - 1.0) < 1e-4


def test_first_order_acceptance_still_reports_a_verified_point_as_converged() -> None:
    prob = _convex_max_player()
    first_order = MinMaxSettings(acceptance="first_order", curvature_steps=False, eps_max=1e6)
    res = prob.solve(np.array([0.2]), np.array([0.9]), settings=first_order)
    # analytic local min-max of the branch z = 1: u = 0.3 - 0.05 = 0.25
    assert res.status is MinMaxStatus.CONVERGED
    assert res.first_order
    assert abs(res.u[0] - 0.25) < 1e-4
    assert abs(res.z[0] - 1.0) < 1e-4
    with pytest.raises(InvalidParameterError):
        MinMaxSettings(acceptance="sometimes")  # type: ignore[arg-type]
