"""``experiments study teams``: how tracking improves with 1-4 aircraft (the paper's future work).

Runs every (team size N, case, seed) with the daemon and the emulator (one :class:`RunTask` each, on
the local process pool or a Dask cluster, :mod:`experiments.executors`), then summarises:

- per (N, seed): the mean over the cases of each statistic -> per N: mean ± 95 % CI over the seeds
  (Student t, :mod:`experiments.stats`); a seed with a failed case is left out of that N (counted);
- per (N, case): mean ± 95 % CI over the seeds;
- the marginal gain of each added aircraft: per seed, statistic(N) - statistic(N - 1) over the same
  cases and seed (paired), mean ± 95 % CI;
- the solver: mean and 95th percentile of the converged solve times per N (pooled over cases and
  seeds; also per seed with CIs).

Statistics: avg g (eq. 9 generalised, see docs/TEAMS.md: it adds beta2 r_j^2 per aircraft, so it is
not a quality measure across N by itself), the fused term (sum_j r_j^-2)^-1 (the team's scalar fused
covariance), avg min_j r_j, avg estimation error, converged %, rho (mean over pairs; N >= 2), max r.

Outputs in ``--out``: ``teams.md`` (tables), ``teams.json`` (every value, every seed), ``teams.png``.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments.commands import CasePaths, daemon_config, to_toml
from experiments.executors import (
    Executor,
    Progress,
    RunTask,
    TaskResult,
    result_from_json,
    result_to_json,
    task_fingerprint,
)
from experiments.runner import Programs
from experiments.scenarios import CaseSpec, RunOptions
from experiments.stats import MeanCI, mean_ci, percentile
from experiments.teams import with_team

__all__ = [
    "STUDY_STATISTICS",
    "TeamsSummary",
    "draw_teams_figure",
    "plan_team_tasks",
    "run_teams_study",
    "summarise_teams",
    "teams_json",
    "teams_markdown",
]

#: (key, label, unit, digits, source) of the statistics summarised per team size.
STUDY_STATISTICS: tuple[tuple[str, str, str, int, str], ...] = (
    ("avg_g_m2", "avg g(x)", "m²", 1, "tracking"),
    ("avg_fused_term_m2", "avg (Σ r_j⁻²)⁻¹", "m²", 0, "notes"),
    ("avg_min_r_m", "avg min_j r_j", "m", 2, "tracking"),
    ("avg_est_err_m", "avg ‖p_g − p̂_g‖", "m", 2, "tracking"),
    ("converge_pct", "% converged", "%", 1, "compute"),
    ("pearson_rho", "ρ (mean over pairs)", "–", 3, "tracking"),
    ("max_r_m", "max_j r_j", "m", 1, "tracking"),
    ("mean_ms", "mean solve", "ms", 1, "compute"),
)
#: The four panels of the figure's first row (the issue's statistics), then the solver's two.
FIGURE_STATISTICS = ("avg_g_m2", "avg_min_r_m", "avg_est_err_m", "converge_pct")


def plan_team_tasks(
    sizes: Sequence[int], cases: Sequence[CaseSpec], seeds: Sequence[int], options: RunOptions,
    programs: Programs | None = None,
) -> list[RunTask]:
    """One task per (N, case, seed), N-major; each in ``runs/n{N}/{planner}/{case}-seed{seed}``."""
    return [
        RunTask(f"runs/n{n}/{options.planner}/{c.name}-seed{s}", c, s, with_team(options, n), programs)
        for n in sizes for c in cases for s in seeds
    ]


def _value(result: TaskResult, key: str, source: str) -> float:
    table: Mapping[str, float] | None = {
        "tracking": result.tracking, "compute": result.compute, "notes": result.notes}[source]
    if table is None:
        return math.nan
    return float(table.get(key, math.nan))


@dataclass(frozen=True, slots=True)
class TeamsSummary:
    """Everything the tables, the JSON and the figure show (pure data)."""

    sizes: tuple[int, ...]
    cases: tuple[str, ...]
    seeds: tuple[int, ...]
    #: statistic -> N -> mean ± CI over seeds of the per-seed mean over cases
    by_size: dict[str, dict[int, MeanCI]]
    #: statistic -> N -> case -> mean ± CI over seeds
    by_case: dict[str, dict[int, dict[str, MeanCI]]]
    #: statistic -> N (>= 2nd size) -> paired difference to the previous size, mean ± CI over seeds
    marginal: dict[str, dict[int, MeanCI]]
    #: N -> pooled converged solve times: mean and p95 [ms], and the count
    solve_pooled: dict[int, dict[str, float]]
    #: N -> mean ± CI over seeds of each seed's p95 solve time [ms]
    solve_p95_by_seed: dict[int, MeanCI]
    failures: tuple[str, ...]
    runs: tuple[dict[str, Any], ...] = field(default=())


def summarise_teams(
    results: Iterable[TaskResult], sizes: Sequence[int], cases: Sequence[CaseSpec], seeds: Sequence[int]
) -> TeamsSummary:
    """The study's statistics from the task results (failed results are listed, never dropped)."""
    by_key: dict[tuple[int, str, int], TaskResult] = {}
    failures: list[str] = []
    runs: list[dict[str, Any]] = []
    for r in results:
        runs.append({"n_aircraft": r.n_aircraft, "case": r.case.name, "seed": r.seed, "ok": r.ok,
                     "error": r.error, "host": r.host, "folder": r.folder, "attempts": r.attempts,
                     "wall_time_s": _clean(r.wall_time_s), "tracking": _clean_map(r.tracking),
                     "compute": _clean_map(r.compute), "notes": _clean_map(r.notes)})
        if r.ok:
            by_key[(r.n_aircraft, r.case.name, r.seed)] = r
        else:
            failures.append(r.failure_line())
    names = [c.name for c in cases]
    by_size: dict[str, dict[int, MeanCI]] = {}
    by_case: dict[str, dict[int, dict[str, MeanCI]]] = {}
    marginal: dict[str, dict[int, MeanCI]] = {}
    for key, _label, _unit, _digits, source in STUDY_STATISTICS:
        per_seed: dict[int, list[float]] = {}
        by_size[key], by_case[key] = {}, {}
        for n in sizes:
            values = []
            for s in seeds:
                got = [by_key.get((n, c, s)) for c in names]
                if any(g is None for g in got):
                    values.append(math.nan)  # a failed case: this seed is left out of N
                    continue
                vals = [_value(g, key, source) for g in got if g is not None]
                values.append(math.fsum(vals) / len(vals) if all(math.isfinite(v) for v in vals)
                              else math.nan)
            per_seed[n] = values
            by_size[key][n] = mean_ci(values)
            by_case[key][n] = {
                c: mean_ci(_value(by_key[(n, c, s)], key, source) if (n, c, s) in by_key else math.nan
                           for s in seeds)
                for c in names
            }
        marginal[key] = {
            n: mean_ci(a - b for a, b in zip(per_seed[n], per_seed[prev], strict=True))
            for prev, n in itertools.pairwise(sizes)
        }
    solve_pooled: dict[int, dict[str, float]] = {}
    solve_p95: dict[int, MeanCI] = {}
    for n in sizes:
        pooled = [1000.0 * t for (m, _c, _s), r in by_key.items() if m == n for t in r.solve_times_s]
        solve_pooled[n] = {"mean_ms": math.fsum(pooled) / len(pooled) if pooled else math.nan,
                           "p95_ms": percentile(pooled, 95.0), "steps": float(len(pooled))}
        seed_p95 = []
        for s in seeds:
            times = [1000.0 * t for c in names if (n, c, s) in by_key
                     for t in by_key[(n, c, s)].solve_times_s]
            complete = all((n, c, s) in by_key for c in names)
            seed_p95.append(percentile(times, 95.0) if complete else math.nan)
        solve_p95[n] = mean_ci(seed_p95)
    return TeamsSummary(tuple(sizes), tuple(names), tuple(seeds), by_size, by_case, marginal,
                        solve_pooled, solve_p95, tuple(failures), tuple(runs))


