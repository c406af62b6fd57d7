"""Running many cases (Monte Carlo over seeds, both planners) and turning their logs into outcomes.

``run_experiments`` is the shell: it runs (planner, case, seed) triples ``jobs`` at a time, each in
its own folder with its own ports, shows one tqdm bar of simulated seconds, then analyses every run
(:func:`analyse_run`, pure apart from reading the logs and writing figures). A failing run becomes an
outcome with its error; the others go on. Ctrl-C cancels every run, and their processes are stopped.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from experiments.commands import CasePaths, daemon_config, to_toml
from experiments.errors import ExperimentError
from experiments.figures import draw_case_figures
from experiments.logs import read_run_log, read_truth_log
from experiments.metrics import SteadyWindow, align, case_metrics
from experiments.prebuild import warm_planner_cache
from experiments.report import CaseOutcome
from experiments.runner import Programs, RunRecord, describe_failure, run_case
from experiments.scenarios import CaseSpec, RunOptions

__all__ = ["RunPlan", "analyse_run", "run_experiments"]


@dataclass(frozen=True, slots=True)
class RunPlan:
    """One run to do."""

    case: CaseSpec
    seed: int
    planner: str

    def folder(self, out_dir: Path) -> Path:
        return out_dir / "runs" / self.planner / f"{self.case.name}-seed{self.seed}"

    @property
    def label(self) -> str:
        return f"{self.planner} {self.case.name} seed {self.seed}"


#: how far apart the daemon's and the payload's origins may be on SITL (the aircraft's homes) [m]
SITL_MAX_ORIGIN_OFFSET_M = 1000.0


def plan_runs(cases: Sequence[CaseSpec], seeds: Sequence[int], planners: Sequence[str]) -> list[RunPlan]:
    return [RunPlan(c, s, p) for p in planners for c in cases for s in seeds]


def analyse_run(
    record: RunRecord, options: RunOptions, figures_dir: Path | None, draw: bool = True
) -> CaseOutcome:
    """Metrics (and, if ``draw``, figures) of a finished run."""
    truth = read_truth_log(record.paths.truth_log)
    run = read_run_log(record.paths.run_log)
    window = SteadyWindow(options.warmup_s + record.window_offset_s, options.steady_s)
    # SITL aircraft have homes of their own (the launcher spreads them), and the daemon takes its
    # origin from the HOME_POSITION it gets first: the truth is carried into that frame exactly
    # (pymap3d), so the tolerance is the team's spread, not the emulator's single world origin
    max_offset_m = SITL_MAX_ORIGIN_OFFSET_M if options.autopilot == "arduplane-sitl" else 1.0
    aligned = align(truth, run, window, max_offset_m)
    tracking, compute = case_metrics(aligned)
    figures: tuple[Path, ...] = ()
    if draw and figures_dir is not None:
        title = f"{record.case.title} ({record.planner}, seed {record.seed})"
        figures = draw_case_figures(aligned, title, figures_dir)
    wind_err = np.linalg.norm(aligned.tick_wind_estimate_en_mps - aligned.wind_true_en_mps, axis=1)
    wind_err = wind_err[np.isfinite(wind_err)]
    engaged = run.ticks.engaged[window.contains(run.ticks.t_s)]
    commanded = run.ticks.t_s[run.ticks.engaged]
    notes = {
        "origin_offset_m": aligned.origin_offset_m,
        "ticks_in_window": float(aligned.tick_t_s.size),
        "engaged_pct": 100.0 * float(engaged.mean()) if engaged.size else math.nan,
        "engaged_at_s": float(commanded[0]) if commanded.size else math.nan,
        "avg_wind_error_mps": float(wind_err.mean()) if wind_err.size else math.nan,
        "sim_over_wall": record.sim_time_s / record.wall_time_s if record.wall_time_s > 0 else math.nan,
        "wall_time_s": record.wall_time_s,
    }
    return CaseOutcome(
        case=record.case, planner=record.planner, seed=record.seed, folder=record.paths.folder,
        tracking=tracking, compute=compute, wall_time_s=record.wall_time_s, figures=figures, notes=notes,
    )


async def _run_all(
    plans: Sequence[RunPlan],
    options: RunOptions,
    out_dir: Path,
    programs: Programs,
    show_progress: bool,
) -> list[RunRecord | BaseException]:
    semaphore = asyncio.Semaphore(options.jobs)
    progress = dict.fromkeys(range(len(plans)), 0.0)
    bar = tqdm(
        total=round(len(plans) * options.sim_duration_s), unit="sim-s", desc="simulating", file=sys.stderr,
        disable=not show_progress, dynamic_ncols=True, smoothing=0.1,
    )
    done = running = failed = 0

    def counts() -> str:  # the bar itself shows the ETA (from the simulated seconds' rate)
        return f"{done - failed}/{len(plans)} done, {running} running, {failed} failed"

    def update(i: int, t: float) -> None:
        progress[i] = min(t, options.sim_duration_s)
        bar.n = round(sum(progress.values()))
        bar.refresh()

    async def one(i: int, plan: RunPlan) -> RunRecord | BaseException:
        nonlocal done, running, failed
        async with semaphore:
            running += 1
            bar.set_postfix_str(counts())
            try:
                record = await run_case(
                    plan.case, plan.seed, options.with_planner(plan.planner), plan.folder(out_dir), programs,
                    lambda t: update(i, t),
                )
            except ExperimentError as exc:
                failed += 1
                bar.write(f"FAILED {plan.label}: {describe_failure(exc)} (logs: {plan.folder(out_dir)})")
                return exc
            finally:
                done += 1
                running -= 1
                bar.set_postfix_str(counts())
            update(i, options.sim_duration_s)
            return record

    try:
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(one(i, p), name=f"run {p.label}") for i, p in enumerate(plans)]
    finally:
        bar.close()
    return [t.result() for t in tasks]


def _warm_caches(plans: Sequence[RunPlan], options: RunOptions, out_dir: Path, verbose: bool) -> None:
    """Compile each planner once in this process so every daemon finds it in the cache."""
    for planner in dict.fromkeys(p.planner for p in plans):
        if planner != "minmax":
            continue  # nothing to compile
        plan = next(p for p in plans if p.planner == planner)
        paths = CasePaths(out_dir / "prebuild")
        paths.folder.mkdir(parents=True, exist_ok=True)
        config = daemon_config(plan.case, options.with_planner(planner), plan.seed, paths, 14550)
        if options.autopilot == "arduplane-sitl":
            from experiments.sitl_runner import sitl_daemon_config

            config = sitl_daemon_config(plan.case, options.with_planner(planner), plan.seed, paths, 14550)
        paths.daemon_config.write_text(to_toml(config), encoding="utf-8")
        if verbose:
            print(f"preparing the {planner} planner (compiled once, cached)...", file=sys.stderr, flush=True)
        try:
            seconds = warm_planner_cache(paths.daemon_config)
        except Exception as exc:  # a cold cache only costs time: say so and go on
            print(f"note: could not prebuild the planner ({exc!r}); daemons will compile it",
                  file=sys.stderr)
            continue
        if verbose:
            print(f"  ready in {seconds:.1f} s", file=sys.stderr)


def run_experiments(
    plans: Sequence[RunPlan],
    options: RunOptions,
    out_dir: Path,
    programs: Programs | None = None,
    show_progress: bool = True,
    figures: bool = True,
    warm_cache: bool = True,
) -> tuple[list[CaseOutcome], float]:
    """Run and analyse every plan; returns the outcomes (in plan order) and the wall time [s]."""
    start = time.monotonic()
    if warm_cache:
        _warm_caches(plans, options, out_dir, show_progress)
    results = asyncio.run(_run_all(plans, options, out_dir, programs or Programs.installed(), show_progress))
    outcomes: list[CaseOutcome] = []
    first_seed: set[tuple[str, str]] = set()
    for plan, result in zip(plans, results, strict=True):
        if isinstance(result, BaseException):
            outcomes.append(CaseOutcome(plan.case, plan.planner, plan.seed, plan.folder(out_dir),
                                        error=describe_failure(result)))
            continue
        key = (plan.planner, plan.case.name)
        draw = figures and key not in first_seed
        first_seed.add(key)
        fig_dir = out_dir / "figures" / plan.planner / plan.case.name
        try:
            outcomes.append(analyse_run(result, options, fig_dir, draw))
        except (ExperimentError, ValueError) as exc:
            outcomes.append(CaseOutcome(plan.case, plan.planner, plan.seed, plan.folder(out_dir),
                                        error=f"analysis: {describe_failure(exc)}",
                                        wall_time_s=result.wall_time_s))
    return outcomes, time.monotonic() - start
