"""Per-flight numbers as runtime parameters of the compiled MPC/MHE: one build per shape (N, L, K)
serves any values, with the results of a build that has those values as constants (the build before
runtime parameters, ``runtime_values=False``) to round-off, and a re-parameterised controller is a
fresh controller for the new values, bit for bit.

Why round-off and not bitwise against the constant build: with constants, CasADi folds them into the
derivative expressions (``d/dd (v_bar^2 - n^2) / v_bar^2`` becomes ``-(0.02 n)`` instead of
``-(2 n) / v_bar^2``) and into products of constants (``0.5 T^2 g``), so values differ in the last
bits (relative 1e-16 to 1e-14; with Table 1's values f, grad f and F happen to be bitwise equal).
Small horizons keep the builds fast (SX; the C compiler only in the cache test)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.minmax import MinMaxSettings
from planner.models import ProblemCoefficients, problem_coefficients
from planner.mpcmhe import MpcMhe, MpcMheProblem, MpcMheTuning, shared_problem
from planner.params import GeolocationNoise, SolverOptions, TrackingParams
from planner.simulation import ConstantVelocityTarget, TruthSimulation
from planner.types import PlanStatus

TUNING = MpcMheTuning(compile="none")
SHAPE = {"past_horizon": 3, "future_horizon": 4}
#: two value sets of one shape that differ in every per-flight number
VALUES_A = TrackingParams(airspeeds_mps=(14.0, 17.0), altitudes_m=(52.0, 61.0),
                          roll_bandwidth_per_s=(2.17, 1.9), lambda_d=55.0, mhe_residual_weights="noise",
                          **SHAPE)  # type: ignore[arg-type]
VALUES_B = TrackingParams(airspeeds_mps=(16.0, 15.0), altitudes_m=(40.0, 45.0),
                          roll_bandwidth_per_s=(2.0, 2.5), max_roll_rad=math.radians(30.0),
                          max_target_accel_mps2=2.0, max_target_speed_mps=12.0,
                          gravity_mps2=9.8, beta1=0.05, beta2=0.003, lambda_u=4.0, lambda_d=30.0,
                          lambda_n=35.0, sample_period_s=0.9,
                          noise=GeolocationNoise(2.0, 3.0, math.radians(2.0)), mhe_residual_weights="noise",
                          **SHAPE)  # type: ignore[arg-type]
VALUES_PAPER = replace(VALUES_B, mhe_residual_weights="paper", lambda_d=60.0)


@pytest.fixture(scope="module")
def runtime() -> MpcMheProblem:
    return MpcMheProblem(VALUES_A, TUNING)


def _window(params: TrackingParams, seed: int = 0) -> list:  # type: ignore[type-arg]
    sim = TruthSimulation(params, target=ConstantVelocityTarget(velocity_mps=(6.0, 1.0)),
                          wind_mps=(2.0, -1.0), seed=seed)
    ms = []
    for _ in range(params.past_horizon + 6):
        ms.append(sim.measure())
        sim.advance(sim.truth_state[3:8:4] + 0.05)
    return ms


def test_coefficient_vector_layout() -> None:
    c = problem_coefficients(VALUES_B, future_lambda_d=40.0)
    v = c.vector()
    assert v.shape == (ProblemCoefficients.size(2),) == (25,)
    np.testing.assert_array_equal(v[[0, 6]], VALUES_B.airspeeds_mps)
    np.testing.assert_array_equal(v[[1, 7]], VALUES_B.altitudes_m)
    scalars = dict(zip(ProblemCoefficients.SCALAR_FIELDS, v[12:], strict=True))
    assert scalars["future_lambda_d_extra"] == 40.0 - VALUES_B.lambda_d
    assert scalars["max_wind_mps"] == 0.5 * 15.0
    assert scalars["angle_residual_weight"] == pytest.approx((2.0 / math.radians(2.0)) ** 2)
    assert problem_coefficients(VALUES_B).future_lambda_d_extra == 0.0
    # Phi_11 = exp(-alpha T), Gamma_1 = 1 - exp(-alpha T)
    assert v[3] == pytest.approx(math.exp(-2.0 * 0.9))
    assert v[5] == pytest.approx(1.0 - math.exp(-2.0 * 0.9))


@pytest.mark.parametrize("params", [VALUES_A, VALUES_B, VALUES_PAPER], ids=["a", "b", "paper"])
def test_one_build_matches_a_constant_build_of_each_value_set(runtime: MpcMheProblem,
                                                              params: TrackingParams) -> None:
    baked = MpcMheProblem(params, TUNING, runtime_values=False)
    theta = runtime.coefficients(params)
    rng = np.random.default_rng(1)
    m = runtime.solver.n_fu + runtime.solver.n_fz
    for _ in range(3):
        u = rng.normal(size=runtime.n_u) * 0.3
        z = rng.normal(size=runtime.n_z)
        data = rng.normal(size=runtime.n_data) * 10.0
        lam = rng.uniform(0.1, 1.0, size=m)
        a = runtime.solver.derivatives(u, z, lam, runtime.parameters(data, theta))
        b = baked.solver.derivatives(u, z, lam, baked.parameters(data))
        # f, grad f, F, J, hess L; constants folded differently by CasADi (module docstring)
        assert a[0] == pytest.approx(b[0], rel=1e-14)
        for x, y in zip(a[1:], b[1:], strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-13 * float(np.abs(y).max()))
        st = runtime.trajectory(u, z, runtime.parameters(data, theta))
        sb = baked.trajectory(u, z, baked.parameters(data))
        np.testing.assert_allclose(st[0], sb[0], rtol=1e-14, atol=1e-12)
        assert st[1] == pytest.approx(sb[1], rel=1e-14)


def test_solver_iterates_match_the_constant_build_to_round_off(runtime: MpcMheProblem) -> None:
    """The first solve of a window from the controller's cold start, a few iterations at a time."""
    baked = MpcMheProblem(VALUES_B, TUNING, runtime_values=False)
    ctl = MpcMhe(VALUES_B, SolverOptions(max_attempts=1), problem=baked)
    for m in _window(VALUES_B)[: VALUES_B.past_horizon + 1]:
        ctl.step(m)
    assert ctl.last_solution is not None or ctl.last_solver_result is not None
    res0 = ctl.last_solver_result
    assert res0 is not None
    p_data = ctl._window()[0][: baked.n_data]
    ys = ctl._window()[3]
    u0 = ctl._interior_u(np.tile(ys[-1, [3, 7]], VALUES_B.future_horizon))
    z0 = ctl._feasible_z(ctl._cold_x0(ys), np.zeros(baked.n_d), np.zeros(2))
    theta = runtime.coefficients(VALUES_B)
    for iterations in (1, 4, 12):
        st = MinMaxSettings(max_iterations=iterations, mu_initial=0.3)
        a = runtime.solver.solve(u0, z0, runtime.parameters(p_data, theta), st)
        b = baked.solver.solve(u0, z0, baked.parameters(p_data), st)
        assert a.status is b.status
        assert a.iterations == b.iterations
        for x, y in ((a.u, b.u), (a.z, b.z), (a.lambda_u, b.lambda_u), (a.lambda_z, b.lambda_z)):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-11)