def _clean(v: float) -> float | None:
    return v if isinstance(v, int | float) and math.isfinite(v) else None


def _clean_map(m: Mapping[str, float] | None) -> dict[str, float | None] | None:
    return None if m is None else {k: _clean(float(v)) for k, v in m.items()}


def teams_markdown(summary: TeamsSummary, header: Mapping[str, str] | None = None) -> str:
    """The study's tables (Markdown)."""
    out = ["# Teams of 1-4 aircraft: tracking against team size", ""]
    for k, v in (header or {}).items():
        out.append(f"- **{k}**: {v}")
    if header:
        out.append("")
    sizes = summary.sizes
    out += [f"Mean ± 95 % CI over {len(summary.seeds)} seeds (Student t) of the per-seed mean over "
            f"{len(summary.cases)} cases ({', '.join(summary.cases)}); per-seed values in teams.json.", ""]
    out.append("| statistic | unit | " + " | ".join(f"N = {n}" for n in sizes) + " |")
    out.append("|---|---|" + "---:|" * len(sizes))
    for key, label, unit, digits, _src in STUDY_STATISTICS:
        cells = [summary.by_size[key][n].format(digits) for n in sizes]
        out.append(f"| {label} | {unit} | " + " | ".join(cells) + " |")
    p95 = [summary.solve_p95_by_seed[n].format(1) for n in sizes]
    out.append("| p95 solve (per seed) | ms | " + " | ".join(p95) + " |")
    pooled = [f"{summary.solve_pooled[n]['mean_ms']:.1f} / {summary.solve_pooled[n]['p95_ms']:.1f}"
              for n in sizes]
    out.append("| solve mean / p95, pooled | ms | " + " | ".join(pooled) + " |")
    if len(sizes) >= 2:
        out += ["", "## Marginal effect of each added aircraft",
                "", "statistic(N) − statistic(N − 1), paired by seed over the same cases: mean ± 95 % CI "
                "(an interval that contains 0 is no measured change).", ""]
        steps = [f"{a} → {b}" for a, b in itertools.pairwise(sizes)]
        out.append("| statistic | unit | " + " | ".join(steps) + " |")
        out.append("|---|---|" + "---:|" * (len(sizes) - 1))
        for key, label, unit, digits, _src in STUDY_STATISTICS:
            cells = [summary.marginal[key][n].format(digits) for n in sizes[1:]]
            out.append(f"| {label} | {unit} | " + " | ".join(cells) + " |")
    out += ["", "## Per case", ""]
    for key, label, unit, digits, _src in STUDY_STATISTICS[:5]:
        out.append(f"**{label}** [{unit}]")
        out.append("")
        out.append("| case | " + " | ".join(f"N = {n}" for n in sizes) + " |")
        out.append("|---|" + "---:|" * len(sizes))
        for c in summary.cases:
            cells = [summary.by_case[key][n][c].format(digits) for n in sizes]
            out.append(f"| {c} | " + " | ".join(cells) + " |")
        out.append("")
    if summary.failures:
        out += ["## Failed runs", ""] + [f"- {f}" for f in summary.failures] + [""]
    return "\n".join(out)


