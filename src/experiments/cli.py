"""``experiments``: reproduce the paper's section 0.4, run the demo, or analyse existing logs.

    experiments reproduce [--cases all] [--seeds 1] [--planner minmax|standoff|both] [--out DIR] ...
    experiments demo [--out DIR] [--web HOST:PORT]
    experiments analyse --truth-log T --run-log R [--figures DIR]
    experiments view RUN_DIR [--web HOST:PORT] [--no-truth]
    experiments study teams [--sizes 1-4] [--seeds 1-10] [--executor local|dask --scheduler URL] ...

Options are parsed here only; the rest of the package receives frozen objects.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import secrets
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.errors import ExperimentError, ScenarioError
from experiments.figures import draw_case_figures
from experiments.logs import read_run_log, read_truth_log
from experiments.metrics import SteadyWindow, align, case_metrics
from experiments.paper import load_paper_tables
from experiments.report import CaseSummary, report_json, report_markdown, summarise, summary_table
from experiments.reproduce import plan_runs, run_experiments
from experiments.scenarios import AIRFRAMES, AUTOPILOTS, CaseSpec, RunOptions, parse_case_selection
from experiments.sitl import SITL_ROLL_LIMITS, sitl_max_roll_deg
from experiments.study_cli import add_study_parser, run_study
from experiments.teams import TEAM_SIZES, with_team
from gcs.config import PlannerConfig
from planner.blas import use_single_thread_blas
from planner.params import FIRST_ORDER_POLICIES, MHE_RESIDUAL_WEIGHTS, RESTART_RULES

__all__ = ["main", "parse_seeds"]

DEMO_CASE = CaseSpec("const_vel", 6.0)  # the case of the paper's Figures 1-3


def parse_seeds(text: str) -> tuple[int, ...]:
    """``1``, ``1,2,5`` or ``1-10`` (inclusive)."""
    seeds: list[int] = []
    try:
        for part in (p.strip() for p in text.split(",") if p.strip()):
            if "-" in part[1:]:
                lo, hi = part.split("-", 1)
                a, b = int(lo), int(hi)
                if b < a or b - a > 10_000:
                    raise ScenarioError(f"bad seed range {part!r}")
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
    except ValueError as exc:
        raise ScenarioError(f"bad --seeds {text!r}: {exc}") from exc
    if not seeds:
        raise ScenarioError("no seeds given")
    return tuple(dict.fromkeys(seeds))


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _rtf(text: str) -> float | None:
    """A real-time factor: a finite number > 0, or 'max' (None: as fast as possible)."""
    return None if text.lower() == "max" else _positive(text)


def _common(p: argparse.ArgumentParser, out_default: str) -> None:
    p.add_argument("--out", type=Path, default=Path(out_default), help="output folder (default: %(default)s)")
    p.add_argument("--airframe", choices=AIRFRAMES, default="6dof", help="emulated airframe (default: 6dof)")
    p.add_argument("--warmup-s", type=float, default=30.0, help="warm-up, stationary target [s] (paper: 30)")
    p.add_argument("--duration", "--steady-s", dest="steady_s", type=float, default=300.0,
                   help="steady-state duration measured [s] (paper: 300)")
    p.add_argument("--target-log", type=Path, default=None,
                   help="CSV or GPX drive to replay in the log scenario (default: the emulator's shipped "
                        "casual_drive.csv, a seeded casual-driver log)")
    p.add_argument("--case-timeout", type=float, default=900.0, help="wall-clock bound of one run [s]")
    p.add_argument("--no-lockstep", action="store_true", help="run the emulator in real time instead")
    p.add_argument("--rtf", type=_rtf, default=RunOptions().real_time_factor, metavar="X|max",
                   help="cap on simulated seconds per wall second; lockstep also waits for the daemon "
                        "at every tick, warm-up included (default: max, as fast as the daemon answers)")
    p.add_argument("--lambda-d", type=_positive, default=None, metavar="W",
                   help="min-max target-acceleration weight lambda_d of eq. (10) (default: the daemon's, "
                        f"{PlannerConfig().lambda_d:g}; the paper's Table 1 uses 10)")
    p.add_argument("--mhe-residual-weights", choices=MHE_RESIDUAL_WEIGHTS, default=None,
                   help="weights of eq. (10)'s measurement residuals (default: the daemon's, "
                        f"{PlannerConfig().mhe_residual_weights}; 'paper' is the plain norm of eq. (10), "
                        "so --lambda-d 10 --mhe-residual-weights paper flies the paper's formulation)")
    p.add_argument("--first-order-policy", choices=FIRST_ORDER_POLICIES, default=None,
                   help="a step that is first-order stationary but not a verified local min-max: "
                        "'fallback' (the daemon's default: fly the previous plan's next input) or 'apply' "
                        "(stop each attempt there and fly it, the paper's convergence read as first-order)")
    p.add_argument("--restart-rule", choices=RESTART_RULES, default=None,
                   help="'daemon' (default: capped attempts, cold and boundary starts, 0.5 s) or 'paper' "
                        "(140 iterations for every attempt, up to 4 random restarts, T_s of wall time)")
    p.add_argument("--autopilot", choices=AUTOPILOTS, default="emulator",
                   help="who flies: the bundled emulator, or two ArduPilot ArduPlane SITL aircraft "
                        "(docs/SITL.md; default: %(default)s)")
    p.add_argument("--sitl-binary", type=Path, default=None,
                   help="the arduplane SITL binary for --autopilot arduplane-sitl (default: $ARDUPLANE_SITL)")
    p.add_argument("--sitl-speedup", type=_positive, default=RunOptions().sitl_speedup,
                   help="SITL's --speedup (default: %(default)s)")
    p.add_argument("--sitl-roll-limit", choices=SITL_ROLL_LIMITS, default=RunOptions().sitl_roll_limit,
                   help="the SITL runs' roll bound: where SITL's airframe turns as fast as the paper's "
                        "aircraft (40.4 deg), or Table 1's 35 deg (docs/SITL.md; default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", type=Path, default=None, metavar="PATH",
                   help="also write the results as JSON here")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="experiments", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="run the paper's cases and write tables and figures")
    _common(rep, "results")
    rep.add_argument("--cases", default="all",
                     help="all | const_vel,evasive,log | items like const_vel-3,log-6 (default: all)")
    rep.add_argument("--seeds", default="1", help="Monte Carlo seeds: 1 | 1,2,3 | 1-10 (default: 1)")
    rep.add_argument("--planner", choices=("minmax", "standoff", "both"), default="both",
                     help="planner(s) to run (default: both, so the report compares them)")
    rep.add_argument("--jobs", type=int, default=2, help="runs at the same time (default: 2)")
    rep.add_argument("--aircraft", type=int, choices=TEAM_SIZES, default=2,
                     help="team size N: sysids 1..N at 40, 45, 50, 55 m, spread on the warm-up circle "
                          "(docs/TEAMS.md; default: 2, the paper's)")
    rep.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    demo = sub.add_parser("demo", help="two aircraft track a target for 5 simulated minutes")
    _common(demo, "demo-output")
    demo.add_argument("--planner", choices=("minmax", "standoff"), default="minmax")
    demo.add_argument("--seed", type=int, default=1)
    demo.add_argument("--web", metavar="HOST:PORT", default=None,
                      help="serve the operator's live view of the demo's daemon here (docs/WEB.md)")
    view = sub.add_parser("view", help="the operator's view of a run folder, with the emulator's truth")
    view.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run folder (run.jsonl, truth.jsonl)")
    view.add_argument("--web", metavar="HOST:PORT", default="127.0.0.1:8080",
                      help="where to serve it (default: %(default)s)")
    view.add_argument("--no-truth", action="store_true", help="leave the truth out")
    add_study_parser(sub, _common)
    ana = sub.add_parser("analyse", help="metrics (and figures) from an existing truth log and run log")
    ana.add_argument("--truth-log", type=Path, required=True)
    ana.add_argument("--run-log", type=Path, required=True)
    ana.add_argument("--warmup-s", type=float, default=30.0)
    ana.add_argument("--duration", "--steady-s", dest="steady_s", type=float, default=300.0)
    ana.add_argument("--figures", type=Path, default=None, help="draw the figures into this folder")
    ana.add_argument("--max-origin-offset", type=float, default=1.0,
                     help="accept origins this far apart [m] (converted through geodetic coordinates)")
    return parser


def _options(args: argparse.Namespace, seeds: tuple[int, ...], jobs: int, planner: str) -> RunOptions:
    return RunOptions(
        warmup_s=args.warmup_s, steady_s=args.steady_s, airframe=args.airframe, planner=planner,
        seeds=seeds, target_log=args.target_log, lockstep=not args.no_lockstep,
        case_timeout_s=args.case_timeout, jobs=jobs, lambda_d=args.lambda_d,
        mhe_residual_weights=args.mhe_residual_weights,
        first_order_policy=args.first_order_policy, restart_rule=args.restart_rule,
        autopilot=args.autopilot, sitl_binary=args.sitl_binary, sitl_speedup=args.sitl_speedup,
        sitl_roll_limit=args.sitl_roll_limit,
        # without lockstep nothing waits for the daemon: run the world in real time, as in the paper
        real_time_factor=1.0 if args.no_lockstep else args.rtf,
    )


def _header(options: RunOptions, wall_s: float, planners: Sequence[str], n_runs: int) -> dict[str, str]:
    drive = str(options.target_log) if options.target_log else (
        "autopilot_sim/target/data/casual_drive.csv (seeded casual-driver log shipped with the emulator; "
        "the paper's Camp Roberts log is not public)")
    return {
        "protocol": f"{options.warmup_s:g} s warm-up (stationary target, discarded), then "
                    f"{options.steady_s:g} s steady state; metrics at the 1 s control ticks",
        "airframe": options.airframe if options.autopilot == "emulator" else
                    f"ArduPlane SITL (ArduPilot's plane model), --speedup {options.sitl_speedup:g}, "
                    f"roll limit {sitl_max_roll_deg(options.sitl_roll_limit):.1f} deg "
                    f"({options.sitl_roll_limit})",
        "aircraft": f"{options.n_aircraft} (altitudes {', '.join(f'{h:g}' for h in options.altitudes_m)} m)",
        "lockstep": str(options.lockstep and options.autopilot == "emulator"),
        "planners": ", ".join(planners),
        "min-max lambda_d": (f"daemon default ({PlannerConfig().lambda_d:g})" if options.lambda_d is None
                             else f"{options.lambda_d:g}"),
        "min-max MHE residual weights": (f"daemon default ({PlannerConfig().mhe_residual_weights})"
                                         if options.mhe_residual_weights is None
                                         else options.mhe_residual_weights),
        "min-max first-order policy": (options.first_order_policy
                                       or f"daemon default ({PlannerConfig().first_order_policy})"),
        "min-max restart rule": options.restart_rule or f"daemon default ({PlannerConfig().restart_rule})",
        "seeds": ", ".join(map(str, options.seeds)),
        "multi-seed cells": "mean ± 95 % CI over the seeds (Student t); every seed's value in the JSON",
        "recorded drive": drive,
        "runs": str(n_runs),
        "wall time": f"{wall_s:.0f} s ({options.jobs} at a time)",
    }


def _write_reports(
    out: Path, summaries: list[CaseSummary], header: dict[str, str], json_path: Path | None
) -> Path:
    paper = load_paper_tables()
    out.mkdir(parents=True, exist_ok=True)
    md = out / "report.md"
    md.write_text(report_markdown(summaries, paper, header, figure_root=out), encoding="utf-8")
    data = report_json(summaries, paper, header)
    (out / "results.json").write_text(json.dumps(data, indent=1), encoding="utf-8")
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(data, indent=1), encoding="utf-8")
    return md


def _reproduce(args: argparse.Namespace) -> int:
    cases = parse_case_selection(args.cases)
    seeds = parse_seeds(args.seeds)
    planners = ("minmax", "standoff") if args.planner == "both" else (args.planner,)
    options = with_team(_options(args, seeds, args.jobs, planners[0]), args.aircraft)
    plans = plan_runs(cases, seeds, planners)
    print(f"experiments: {len(plans)} runs ({len(cases)} cases x {len(seeds)} seeds x "
          f"{len(planners)} planners), "
          f"{options.sim_duration_s:g} simulated s each, {options.jobs} at a time; output in {args.out}",
          file=sys.stderr)
    outcomes, wall = run_experiments(plans, options, args.out, show_progress=not args.quiet,
                                     figures=not args.no_figures)
    summaries = summarise(outcomes)
    md = _write_reports(args.out, summaries, _header(options, wall, planners, len(plans)), args.json)
    failed = sum(o.error is not None for o in outcomes)
    print(md.read_text(encoding="utf-8"))
    print(f"\nwall time: {wall:.1f} s for {len(plans)} runs; report: {md}; "
          f"JSON: {args.json or args.out / 'results.json'}; {failed} failed", file=sys.stderr)
    return 1 if failed else 0


def _web_address(text: str) -> tuple[str, int]:
    from gcs.cli import parse_web_address
    from gcs.errors import ConfigError

    try:
        return parse_web_address(text)
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None


def _demo(args: argparse.Namespace) -> int:
    options = _options(args, (args.seed,), 1, args.planner)
    if args.web:
        host, port = _web_address(args.web)
        token = secrets.token_urlsafe(18)
        web_args = ("--web", f"{host}:{port}", "--web-token", token)
        options = dataclasses.replace(options, daemon_extra_args=(*options.daemon_extra_args, *web_args))
        print(f"demo: the live view is at http://{host}:{port}/#token={token} while the demo runs",
              file=sys.stderr)
    plans = plan_runs([DEMO_CASE], (args.seed,), (args.planner,))
    print(f"demo: 2 aircraft ({options.airframe}), the case of the paper's Figures 1-3: {DEMO_CASE.title}; "
          f"{options.warmup_s:g} s warm-up + {options.steady_s:g} s, lockstep over loopback UDP",
          file=sys.stderr)
    outcomes, wall = run_experiments(plans, options, args.out, show_progress=not args.quiet)
    summaries = summarise(outcomes)
    md = _write_reports(args.out, summaries, _header(options, wall, (args.planner,), 1), args.json)
    o = outcomes[0]
    print(summary_table(summaries[0], load_paper_tables()))
    if o.error:
        print(f"\ndemo failed: {o.error}\nlogs: {o.folder}", file=sys.stderr)
        return 1
    engaged_at = o.notes.get("engaged_at_s", float("nan"))
    print(f"\nsimulated {options.sim_duration_s:g} s in {wall:.1f} s wall "
          f"({options.sim_duration_s / wall:.1f}x real time); "
          f"the daemon took control at t = {engaged_at:.0f} s")
    print("figures:\n" + "\n".join(f"  {f}" for f in o.figures))
    print(f"report: {md}\nlogs: {o.folder}")
    return 0


def _analyse(args: argparse.Namespace) -> int:
    truth = read_truth_log(args.truth_log)
    run = read_run_log(args.run_log)
    aligned = align(truth, run, SteadyWindow(args.warmup_s, args.steady_s), args.max_origin_offset)
    tracking, compute = case_metrics(aligned)
    out: dict[str, Any] = {"tracking": tracking.as_dict(), "compute": compute.as_dict(),
                           "origin_offset_m": aligned.origin_offset_m}
    if args.figures is not None:
        out["figures"] = [str(p) for p in draw_case_figures(aligned, args.run_log.stem, args.figures)]
    print(json.dumps(out, indent=1))
    return 0


def _view(args: argparse.Namespace) -> int:
    from experiments.view import view_run_folder
    from gcs.errors import ConfigError

    host, port = _web_address(args.web)
    try:
        return view_run_folder(args.run_dir, host, port, with_truth=not args.no_truth)
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None


def _terminate(signum: int, frame: object) -> None:
    # SIGTERM ends a run like Ctrl-C: the cancellation stops every child process on its way out
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    use_single_thread_blas()  # the metrics here, and the daemon and emulator it starts
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        if args.command == "reproduce":
            return _reproduce(args)
        if args.command == "demo":
            return _demo(args)
        if args.command == "view":
            return _view(args)
        if args.command == "study":
            return run_study(args, _options, parse_seeds)
        return _analyse(args)
    except ExperimentError as exc:
        print(f"experiments: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("experiments: interrupted; child processes were stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