def test_a_reparameterised_controller_is_bitwise_a_fresh_one(runtime: MpcMheProblem) -> None:
    """One build for two value sets: a controller built for A and re-parameterised to B before its
    first step, a controller built for B on the same build, and one on a second build of the shape,
    all give the same results bit for bit."""
    other_build = MpcMheProblem(VALUES_B, TUNING)
    opts = SolverOptions(time_budget_s=30.0)
    moved = MpcMhe(VALUES_A, opts, problem=runtime)
    moved.reparameterise(VALUES_B)
    fresh = MpcMhe(VALUES_B, opts, problem=runtime)
    rebuilt = MpcMhe(VALUES_B, opts, problem=other_build)
    statuses = set()
    for m in _window(VALUES_B, seed=2):
        ra, rb, rc = moved.step(m), fresh.step(m), rebuilt.step(m)
        statuses.add(ra.status)
        for r in (rb, rc):
            assert r.status is ra.status
            assert r.iterations == ra.iterations
            for x, y in ((ra.roll_commands_rad, r.roll_commands_rad), (ra.state_estimate, r.state_estimate),
                         (ra.wind_estimate_mps, r.wind_estimate_mps)):
                assert (x is None) == (y is None)
                if x is not None:
                    assert np.array_equal(x, y)
    assert PlanStatus.CONVERGED in statuses