def teams_json(summary: TeamsSummary, header: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Every number of the study, with each seed's value (strict JSON: NaN as null)."""
    return {
        "meta": dict(header or {}),
        "sizes": list(summary.sizes), "cases": list(summary.cases), "seeds": list(summary.seeds),
        "by_size": {k: {str(n): ci.as_dict() for n, ci in v.items()} for k, v in summary.by_size.items()},
        "by_case": {k: {str(n): {c: ci.as_dict() for c, ci in per.items()} for n, per in v.items()}
                    for k, v in summary.by_case.items()},
        "marginal": {k: {str(n): ci.as_dict() for n, ci in v.items()} for k, v in summary.marginal.items()},
        "solve_pooled_ms": {str(n): {k: _clean(x) for k, x in v.items()}
                            for n, v in summary.solve_pooled.items()},
        "solve_p95_by_seed_ms": {str(n): ci.as_dict() for n, ci in summary.solve_p95_by_seed.items()},
        "failures": list(summary.failures),
        "runs": list(summary.runs),
    }


def draw_teams_figure(summary: TeamsSummary, path: Path) -> Path:
    """Six panels against N: avg g, avg min r, estimation error, converged %, mean and p95 solve time,
    each with its 95 % CI over seeds as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {k: (label, unit) for k, label, unit, _d, _s in STUDY_STATISTICS}
    sizes = list(summary.sizes)
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), constrained_layout=True)
    panels: list[tuple[str, str, list[float], list[float]]] = []
    for key in FIGURE_STATISTICS:
        cis = [summary.by_size[key][n] for n in sizes]
        label, unit = labels[key]
        panels.append((f"{label} [{unit}]", key, [c.mean for c in cis], [_err(c) for c in cis]))
    mean = [summary.by_size["mean_ms"][n] for n in sizes]
    p95 = [summary.solve_p95_by_seed[n] for n in sizes]
    panels.append(("mean solve time [ms]", "mean_ms", [c.mean for c in mean], [_err(c) for c in mean]))
    panels.append(("p95 solve time [ms]", "p95", [c.mean for c in p95], [_err(c) for c in p95]))
    for ax, (title, _key, y, err) in zip(axes.ravel(), panels, strict=True):
        ax.errorbar(sizes, y, yerr=err, marker="o", capsize=4, lw=1.5)
        ax.set_title(title)
        ax.set_xticks(sizes)
        ax.set_xlabel("aircraft N")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Team size study: mean ± 95 % CI over {len(summary.seeds)} seeds, "
                 f"{len(summary.cases)} cases")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _err(c: MeanCI) -> float:
    return c.half_width if math.isfinite(c.half_width) else 0.0


def warm_team_caches(sizes: Sequence[int], options: RunOptions, case: CaseSpec, root: Path) -> float:
    """Compile the planners of every team size into this machine's cache; returns the wall time [s]."""
    from experiments.prebuild import warm_planner_cache

    start = time.monotonic()
    if options.planner != "minmax":
        return 0.0
    for n in sizes:
        paths = CasePaths(root / f"prebuild-n{n}")
        paths.folder.mkdir(parents=True, exist_ok=True)
        paths.daemon_config.write_text(to_toml(daemon_config(case, with_team(options, n), 1, paths, 14550)),
                                       encoding="utf-8")
        warm_planner_cache(paths.daemon_config)
    return time.monotonic() - start


def run_teams_study(
    executor: Executor,
    sizes: Sequence[int],
    cases: Sequence[CaseSpec],
    seeds: Sequence[int],
    options: RunOptions,
    out_dir: Path,
    programs: Programs | None = None,
    on_result: Callable[[TaskResult, Progress], None] | None = None,
    warm: Callable[[], object] | None = None,
    resume: bool = False,
) -> tuple[TeamsSummary, list[TaskResult], float]:
    """Run the study on ``executor``; returns its summary, every result (task order) and the wall time.

    Each successful run's result is stored as ``<out_dir>/<key>/result.json``; with ``resume``, a task
    whose stored result was run with the same case, seed and options (:func:`task_fingerprint`) is not
    run again (an interrupted or extended study only runs what is missing; failures are retried).
    """
    start = time.monotonic()
    tasks = plan_team_tasks(sizes, cases, seeds, options, programs)
    results: dict[str, TaskResult] = {}
    if resume:
        results = {t.key: r for t in tasks if (r := _stored_result(out_dir, t)) is not None}
    todo = [t for t in tasks if t.key not in results]
    if warm is not None and todo:
        executor.prepare(warm)
    progress = Progress(total=len(todo), slots=executor.slots)
    by_key = {t.key: t for t in todo}
    for result in executor.run(todo, progress) if todo else ():
        results[result.key] = result
        if result.ok:
            folder = out_dir / result.key
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "result.json").write_text(
                json.dumps(result_to_json(result, by_key[result.key]), allow_nan=False), encoding="utf-8")
        if on_result is not None:
            on_result(result, progress)
    ordered = [results[t.key] for t in tasks]
    summary = summarise_teams(ordered, sizes, cases, seeds)
    return summary, ordered, time.monotonic() - start


