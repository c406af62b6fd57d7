"""The ``experiments study`` command line (parsed here, run by :mod:`experiments.study`).

    experiments study teams [--sizes 1-4] [--cases all] [--seeds 1-10] [--executor local|dask]
                            [--scheduler tcp://HOST:8786] [--jobs 2] [--out DIR] ...
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments.errors import ScenarioError
from experiments.executors import EXECUTORS, Progress, TaskResult, make_executor
from experiments.scenarios import RunOptions, parse_case_selection
from experiments.study import run_teams_study, tqdm_progress, warm_team_caches, write_teams_outputs
from experiments.teams import TEAM_SIZES, team_altitudes_m

__all__ = ["add_study_parser", "run_study"]

OptionsFactory = Callable[[argparse.Namespace, tuple[int, ...], int, str], RunOptions]


def parse_sizes(text: str) -> tuple[int, ...]:
    """``1-4`` or ``1,2,4``: team sizes among TEAM_SIZES, ascending."""
    sizes: set[int] = set()
    try:
        for part in (p.strip() for p in text.split(",") if p.strip()):
            lo, sep, hi = part.partition("-")
            sizes.update(range(int(lo), int(hi) + 1) if sep else (int(lo),))
    except ValueError as exc:
        raise ScenarioError(f"bad --sizes {text!r}: {exc}") from exc
    if not sizes or not sizes <= set(TEAM_SIZES):
        raise ScenarioError(f"--sizes must be among {TEAM_SIZES}, got {text!r}")
    return tuple(sorted(sizes))


def add_study_parser(sub: Any, common: Callable[[argparse.ArgumentParser, str], None]) -> None:
    study = sub.add_parser("study", help="multi-run studies (mean ± 95 %% CI over seeds)")
    kinds = study.add_subparsers(dest="study", required=True)
    teams = kinds.add_parser("teams", help="teams of 1-4 aircraft over the cases and seeds (docs/TEAMS.md)")
    common(teams, "results-teams")
    teams.add_argument("--sizes", default="1-4", help="team sizes N: 1-4 | 1,2,4 (default: 1-4)")
    teams.add_argument("--cases", default="all", help="as for reproduce (default: all nine)")
    teams.add_argument("--seeds", default="1-10", help="Monte Carlo seeds (default: 1-10)")
    teams.add_argument("--planner", choices=("minmax", "standoff"), default="minmax")
    teams.add_argument("--executor", choices=EXECUTORS, default="local",
                       help="local process pool (default) or a Dask cluster (--scheduler)")
    teams.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                       help="the Dask scheduler's address (with --executor dask)")
    teams.add_argument("--worker-root", default=None, metavar="DIR",
                       help="run folders on the Dask workers (default: their temp dir); the logs come "
                            "back into --out either way")
    teams.add_argument("--jobs", type=int, default=2, help="local runs at the same time (default: 2)")
    teams.add_argument("--no-figures", action="store_true", help="skip teams.png")
    teams.add_argument("--resume", action="store_true",
                       help="reuse the runs of --out that finished with the same case, seed and options "
                            "(result.json in each run folder); run only the others")


def run_study(args: argparse.Namespace, make_options: OptionsFactory,
              parse_seeds: Callable[[str], tuple[int, ...]]) -> int:
    sizes = parse_sizes(args.sizes)
    cases = parse_case_selection(args.cases)
    seeds = parse_seeds(args.seeds)
    options = make_options(args, seeds, args.jobs, args.planner)
    out: Path = args.out
    executor = make_executor(args.executor, args.jobs, out, args.scheduler, args.worker_root)
    n_runs = len(sizes) * len(cases) * len(seeds)
    print(f"experiments study teams: {n_runs} runs (N = {', '.join(map(str, sizes))} x {len(cases)} cases "
          f"x {len(seeds)} seeds), {options.sim_duration_s:g} simulated s each, on {args.executor} "
          f"({executor.slots} at a time); output in {out}", file=sys.stderr)
    show = tqdm_progress(n_runs, executor.slots, not args.quiet)
    ran = 0

    def on_result(result: TaskResult, progress: Progress) -> None:
        nonlocal ran
        ran += 1
        show(result, progress)

    try:
        summary, results, wall = run_teams_study(
            executor, sizes, cases, seeds, options, out, on_result=on_result,
            warm=_Warm(sizes, options, cases[0], out), resume=args.resume,
        )
    finally:
        executor.close()
    header = {
        "protocol": f"{options.warmup_s:g} s warm-up, then {options.steady_s:g} s steady state; lockstep "
                    f"{options.lockstep}; airframe {options.airframe}; planner {options.planner}",
        "teams": "; ".join(f"N = {n}: {'sysid 1' if n == 1 else f'sysids 1-{n}'} at "
                           f"{', '.join(f'{h:g}' for h in team_altitudes_m(n))} m" for n in sizes),
        "seeds": ", ".join(map(str, seeds)),
        "executor": f"{args.executor} ({executor.slots} slots)",
        "wall time": f"{wall:.0f} s for {ran} runs" + (f" ({n_runs - ran} reused from earlier, --resume)"
                                                         if ran < n_runs else ""),
    }
    paths = write_teams_outputs(summary, out, header, figure=not args.no_figures)
    if args.json is not None:  # --json PATH: the same JSON also there
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_bytes(paths["json"].read_bytes())
        paths["json copy"] = args.json
    print(paths["markdown"].read_text(encoding="utf-8"))
    failed = sum(not r.ok for r in results)
    print(f"\nwall time {wall:.0f} s; {failed} of {n_runs} runs failed; "
          + "; ".join(f"{k}: {v}" for k, v in paths.items()), file=sys.stderr)
    return 1 if failed else 0


class _Warm:
    """Picklable warm-up (it runs on every Dask worker): compile each team size's planners."""

    def __init__(self, sizes: tuple[int, ...], options: RunOptions, case: Any, out: Path) -> None:
        self.sizes, self.options, self.case = sizes, options, case
        self.root = str(out / "prebuild")

    def __call__(self) -> float:
        import tempfile

        root = Path(self.root)
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError:  # a remote worker without the client's folder
            root = Path(tempfile.gettempdir()) / "coop-uav-prebuild"
        try:
            return warm_team_caches(self.sizes, self.options, self.case, root)
        except Exception as exc:  # a cold cache only costs time: the daemons compile
            print(f"note: could not prebuild the planners ({exc!r})", file=sys.stderr)
            return 0.0
