"""``planner-bench``: the paper's nine computation cases (Table 2) on the truth simulation.

Cases: constant-velocity target (7.5 m/s East), evasive target (applies the solver's own worst-case
d*_{k|k}), casual-driver target; wind 0, 3, 6 m/s, East for the first two and south-east
(1, -1)/sqrt(2) for the driver (paper sec. 0.4). Each case runs ``--steps`` steps (default 330 =
30 warm-up + 300); statistics are over the steps after the warm-up. Figures are wall-clock on the
machine at hand (single-threaded BLAS); print them beside Table 2 of the paper (C on a 2.3 GHz i7).

Usage: ``planner-bench [--formulation daemon|paper] [--cases cv-0,evasive-3,...] [--steps 330]
[--seeds N|a,b,..] [--json PATH] [--lambda-d X] [--lambda-d-future X] [--compare-lambda-d X]
[--mhe-residual-weights paper|noise] [--first-order-policy fallback|apply] [--restart-rule daemon|paper]
[--inner-maxima single|multi] [--aircraft N] [--baked]``.

``--formulation daemon`` (default) measures what the daemon flies: lambda_d = 55 (80 for one
aircraft), noise-weighted MHE residuals and the daemon's solver options (verified local min-max only,
the previous plan otherwise; the daemon's restart rule and 0.5 s budget). ``--formulation paper``
measures Table 1's problem (lambda_d = 10, eq. (10)'s plain norm) with the paper's rules: a first-order
stationary point is applied (``--first-order-policy apply``) and every attempt gets 140 iterations with
random restarts within T_s (``--restart-rule paper``). The individual flags override either.
Every step reports both criteria: "fo%" (first-order stationary: KKT residuals within tolerance,
whatever the curvature) and "ver%" (a verified local min-max: no inertia correction left), beside the
paper's "% converge".
``--seeds`` runs each case once per seed (truth simulation noise, casual driver and restarts) and
pools all steps of all seeds into one row; the closed loop is chaotic (a seed decides whether the
trajectory visits the rare steps where no attempt converges), so one seed's conv% is a noisy figure:
the row shows the per-seed range too. ``--lambda-d`` replaces Table 1's lambda_d = 10 everywhere in
eq. (10); ``--lambda-d-future`` weighs only the future accelerations d_k..d_{k+K-1}
differently; ``--mhe-residual-weights noise`` whitens the aircraft's residuals as the daemon does
(all three are deviations from the paper, for comparison; the default is Table 1 and eq. (10)).
``--compare-lambda-d X`` prints the main table and then the same with lambda_d = X (the JSON then has
a "comparison" entry; docs/SOLVER.md has the comparisons that chose the daemon's lambda_d).

``--baked`` builds the problem with its values as constants of the generated code (the build before
runtime parameters, ``MpcMheProblem(runtime_values=False)``) to compare its cost per iteration with
the default build, whose values are runtime parameters (one build per shape).

Iteration counts do not depend on the machine's load, wall-clock times do: the load average is
printed and stored with the figures, beside the mean process CPU time per step ("cpu", ms) and per
iteration ("cpu/it", ms), which compare runs on the shared machine more fairly.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from planner.blas import use_single_thread_blas
from planner.mpcmhe import MpcMhe, MpcMheProblem
from planner.paper_tables import paper_tables_json
from planner.params import (
    DAEMON_LAMBDA_D,
    DAEMON_LAMBDA_D_ONE_AIRCRAFT,
    DAEMON_MHE_RESIDUAL_WEIGHTS,
    FIRST_ORDER_POLICIES,
    INNER_MAXIMA,
    MHE_RESIDUAL_WEIGHTS,
    RESTART_RULES,
    SolverOptions,
    TrackingParams,
)
from planner.types import PlanStatus

__all__ = ["CASES", "FORMULATIONS", "main", "parse_seeds", "run_case", "run_steps", "summarize"]

#: --formulation: "daemon" (what the daemon flies, the default) or "paper" (Table 1 and the paper's rules)
FORMULATIONS = ("daemon", "paper")

WARMUP_STEPS = 30
_SE = (1.0 / math.sqrt(2.0), -1.0 / math.sqrt(2.0))

#: name -> (scenario, wind vector [m/s])
CASES: dict[str, tuple[str, tuple[float, float]]] = {}
for _w in (0, 3, 6):
    CASES[f"cv-{_w}"] = ("const_vel", (float(_w), 0.0))
    CASES[f"evasive-{_w}"] = ("evasive", (float(_w), 0.0))
    CASES[f"driver-{_w}"] = ("log", (_w * _SE[0], _w * _SE[1]))

def _table2() -> tuple[dict[str, dict[str, list[float]]], str]:
    """Table 2 of the paper (min, mean, std [ms], % converged) per scenario and wind, and its source."""
    t2 = paper_tables_json()["table2_compute"]
    return {k: t2[k] for k in ("const_vel", "evasive", "log")}, "the paper's Table 2"


def _target(scenario: str, seed: int) -> Any:
    from planner.simulation import CasualDriverTarget, ConstantVelocityTarget, EvasiveTarget

    if scenario == "const_vel":
        return ConstantVelocityTarget(velocity_mps=(7.5, 0.0))
    if scenario == "evasive":
        return EvasiveTarget()
    return CasualDriverTarget(seed=seed)


def run_steps(name: str, steps: int, params: TrackingParams, options: SolverOptions,
              problem: MpcMheProblem, seed: int = 0) -> dict[str, Any]:
    """Run one case for one seed; return the per-step records of the steps after the warm-up
    (lists keyed "time_ms", "cpu_ms", "iterations", "attempts", "first", "converged" (a verified local
    min-max), "first_order" (first-order stationary), "status", "est_err_m", "noise_m",
    "wind_err_mps"), the input of :func:`summarize`."""
    from planner.simulation import TruthSimulation

    scenario, wind = CASES[name]
    sim = TruthSimulation(params, target=_target(scenario, seed), wind_mps=wind, seed=seed)
    ctl = MpcMhe(params, options, problem=problem)
    n = params.n_aircraft
    u = sim.truth_state[3: 4 * n: 4].copy()
    rec: dict[str, list[Any]] = {k: [] for k in _RECORD_KEYS}
    for k in range(steps):
        y = sim.measure()
        t0 = time.perf_counter()
        c0 = time.process_time()
        res = ctl.step(y)
        dt = time.perf_counter() - t0
        dc = time.process_time() - c0
        accel = None
        if res.roll_commands_rad is not None:
            u = res.roll_commands_rad
        if scenario == "evasive" and res.worst_case_target_accel_mps2 is not None:
            accel = res.worst_case_target_accel_mps2
        if k >= WARMUP_STEPS:
            rec["status"].append(res.status.value)
            rec["time_ms"].append(dt * 1e3)
            rec["cpu_ms"].append(dc * 1e3)
            rec["iterations"].append(res.iterations)
            rec["attempts"].append(res.attempts)
            rec["first"].append(bool(res.first_attempt_converged))
            # a verified local min-max (in the "multi" mode CONVERGED means certified instead)
            rec["converged"].append(res.status is PlanStatus.CONVERGED and not res.certified)
            rec["first_order"].append(bool(res.first_order_stationary))
            rec["certified"].append(bool(res.certified))
            x = sim.truth_state
            if res.state_estimate is not None:
                err = res.state_estimate[4 * n: 4 * n + 2] - x[4 * n: 4 * n + 2]
                rec["est_err_m"].append(float(np.linalg.norm(err)))
            if res.wind_estimate_mps is not None:
                rec["wind_err_mps"].append(float(np.linalg.norm(res.wind_estimate_mps - np.asarray(wind))))
            rec["noise_m"].append(float(np.linalg.norm(sim.last_fused_noise_m)))
        sim.advance(u, accel)
    return rec


_RECORD_KEYS = ("time_ms", "cpu_ms", "iterations", "attempts", "first", "converged", "first_order", "status",
                "est_err_m", "noise_m", "wind_err_mps", "certified")


def _mean(xs: list[Any], empty: float = float("nan")) -> float:
    return float(np.mean(xs)) if xs else empty


def summarize(name: str, records: list[dict[str, list[Any]]], time_budget_s: float) -> dict[str, Any]:
    """Summary statistics of one case pooled over all steps of all seeds' records (one record per
    seed, from :func:`run_steps`), plus the per-seed converged percentages and their spread."""
    # records without "first_order" (older callers): a converged step is first-order stationary
    records = [r if "first_order" in r else {**r, "first_order": list(r["converged"])} for r in records]
    # records without "certified" (older callers, the single-saddle mode): none is
    records = [r if "certified" in r else {**r, "certified": [False] * len(r["converged"])} for r in records]
    pooled: dict[str, list[Any]] = {k: [x for r in records for x in r[k]] for k in _RECORD_KEYS}
    times, iters, cpu = pooled["time_ms"], pooled["iterations"], pooled["cpu_ms"]
    conv_iters = [i for i, c in zip(iters, pooled["converged"], strict=True) if c]
    statuses: dict[str, int] = {}
    for s in pooled["status"]:
        statuses[s] = statuses.get(s, 0) + 1
    per_seed_conv = [100.0 * _mean(r["converged"], 0.0) for r in records]
    per_seed_fo = [100.0 * _mean(r["first_order"], 0.0) for r in records]
    t = np.array(times) if times else np.zeros(1)
    n_iter = int(np.sum(iters)) if iters else 0
    return {
        "case": name,
        "steps": len(times),
        "seeds": len(records),
        "min_ms": float(t.min()),
        "mean_ms": float(t.mean()),
        "std_ms": float(t.std()),
        "p95_ms": float(np.percentile(t, 95)),
        "max_ms": float(t.max()),
        "mean_iterations": _mean(iters, 0.0),
        "p95_iterations": float(np.percentile(iters, 95)) if iters else 0.0,
        "mean_iterations_converged": _mean(conv_iters),
        "mean_attempts": _mean(pooled["attempts"], 0.0),
        "ms_per_iteration": float(t.sum() / max(1, n_iter)) if iters else float("nan"),
        # process CPU time per iteration: the solver's cost, insensitive to descheduling by other load
        "cpu_ms_per_iteration": float(np.sum(cpu) / max(1, n_iter)) if iters else float("nan"),
        "over_budget_steps": int(np.sum(t > 1e3 * time_budget_s)),
        # CPU time of the process per step: a wall-clock max far above the CPU max means the process
        # was descheduled (shared machine), not that the solver ignored its deadline
        "max_cpu_ms": float(np.max(cpu)) if cpu else float("nan"),
        "mean_cpu_ms": _mean(cpu),
        "p95_cpu_ms": float(np.percentile(cpu, 95)) if cpu else float("nan"),
        # inner_maxima = "multi": the worst of the target's maxima certified (docs/SOLVER.md)
        "certified_pct": 100.0 * _mean(pooled["certified"], 0.0),
        "first_attempt_pct": 100.0 * _mean(pooled["first"], 0.0),
        # both criteria: the verified local min-max ("converged", "verified") and first-order stationary
        "converged_pct": 100.0 * _mean(pooled["converged"], 0.0),
        "verified_pct": 100.0 * _mean(pooled["converged"], 0.0),
        "first_order_pct": 100.0 * _mean(pooled["first_order"], 0.0),
        "first_order_pct_per_seed": per_seed_fo,
        "converged_pct_per_seed": per_seed_conv,
        "converged_pct_seed_min": min(per_seed_conv) if per_seed_conv else 0.0,
        "converged_pct_seed_max": max(per_seed_conv) if per_seed_conv else 0.0,
        "mean_est_err_m": _mean(pooled["est_err_m"]),
        "mean_noise_m": _mean(pooled["noise_m"]),
        "mean_wind_err_mps": _mean(pooled["wind_err_mps"]),
        "statuses": statuses,
    }


def run_case(name: str, steps: int, params: TrackingParams, options: SolverOptions,
             problem: MpcMheProblem, seed: int = 0) -> dict[str, Any]:
    """Run one case for one seed; return its summary statistics (steps after the warm-up)."""
    rec = run_steps(name, steps, params, options, problem, seed=seed)
    return summarize(name, [rec], options.time_budget_s)


def _run_table(params: TrackingParams, future_lambda_d: float | None, names: list[str], steps: int,
               seeds: list[int], options: SolverOptions,
               table2: dict[str, dict[str, list[float]]], formulation: str = "daemon",
               baked: bool = False) -> dict[str, Any]:
    """Build the problem, run the cases (each over all ``seeds``: truth simulation and restarts),
    print one table of statistics pooled over the seeds; return the JSON summary of the run."""
    t0 = time.perf_counter()
    problem = MpcMheProblem(params, future_lambda_d=future_lambda_d, runtime_values=not baked)
    build_s = time.perf_counter() - t0
    load0 = os.getloadavg()
    ldf = future_lambda_d if future_lambda_d is not None else params.lambda_d
    multi = len(seeds) > 1
    certified = options.inner_maxima == "multi"
    seed_txt = f"seeds {','.join(map(str, seeds))} pooled" if multi else f"seed {seeds[0]}"
    what = ("what the daemon flies (its defaults)" if formulation == "daemon"
            else "Table 1's formulation with the paper's rules")
    budget = ("T_s" if options.restart_rule == "paper" else f"{options.time_budget_s:g} s")
    print(f"planner-bench: formulation {formulation!r}, {what}: {params.n_aircraft} aircraft, "
          f"lambda_d = {params.lambda_d} (future d: {ldf}), MHE residual weights "
          f"{params.mhe_residual_weights!r}; solver: first-order policy {options.first_order_policy!r}, "
          f"restart rule {options.restart_rule!r}, {options.max_iterations} iterations, "
          + ("inner maxima 'multi' (the worst of the target's local maxima; iterations are the "
             "max player's), " if certified else "") +
          f"{options.max_attempts} attempts, wall budget {budget}; {steps} steps/case "
          f"({WARMUP_STEPS} warm-up), {seed_txt}, build {build_s:.1f} s, compiled={problem.solver.compiled}, "
          f"values {'baked' if baked else 'runtime'}, "
          f"load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}")
    header = (f"{'case':<11}{'min':>7}{'mean':>7}{'std':>7}{'p95':>7}{'max':>8}{'iter':>6}{'it95':>6}"
              f"{'1st%':>7}{'fo%':>7}{'ver%':>7}" + (f"{'seeds ver%':>14}" if multi else "") +
              (f"{'cert%':>7}{'cpu95':>7}" if certified else "") +
              f"{'cpu':>7}{'cpu/it':>7}"
              f"  | paper min/mean/std/conv%   est_err/noise m  wind_err")
    print(header)
    results = []
    for name in names:
        recs = [run_steps(name, steps, params, replace(options, seed=sd), problem, seed=sd) for sd in seeds]
        r = summarize(name, recs, options.time_budget_s)
        results.append(r)
        scen, wind = CASES[name]
        paper = table2[scen][str(round(math.hypot(*wind)))]
        spread = f"{r['converged_pct_seed_min']:7.1f}-{r['converged_pct_seed_max']:5.1f} " if multi else ""
        print(f"{name:<11}{r['min_ms']:7.1f}{r['mean_ms']:7.1f}{r['std_ms']:7.1f}{r['p95_ms']:7.1f}"
              f"{r['max_ms']:8.1f}{r['mean_iterations']:6.1f}{r['p95_iterations']:6.0f}"
              f"{r['first_attempt_pct']:7.1f}{r['first_order_pct']:7.1f}{r['converged_pct']:7.1f}{spread}"
              + (f"{r['certified_pct']:7.1f}{r['p95_cpu_ms']:7.1f}" if certified else "") +
              f"{r['mean_cpu_ms']:7.1f}{r['cpu_ms_per_iteration']:7.3f}"
              f"  | {paper[0]:>4.0f} {paper[1]:>4.0f} {paper[2]:>4.0f} {paper[3]:>4.0f}%"
              f"        {r['mean_est_err_m']:5.2f}/{r['mean_noise_m']:5.2f}"
              f"     {r['mean_wind_err_mps']:5.2f}",
              flush=True)
    load1 = os.getloadavg()
    print(f"load average at the end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    return {"formulation": formulation, "first_order_policy": options.first_order_policy,
            "restart_rule": options.restart_rule, "max_iterations": options.max_iterations,
            "inner_maxima": options.inner_maxima,
            "max_attempts": options.max_attempts,
            "n_aircraft": params.n_aircraft, "lambda_d": params.lambda_d, "lambda_d_future": ldf,
            "mhe_residual_weights": params.mhe_residual_weights, "steps": steps, "seeds": seeds,
            "build_s": build_s, "baked": baked, "load_average_start": list(load0),
            "load_average_end": list(load1),
            "time_budget_s": options.time_budget_s, "results": results}


def parse_seeds(text: str) -> list[int]:
    """``--seeds``: "N" means seeds 0..N-1, "a,b,c" those seeds (distinct, >= 0)."""
    parts = [t.strip() for t in text.split(",") if t.strip()]
    if not parts:
        raise ValueError("no seeds given")
    if len(parts) == 1 and "," not in text:
        n = int(parts[0])
        if n < 1:
            raise ValueError("the number of seeds must be >= 1")
        return list(range(n))
    seeds = [int(t) for t in parts]
    if min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ValueError("seeds must be distinct and >= 0")
    return seeds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="planner-bench", description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ",".join(CASES))
    ap.add_argument("--steps", type=int, default=WARMUP_STEPS + 300)
    ap.add_argument("--json", type=Path, default=None, help="write the results to this file")
    ap.add_argument("--formulation", choices=FORMULATIONS, default="daemon",
                    help="'daemon' (default): what the daemon flies (lambda_d 55, noise-weighted residuals, "
                         "its solver options); 'paper': Table 1 (lambda_d 10, plain norm) with the paper's "
                         "rules (first-order policy 'apply', restart rule 'paper')")
    ap.add_argument("--lambda-d", type=float, default=None,
                    help="override lambda_d (default: the formulation's)")
    ap.add_argument("--lambda-d-future", type=float, default=None,
                    help="weight of the future accelerations only (default: lambda_d)")
    ap.add_argument("--compare-lambda-d", type=float, default=None,
                    help="after the main table, run the cases again with this lambda_d (e.g. 55, the "
                         "smallest value found to converge >= 99 %% of steps) and print a second table")
    ap.add_argument("--first-order-policy", choices=FIRST_ORDER_POLICIES, default=None,
                    help="a first-order stationary step that is not a verified local min-max: 'fallback' "
                         "(the daemon's) or 'apply' (the paper's); default: the formulation's")
    ap.add_argument("--restart-rule", choices=RESTART_RULES, default=None,
                    help="'daemon' or 'paper' (see planner.params.SolverOptions); default: the formulation's")
    ap.add_argument("--inner-maxima", choices=INNER_MAXIMA, default=INNER_MAXIMA[0],
                    help="'single' (default): one local saddle point; 'multi': the aircraft minimise the "
                         "worst of the target's local maxima found, a step CONVERGED when certified "
                         "(adds the cert%% and cpu95 columns; docs/SOLVER.md, 'Certified steps')")
    ap.add_argument("--mhe-residual-weights", choices=MHE_RESIDUAL_WEIGHTS, default=None,
                    help="weights of eq. (10)'s measurement residuals: 'paper' (the plain norm, Table 1) or "
                         "'noise' (each aircraft's heading and roll residual whitened by its noise, as the "
                         "daemon does; see TrackingParams.mhe_residual_weights); default: the formulation's")
    ap.add_argument("--aircraft", type=int, default=2, metavar="N",
                    help="number of aircraft (default: 2, the paper's; altitudes 40, 45, 50, ... m)")
    ap.add_argument("--seed", type=int, default=0, help="seed of a single run (ignored with --seeds)")
    ap.add_argument("--seeds", default=None,
                    help="N (seeds 0..N-1) or a comma-separated list: run every case once per seed (truth "
                         "simulation and restarts) and pool the statistics; prints the per-seed conv%% range")
    ap.add_argument("--baked", action="store_true",
                    help="values as constants of the generated code (one build per value set), not runtime "
                         "parameters: to compare the cost of runtime parameters")
    args = ap.parse_args(argv)
    use_single_thread_blas()
    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        ap.error(f"unknown cases {unknown}; choose from {list(CASES)}")
    if args.aircraft < 1:
        ap.error("--aircraft must be >= 1")
    paper = args.formulation == "paper"
    weights = args.mhe_residual_weights or ("paper" if paper else DAEMON_MHE_RESIDUAL_WEIGHTS)
    params = TrackingParams.for_aircraft(args.aircraft, mhe_residual_weights=weights)
    if args.lambda_d is not None:
        params = replace(params, lambda_d=args.lambda_d)
    elif not paper:
        daemon_lambda_d = DAEMON_LAMBDA_D if args.aircraft > 1 else DAEMON_LAMBDA_D_ONE_AIRCRAFT
        params = replace(params, lambda_d=daemon_lambda_d)
    try:
        seeds = parse_seeds(args.seeds) if args.seeds is not None else [args.seed]
    except ValueError as exc:
        ap.error(f"--seeds: {exc}")
    options = SolverOptions(
        seed=seeds[0],
        first_order_policy=args.first_order_policy or ("apply" if paper else "fallback"),
        restart_rule=args.restart_rule or ("paper" if paper else "daemon"),
        inner_maxima=args.inner_maxima,
    )
    table2, source = _table2()
    print(f"paper's Table 2 from {source}")
    summary = _run_table(params, args.lambda_d_future, names, args.steps, seeds, options, table2,
                         args.formulation, args.baked)
    summary["paper_table2_source"] = source
    if args.compare_lambda_d is not None:
        print(f"\ncomparison: lambda_d = {args.compare_lambda_d}")
        summary["comparison"] = _run_table(replace(params, lambda_d=args.compare_lambda_d), None, names,
                                           args.steps, seeds, options, table2, args.formulation,
                                           args.baked)
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