def _stored_result(out_dir: Path, task: RunTask) -> TaskResult | None:
    path = out_dir / task.key / "result.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if data.get("fingerprint") != task_fingerprint(task) or data.get("error") is not None:
        return None
    return result_from_json(data)


def write_teams_outputs(summary: TeamsSummary, out_dir: Path, header: Mapping[str, str],
                        figure: bool = True) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"markdown": out_dir / "teams.md", "json": out_dir / "teams.json"}
    paths["markdown"].write_text(teams_markdown(summary, header), encoding="utf-8")
    paths["json"].write_text(json.dumps(teams_json(summary, header), indent=1, allow_nan=False),
                             encoding="utf-8")
    if figure:
        paths["figure"] = draw_teams_figure(summary, out_dir / "teams.png")
    return paths


def tqdm_progress(total: int, slots: int, enabled: bool) -> Callable[[TaskResult, Progress], None]:
    """A progress display: a bar of runs with done / running / failed and the ETA, failures printed."""
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", desc="runs", file=sys.stderr, disable=not enabled,
               dynamic_ncols=True)
    bar.set_postfix_str(Progress(total=total, slots=slots).line())

    def update(result: TaskResult, progress: Progress) -> None:
        if bar.total != progress.total:  # runs reused by --resume are not run
            bar.total = progress.total
        bar.update(1)
        bar.set_postfix_str(progress.line())
        if not result.ok:
            bar.write(result.failure_line())
        if progress.finished >= progress.total:
            bar.close()

    return update