def test_reparameterise_mid_flight_keeps_the_window(runtime: MpcMheProblem) -> None:
    ctl = MpcMhe(VALUES_A, SolverOptions(time_budget_s=30.0), problem=runtime)
    ms = _window(VALUES_A, seed=3)
    for m in ms[: VALUES_A.past_horizon + 2]:
        ctl.step(m)
    new = replace(VALUES_A, altitudes_m=(47.0, 58.0), airspeeds_mps=(15.5, 16.5))
    ctl.reparameterise(new)
    res = ctl.step(ms[VALUES_A.past_horizon + 2])
    assert res.status is not PlanStatus.WARMING_UP
    assert res.roll_commands_rad is not None
    if ctl.last_solution is not None and res.status is PlanStatus.CONVERGED:
        assert np.array_equal(ctl.last_solution[2][runtime.n_data:], runtime.coefficients(new))
    with pytest.raises(ValueError, match="shape"):
        ctl.reparameterise(replace(VALUES_A, future_horizon=5))
    with pytest.raises(ValueError, match="shape"):
        MpcMhe(TrackingParams.for_aircraft(1, **SHAPE), problem=runtime)  # type: ignore[arg-type]
    baked = MpcMheProblem(VALUES_A, TUNING, runtime_values=False)
    with pytest.raises(ValueError, match="baked"):
        MpcMhe(new, problem=baked)


def test_shared_problem_is_one_build_per_shape_and_tuning() -> None:
    a = shared_problem(VALUES_A, TUNING)
    assert shared_problem(VALUES_B, TUNING) is a
    assert shared_problem(VALUES_PAPER, TUNING) is a
    assert shared_problem(VALUES_A, replace(TUNING, objective_scale=2e-2)) is not a
    assert shared_problem(replace(VALUES_A, past_horizon=4), TUNING) is not a


def test_compiled_cache_entry_depends_on_the_shape_only(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Two value sets of one shape leave one compiled library in the cache; another shape adds one."""
    from planner.minmax import _load_kernels

    if _load_kernels() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("PLANNER_CACHE_DIR", str(tmp_path))
    tun = MpcMheTuning(compile="c")
    small = {"past_horizon": 1, "future_horizon": 1}
    one_a = TrackingParams.for_aircraft(1, **small)  # type: ignore[arg-type]
    one_b = TrackingParams.for_aircraft(1, altitudes_m=(70.0,), airspeeds_mps=(18.0,), lambda_d=80.0,
                                        mhe_residual_weights="noise", **small)  # type: ignore[arg-type]
    pa, pb = MpcMheProblem(one_a, tun), MpcMheProblem(one_b, tun)
    assert pa.solver.compiled
    assert pb.solver.compiled
    assert len(list(tmp_path.glob("mpcmhe_*.so"))) == 1
    assert len(list(tmp_path.glob("mpcmhe_n1_l1_k1_*.so"))) == 1
    MpcMheProblem(replace(one_b, past_horizon=2), tun)
    assert len(list(tmp_path.glob("mpcmhe_*.so"))) == 2
    u, z = np.full(pa.n_u, 0.1), np.linspace(-1.0, 1.0, pa.n_z)
    data = np.linspace(0.0, 3.0, pa.n_data)
    # the cached library evaluates each value set as the SX functions do
    for params, prob in ((one_a, pa), (one_b, pa), (one_b, pb)):
        sx = MpcMheProblem(params, TUNING)
        assert prob.solver.objective(u, z, prob.parameters(data, prob.coefficients(params))) == pytest.approx(
            sx.solver.objective(u, z, sx.parameters(data)), rel=1e-14)
