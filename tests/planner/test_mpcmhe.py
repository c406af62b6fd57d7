"""The MPC/MHE controller of eq. (10)-(11): local saddle property at its solutions, contract
behaviour, and short closed loops on the truth simulation."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from planner.mpcmhe import MpcMhe, MpcMheProblem
from planner.params import SolverOptions, TrackingParams
from planner.types import Measurement, PlanResult, PlanStatus


@pytest.fixture(scope="module")
def problem() -> MpcMheProblem:
    return MpcMheProblem(TrackingParams())


def _sim(params: TrackingParams, wind: tuple[float, float] = (3.0, 0.0), seed: int = 0):  # type: ignore[no-untyped-def]
    from planner.simulation import ConstantVelocityTarget, TruthSimulation

    return TruthSimulation(params, target=ConstantVelocityTarget(velocity_mps=(7.5, 0.0)), wind_mps=wind,
                           seed=seed)


def _feasible_z_perturbation(prob: MpcMheProblem, u: np.ndarray, z: np.ndarray, p: np.ndarray,
                             rng: np.random.Generator, size: float) -> np.ndarray | None:
    params = prob.params
    n, nx = params.n_aircraft, params.state_dim
    scale = np.concatenate([np.tile([1.0, 1.0, 0.01, 0.01], n), [1.0, 1.0, 0.1, 0.1],
                            np.full(prob.n_d, 0.1), [0.1, 0.1]])
    delta = size * scale * rng.uniform(-1.0, 1.0, size=z.size)
    dbar = params.max_target_accel_mps2
    for _ in range(2):
        trial = z + delta
        trial[nx: nx + prob.n_d] = np.clip(trial[nx: nx + prob.n_d], -dbar, dbar)
        if np.all(prob.solver.constraints(u, trial, p) >= 0.0):
            return trial
        # the speed bound is active somewhere: keep the target's velocity profile, perturb the rest
        delta[nx - 2: nx + prob.n_d] = 0.0
    return None


@pytest.mark.slow
def test_solutions_are_local_saddle_points(problem: MpcMheProblem) -> None:
    params = problem.params
    ctl = MpcMhe(params, SolverOptions(time_budget_s=0.5), problem=problem)
    sim = _sim(params)
    rng = np.random.default_rng(0)
    checked = 0
    u_cmd = sim.truth_state[3:8:4]
    for _ in range(30):
        if checked >= 2:
            break
        res = ctl.step(sim.measure())
        if res.roll_commands_rad is not None:
            u_cmd = res.roll_commands_rad
        if res.status is PlanStatus.CONVERGED and ctl.last_solution is not None:
            u, z, p = ctl.last_solution
            j_star = problem.solver.objective(u, z, p)
            tol = 1e-6 * (1.0 + abs(j_star))
            ubar = params.max_roll_rad
            n_z_ok = 0
            for size in (1e-3, 1e-2):
                for _ in range(100):
                    du = size * ubar * rng.uniform(-1, 1, size=u.size)
                    u2 = np.clip(u + du, -ubar, ubar)
                    assert problem.solver.objective(u2, z, p) >= j_star - tol, "u perturbation lowered J"
                    z2 = _feasible_z_perturbation(problem, u, z, p, rng, size)
                    if z2 is not None:
                        n_z_ok += 1
                        assert problem.solver.objective(u, z2, p) <= j_star + tol, "z perturbation raised J"
            assert n_z_ok >= 40
            checked += 1
        sim.advance(u_cmd)
    assert checked >= 1


def test_warm_up_contract_and_reset(problem: MpcMheProblem) -> None:
    params = problem.params
    ctl = MpcMhe(params, problem=problem)
    sim = _sim(params)
    for _k in range(params.past_horizon):
        res = ctl.step(sim.measure())
        assert res.status is PlanStatus.WARMING_UP
        assert res.roll_commands_rad is None
        assert res.attempts == 0
        sim.advance(sim.truth_state[3:8:4])
    res = ctl.step(sim.measure())
    assert res.status is not PlanStatus.WARMING_UP
    assert res.roll_commands_rad is not None
    assert res.roll_commands_rad.shape == (2,)
    assert np.all(np.abs(res.roll_commands_rad) <= params.max_roll_rad)
    if res.status in (PlanStatus.CONVERGED, PlanStatus.FALLBACK):
        assert res.planned_roll_commands_rad is not None
        assert res.planned_roll_commands_rad.shape == (params.future_horizon, 2)
        assert res.state_estimate is not None
        assert res.state_estimate.shape == (12,)
        assert res.estimated_past_states is not None
        assert res.estimated_past_states.shape == (9, 12)
        assert res.predicted_states is not None
        assert res.predicted_states.shape == (11, 12)
        np.testing.assert_allclose(res.estimated_past_states[-1], res.state_estimate)
        np.testing.assert_allclose(res.predicted_states[0], res.state_estimate)
        assert res.wind_estimate_mps is not None
        assert np.linalg.norm(res.wind_estimate_mps) <= 7.5 + 1e-9
        assert res.worst_case_target_accel_mps2 is not None
        assert np.max(np.abs(res.worst_case_target_accel_mps2)) <= params.max_target_accel_mps2 + 1e-9
        assert res.iterations > 0
        assert 1 <= res.attempts <= 5
        assert res.solve_time_s > 0.0
    ctl.reset()
    assert ctl.step(sim.measure()).status is PlanStatus.WARMING_UP


def test_never_raises_on_odd_measurements(problem: MpcMheProblem) -> None:
    params = problem.params
    ctl = MpcMhe(params, SolverOptions(time_budget_s=0.05, max_attempts=2), problem=problem)
    wrong_n = Measurement(np.zeros((3, 4)), np.zeros(2), np.zeros(3))
    assert ctl.step(wrong_n).status is PlanStatus.FAILED
    rng = np.random.default_rng(3)
    # wild but finite data: aircraft teleporting, headings wrapping, huge positions
    for _ in range(params.past_horizon + 4):
        m = Measurement(rng.normal(size=(2, 4)) * np.array([1e5, 1e5, 10.0, 1.0]), rng.normal(size=2) * 1e5,
                        rng.uniform(-2, 2, size=2))
        res = ctl.step(m)
        assert res.status in tuple(PlanStatus)
        if res.roll_commands_rad is not None:
            assert np.all(np.isfinite(res.roll_commands_rad))


def test_thread_safety(problem: MpcMheProblem) -> None:
    params = problem.params
    ctl = MpcMhe(params, SolverOptions(time_budget_s=0.2), problem=problem)
    sim = _sim(params)
    ms = []
    for _ in range(params.past_horizon + 3):
        ms.append(sim.measure())
        sim.advance(sim.truth_state[3:8:4])
    errors: list[BaseException] = []

    def worker() -> None:
        try:
            for m in ms:
                ctl.step(m)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors


def _closed_loop_with_wind(problem: MpcMheProblem, seed: int) -> dict[str, np.ndarray]:
    """75 s of two aircraft tracking a 7.5 m/s target in a 3 m/s East wind: true distances from 15 s
    on, the wind estimates of the converged steps from 45 s on, MHE target errors and fused noise."""
    params = problem.params
    # iteration-bound, not wall-clock-bound (the outcome must not depend on the machine's load): the
    # budget is far above what max_attempts x max_iterations take
    ctl = MpcMhe(params, SolverOptions(time_budget_s=30.0), problem=problem)
    sim = _sim(params, wind=(3.0, 0.0), seed=seed)
    u = sim.truth_state[3:8:4]
    dists, winds, est_err, noise = [], [], [], []
    for k in range(75):
        res = ctl.step(sim.measure())
        if res.roll_commands_rad is not None:
            u = res.roll_commands_rad
        x = sim.truth_state
        if k >= 15:
            dists.append(sim.true_distances_m())
            if res.state_estimate is not None:
                est_err.append(float(np.linalg.norm(res.state_estimate[8:10] - x[8:10])))
                noise.append(float(np.linalg.norm(sim.last_fused_noise_m)))
        if k >= 45 and res.status is PlanStatus.CONVERGED and res.wind_estimate_mps is not None:
            winds.append(res.wind_estimate_mps)
        sim.advance(u)
    return {"distances": np.array(dists), "winds": np.array(winds), "est_err": np.array(est_err),
            "noise": np.array(noise)}


def _assert_tracked_with_wind_estimated(run: dict[str, np.ndarray], wind_tolerance_mps: float = 0.5) -> None:
    d = run["distances"]
    # tracked: the nearer aircraft stays close, neither drifts away
    assert np.max(d) < 250.0
    assert np.mean(np.min(d, axis=1)) < 110.0
    # wind estimate within 0.5 m/s of the truth (mean of the converged steps of the last 30 s)
    assert len(run["winds"]) >= 10
    assert np.linalg.norm(np.mean(run["winds"], axis=0) - np.array([3.0, 0.0])) < wind_tolerance_mps
    # MHE target-position error comparable to the fused measurement noise
    assert np.mean(run["est_err"]) < 1.3 * np.mean(run["noise"])
    assert math.isfinite(float(np.mean(run["est_err"])))


@pytest.mark.slow
def test_closed_loop_constant_velocity_target_with_wind(problem: MpcMheProblem) -> None:
    """Table 1's weights (the paper's J_k); one seed: with the plain residual norm the wind estimate
    wanders by about 1 m/s from step to step, and its 30 s mean is off by 0.16-1.32 m/s over seeds
    0-4 (0.72, 0.41, 0.79, 0.16 with the values as constants of the build, 1.16, 0.82, 0.66, 1.32, 0.36
    with them as runtime parameters: which seeds pass 0.5 m/s is decided by round-off in this
    chaotic closed loop), hence 1.5 m/s here; the daemon's weighting is held to 0.5 m/s below."""
    _assert_tracked_with_wind_estimated(_closed_loop_with_wind(problem, seed=1), wind_tolerance_mps=1.5)


