"""The min-max solver's iterates on recorded solves, bit for bit.

A dozen solves (small problems with curved constraints of both players, max-player curvature steps,
both barrier schedules and curvature modifications, a curvature stall, first-order acceptance, and
one MPC/MHE window of eq. 11) were recorded in ``data/minmax_recorded_solves.json``: the status,
iterations, the per-iteration history (||grad L||, max lam F, mu, alpha, eps) and the last iterate
with its multipliers, every float as its exact hex form. A restructuring of the solver that is
meant to leave the arithmetic alone must reproduce them exactly.

The bits depend on the numerical libraries (BLAS kernels, LAPACK, CasADi's SX evaluation), so the
recording names them; on another set the comparison is skipped with the reason (re-record there with
``python tests/planner/test_minmax_recorded.py --record`` from a checkout whose solver is the
reference). The SX functions and numpy kernels are used (``compile="none"``, and the C kernels give
the numpy kernels' bits, tests/planner/test_minmax.py), so the recording does not depend on gcc.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
import scipy
import threadpoolctl

from planner.minmax import MinMaxProblem, MinMaxResult, MinMaxSettings

RECORDING = Path(__file__).with_name("data") / "minmax_recorded_solves.json"


def _libraries() -> dict[str, str]:
    blas = [f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')}"
            for i in threadpoolctl.threadpool_info() if i.get("user_api") == "blas"]
    return {"numpy": np.__version__, "scipy": scipy.__version__, "casadi": ca.__version__,
            "blas": "; ".join(sorted(blas))}


def _double_well() -> MinMaxProblem:
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 1)
    f = u**4 / 4 - u**2 / 2 - z**4 / 4 + z**2 / 2 + u * z / 10
    return MinMaxProblem(u, z, f, ca.vertcat(3 - u, 3 + u), ca.vertcat(3 - z, 3 + z), compile="none")


def _disc() -> MinMaxProblem:
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 2)
    c = ca.vertcat(2.0 + 0.1 * u[0], 1.0)
    f = u[0] ** 2 - ca.sumsqr(z - c)
    return MinMaxProblem(u, z, f, ca.vertcat(1 - u, 1 + u), 1 - ca.sumsqr(z), compile="none")


def _convex_max_player(coupling: float) -> MinMaxProblem:
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 1)
    f = (u[0] - 0.3) ** 2 + 0.5 * z[0] ** 2 + coupling * u[0] * z[0]
    return MinMaxProblem(u, z, f, ca.vertcat(1 - u, 1 + u), ca.vertcat(1 - z, 1 + z), compile="none")


def _curved_both() -> MinMaxProblem:
    u, z = ca.SX.sym("u", 3), ca.SX.sym("z", 4)
    f = ca.sumsqr(u) + 0.3 * ca.sumsqr(z) - 0.8 * ca.sumsqr(z[:2]) + u[0] * z[1] * z[2] + ca.sin(u[1]) * z[3]
    fu = ca.vertcat(1 - u, 1 + u, 2 - u[0] * u[2])
    fz = ca.vertcat(1 - z, 1 + z, 3 - ca.sumsqr(z[1:3]) - u[1] * z[1], 2 - z[2] * z[3])
    return MinMaxProblem(u, z, f, fu, fz, compile="none")


def _box_corners() -> MinMaxProblem:
    u, z = ca.SX.sym("u", 1), ca.SX.sym("z", 2)
    f = u**2 + u * z[0] + ca.dot(z, z)
    return MinMaxProblem(u, z, f, ca.vertcat(1 - u, 1 + u), ca.vertcat(2 - z, 2 + z), compile="none")


def _unconstrained() -> MinMaxProblem:
    u, z, p = ca.SX.sym("u", 2), ca.SX.sym("z", 1), ca.SX.sym("p", 3)
    f = ca.sumsqr(u - p[:2]) - (z - p[2]) ** 2 + u[0] * z
    return MinMaxProblem(u, z, f, parameters=p, compile="none")


Solve = Callable[[], MinMaxResult]


def _small_solves() -> dict[str, Solve]:
    well, disc, convex, symmetric = _double_well(), _disc(), _convex_max_player(0.1), _convex_max_player(0.0)
    both, corners, free = _curved_both(), _box_corners(), _unconstrained()
    rng = np.random.default_rng(5)
    starts = [(rng.uniform(-0.4, 0.4, 3), rng.uniform(-0.4, 0.4, 4)) for _ in range(3)]
    first_order = MinMaxSettings(acceptance="first_order", curvature_steps=False, eps_max=1e6)
    one, zero = np.array([0.1]), np.array([0.0])
    flip = MinMaxSettings(curvature_modification="flip")

    def solve(prob: MinMaxProblem, u0: Any, z0: Any, settings: MinMaxSettings | None = None,
              p: Any = None) -> Solve:
        return lambda: prob.solve(np.asarray(u0, float), np.asarray(z0, float), p, settings,
                                  record_history=True)

    return {
        "double_well": solve(well, one, one),
        "double_well_monotone": solve(well, one, one, MinMaxSettings(mu_schedule="monotone")),
        "disc": solve(disc, [0.5], [0.0, 0.0]),
        "convex_max_player": solve(convex, zero, zero),
        "convex_max_player_flip": solve(convex, [0.3], [-0.03], flip),
        "first_order_stationary": solve(symmetric, zero, zero, first_order),
        "first_order_verified": solve(convex, [0.2], [0.9], first_order),
        "box_corners_stall": solve(corners, [0.2], [0.01, 0.02], MinMaxSettings(curvature_run_limit=1)),
        "box_corners_flip": solve(corners, [0.2], [0.01, 0.02], flip),
        "box_corners": solve(corners, [0.2], [0.01, 0.02]),
        "unconstrained": solve(free, [0.0, 0.0], [0.0], p=np.array([1.0, -2.0, 0.5])),
        **{f"curved_both_{i}": solve(both, u0, z0) for i, (u0, z0) in enumerate(starts)},
        "curved_both_max_iterations": solve(both, *starts[0], MinMaxSettings(max_iterations=3)),
    }


def _mpcmhe_solves() -> dict[str, Solve]:
    """Cold solves of one eq. (11) window (two aircraft, L = 3, K = 4) as in test_runtime_values."""
    from planner.mpcmhe import MpcMhe, MpcMheProblem, MpcMheTuning
    from planner.params import SolverOptions, TrackingParams
    from planner.simulation import ConstantVelocityTarget, TruthSimulation

    params = TrackingParams(airspeeds_mps=(14.0, 17.0), altitudes_m=(52.0, 61.0),
                            roll_bandwidth_per_s=(2.17, 1.9), lambda_d=55.0, mhe_residual_weights="noise",
                            past_horizon=3, future_horizon=4)
    problem = MpcMheProblem(params, MpcMheTuning(compile="none"))
    ctl = MpcMhe(params, SolverOptions(max_attempts=1), problem=problem)
    sim = TruthSimulation(params, target=ConstantVelocityTarget(velocity_mps=(6.0, 1.0)),
                          wind_mps=(2.0, -1.0), seed=0)
    for _ in range(params.past_horizon + 1):
        m = sim.measure()
        sim.advance(sim.truth_state[3:8:4] + 0.05)
        ctl.step(m)
    p = ctl._window()[0]
    ys = ctl._window()[3]
    u0 = ctl._interior_u(np.tile(ys[-1, [3, 7]], params.future_horizon))
    z0 = ctl._feasible_z(ctl._cold_x0(ys), np.zeros(problem.n_d), np.zeros(2))

    def solve(settings: MinMaxSettings) -> Solve:
        return lambda: problem.solver.solve(u0, z0, p, settings, record_history=True)

    def warm() -> MinMaxResult:
        # from the cold solution with its multipliers, a step of the target's data later
        cold = problem.solver.solve(u0, z0, p, MinMaxSettings(max_iterations=60, mu_initial=0.3))
        shifted = p.copy()
        shifted[problem.n_data - 2: problem.n_data] += 0.4
        lam0 = np.concatenate([cold.lambda_u, cold.lambda_z])
        return problem.solver.solve(cold.u, cold.z, shifted, MinMaxSettings(mu_initial=1e-2),
                                    multipliers0=lam0, record_history=True)

    return {"mpcmhe_cold": solve(MinMaxSettings(max_iterations=60, mu_initial=0.3)),
            "mpcmhe_cold_first_order": solve(MinMaxSettings(max_iterations=60, mu_initial=1e-2,
                                                            acceptance="first_order",
                                                            curvature_steps=False, eps_max=1e6)),
            "mpcmhe_warm": warm}


def _hex(values: Any) -> list[str]:
    return [float(x).hex() for x in np.asarray(values, dtype=np.float64).reshape(-1)]


def _record(res: MinMaxResult) -> dict[str, Any]:
    return {
        "status": res.status.value,
        "iterations": res.iterations,
        "first_order": res.first_order,
        "history": [_hex(h) for h in res.history],
        "u": _hex(res.u), "z": _hex(res.z), "lambda_u": _hex(res.lambda_u), "lambda_z": _hex(res.lambda_z),
        "scalars": _hex([res.objective, res.gradient_norm, res.complementarity, res.eps_u, res.eps_z,
                         res.mu]),
    }


@functools.cache
def _all_solves() -> dict[str, Solve]:
    return {**_small_solves(), **_mpcmhe_solves()}


NAMES = (
    "box_corners",
    "box_corners_flip",
    "box_corners_stall",
    "convex_max_player",
    "convex_max_player_flip",
    "curved_both_0",
    "curved_both_1",
    "curved_both_2",
    "curved_both_max_iterations",
    "disc",
    "double_well",
    "double_well_monotone",
    "first_order_stationary",
    "first_order_verified",
    "mpcmhe_cold",
    "mpcmhe_cold_first_order",
    "mpcmhe_warm",
    "unconstrained",
)


@pytest.fixture(scope="module")
def recording() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(RECORDING.read_text(encoding="utf-8"))
    if data["libraries"] != _libraries():
        pytest.skip(f"recorded with {data['libraries']}, these are {_libraries()}")
    return data


def test_the_recording_covers_every_solve_and_path(recording: dict[str, Any]) -> None:
    solves = recording["solves"]
    assert sorted(solves) == sorted(_all_solves()) == list(NAMES)
    statuses = {s["status"] for s in solves.values()}
    assert {"converged", "stationary", "curvature_stall", "max_iterations"} <= statuses
    # max-player curvature steps (negative alpha in the history) were taken
    assert any(float.fromhex(h[3]) < 0.0 for s in solves.values() for h in s["history"])


@pytest.mark.parametrize("name", NAMES)
def test_solver_reproduces_the_recorded_iterates_bitwise(recording: dict[str, Any], name: str) -> None:
    assert _record(_all_solves()[name]()) == recording["solves"][name]


def _write_recording() -> None:
    solves = {name: _record(solve()) for name, solve in sorted(_all_solves().items())}
    RECORDING.parent.mkdir(exist_ok=True)
    RECORDING.write_text(json.dumps({"libraries": _libraries(), "solves": solves}, indent=0) + "\n",
                         encoding="utf-8")


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/planner/test_minmax_recorded.py --record")
    from planner.blas import use_single_thread_blas

    use_single_thread_blas()
    _write_recording()
    print(f"wrote {RECORDING} ({RECORDING.stat().st_size} bytes)")