@pytest.fixture(scope="module")
def daemon_problem() -> MpcMheProblem:
    """The cost weights of the daemon's planner (gcs.config.PlannerConfig's defaults, checked in
    tests/gcs/test_config_cli.py): lambda_d = 55, noise-weighted residuals; the other parameters are
    Table 1's and the truth simulation's (its roll bandwidth, not the emulator's)."""
    return MpcMheProblem(TrackingParams(lambda_d=55.0, mhe_residual_weights="noise"))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_closed_loop_wind_estimate_in_the_daemon_configuration(daemon_problem: MpcMheProblem,
                                                              seed: int) -> None:
    run = _closed_loop_with_wind(daemon_problem, seed)
    _assert_tracked_with_wind_estimated(run)
    # and step by step, not only on average. Measured over seeds 0-9: the 90th percentile of the
    # per-step error is 0.89-1.29 m/s here, 1.62-2.00 m/s with the paper's plain residual norm
    errors = np.linalg.norm(run["winds"] - np.array([3.0, 0.0]), axis=1)
    assert np.percentile(errors, 90) < 1.5


@pytest.mark.slow
def test_a_lone_aircraft_converges_with_the_daemons_one_aircraft_weight() -> None:
    """One aircraft (configured alone, or the survivor of a pair) with gcs.config.PlannerConfig's
    lambda_d_one_aircraft = 80: its g is about twice as convex in the target's position as a pair's
    (planner-bench's figures for 55 and 80: docs/SOLVER.md, "The lone aircraft's weight")."""
    params = TrackingParams.for_aircraft(1, lambda_d=80.0, mhe_residual_weights="noise")
    ctl = MpcMhe(params, SolverOptions(time_budget_s=30.0))
    sim = _sim(params, wind=(3.0, 0.0), seed=0)
    u = sim.truth_state[3:4].copy()
    converged, dists = [], []
    for k in range(90):
        res = ctl.step(sim.measure())
        if res.roll_commands_rad is not None:
            u = res.roll_commands_rad
        if k >= 20:
            converged.append(res.status is PlanStatus.CONVERGED)
            dists.append(float(sim.true_distances_m()[0]))
        sim.advance(u)
    assert np.mean(converged) >= 0.97
    assert np.mean(dists) < 110.0
    assert np.max(dists) < 250.0


def test_future_lambda_d_changes_only_the_future_acceleration_weight() -> None:
    from planner.mpcmhe import MpcMheTuning

    params = TrackingParams()
    tun = MpcMheTuning(compile="none")
    base = MpcMheProblem(params, tun)
    heavy = MpcMheProblem(params, tun, future_lambda_d=40.0)
    rng = np.random.default_rng(7)
    big_l = params.past_horizon
    for _ in range(3):
        u = rng.normal(size=base.n_u) * 0.3
        z = rng.normal(size=base.n_z)
        data = rng.normal(size=base.n_data)
        # each problem's default values, and the same build with the other's values (runtime parameters)
        p0, p1 = base.parameters(data), heavy.parameters(data)
        p1_on_base = base.parameters(data, base.coefficients(params, 40.0))
        d = z[params.state_dim: params.state_dim + base.n_d].reshape(-1, 2)
        expected = -(40.0 - params.lambda_d) * float(np.sum(d[big_l:] ** 2))
        _, j0 = base.trajectory(u, z, p0)
        _, j1 = heavy.trajectory(u, z, p1)
        assert j1 - j0 == pytest.approx(expected, rel=1e-9, abs=1e-9)
        assert base.trajectory(u, z, p1_on_base)[1] == j1
        scale = tun.objective_scale
        assert heavy.solver.objective(u, z, p1) - base.solver.objective(u, z, p0) == pytest.approx(
            scale * expected, rel=1e-9, abs=1e-9)
    with pytest.raises(ValueError, match="future_lambda_d"):
        MpcMheProblem(params, tun, future_lambda_d=-1.0)


def _check_criteria(res: PlanResult) -> None:
    """The two convergence criteria a step reports agree with its status."""
    if res.status is PlanStatus.CONVERGED:
        assert res.verified_minmax
        assert res.first_order_stationary
        assert res.worst_case_source == "solve"
    elif res.status is PlanStatus.STATIONARY:
        assert res.first_order_stationary
        assert not res.verified_minmax
        assert res.worst_case_source == "solve"
    else:
        assert not res.verified_minmax


@pytest.mark.slow
def test_the_paper_rules_apply_first_order_points_at_table_1s_weights(problem: MpcMheProblem) -> None:
    """Table 1's lambda_d = 10 with the first-order policy "apply" and the paper's restart rule: most
    steps end at first-order points, many of which are not local maxima of the target (STATIONARY)."""
    params = problem.params
    ctl = MpcMhe(params, SolverOptions(first_order_policy="apply", restart_rule="paper"), problem=problem)
    sim = _sim(params)
    results = []
    u = sim.truth_state[3:8:4].copy()
    for _k in range(params.past_horizon + 20):
        res = ctl.step(sim.measure())
        if res.status is not PlanStatus.WARMING_UP:
            _check_criteria(res)
            results.append(res)
        if res.roll_commands_rad is not None:
            u = res.roll_commands_rad
        sim.advance(u)
    assert sum(r.status is PlanStatus.STATIONARY for r in results) >= 1
    assert sum(r.first_order_stationary for r in results) >= 0.6 * len(results)


@pytest.mark.slow
def test_a_fallback_step_hands_on_the_previous_plans_worst_case(problem: MpcMheProblem) -> None:
    """With the default (verified) policy at Table 1's lambda_d = 10 many steps fall back; their d* is
    the last converged plan's d*_{k|j}, like their commands, and labelled so."""
    params = problem.params
    ctl = MpcMhe(params, problem=problem)
    sim = _sim(params)
    n, ts, big_k = params.n_aircraft, params.sample_period_s, params.future_horizon
    solved: PlanResult | None = None
    since = 0
    fallbacks = 0
    u = sim.truth_state[3:8:4].copy()
    for _k in range(params.past_horizon + 16):
        res = ctl.step(sim.measure())
        if res.status is not PlanStatus.WARMING_UP:
            _check_criteria(res)
        if res.status is PlanStatus.FALLBACK:
            assert res.worst_case_source == "previous_plan"
            assert solved is not None
            assert solved.predicted_states is not None
            vel = solved.predicted_states[:, 4 * n + 2: 4 * n + 4]
            m = min(since + 1, big_k - 1)
            d_plan = (vel[m + 1] - vel[m]) / ts  # d*_{k|j} of the plan solved at step j = k - m
            assert res.worst_case_target_accel_mps2 is not None
            np.testing.assert_allclose(res.worst_case_target_accel_mps2, d_plan, atol=1e-9)
            assert solved.planned_roll_commands_rad is not None
            assert res.roll_commands_rad is not None
            np.testing.assert_allclose(res.roll_commands_rad, solved.planned_roll_commands_rad[m])
            fallbacks += 1
        if res.roll_commands_rad is not None:
            u = res.roll_commands_rad
        since += 1
        if res.status is PlanStatus.CONVERGED:
            solved, since = res, 0
        sim.advance(u)
    assert fallbacks >= 1
