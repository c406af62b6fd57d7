"""Tables of the paper beside ours, as Markdown and JSON (pure: outcomes in, text/dicts out).

For each planner and each scenario, Tables 3-5 (rows = statistics, columns = wind speeds, each with the
paper's value and ours); Table 2 (compute); and, when both planners ran, a min-max-vs-standoff table
saying which one is better per statistic (lower is better for every row: cost, spread, distances,
errors, and rho, where more negative means stronger distance coordination).
With several seeds, ours is "mean ± 95 % CI" over the seeds (Student t, :mod:`experiments.stats`);
the JSON also has the std and every seed's value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments.metrics import ComputeMetrics, Spread, TrackingMetrics, summarise_seeds
from experiments.paper import COMPUTE_COLUMNS, SCENARIOS, TRACKING_ROWS, WIND_SPEEDS_MPS, PaperTables
from experiments.scenarios import SCENARIO_TITLES, CaseSpec

__all__ = ["CaseOutcome", "CaseSummary", "report_json", "report_markdown", "summarise", "summary_table"]

ROW_LABELS: dict[str, tuple[str, str, int]] = {
    "avg_g_m2": ("avg g(x)", "m²", 1),
    "var_g_m4": ("var g(x)", "m⁴", 0),
    "avg_min_r_m": ("avg min{r1, r2}", "m", 2),
    "max_r_m": ("max{r1, r2}", "m", 1),
    "avg_est_err_m": ("avg ‖p_g − p̂_g‖", "m", 2),
    "avg_noise_m": ("avg ‖n_g‖", "m", 2),
    "pearson_rho": ("ρ(r1, r2)", "–", 3),
}
COMPUTE_LABELS: dict[str, tuple[str, int]] = {
    "min_ms": ("min [ms]", 0),
    "mean_ms": ("mean [ms]", 0),
    "std_ms": ("std [ms]", 0),
    "converge_pct": ("% converge", 0),
    "first_order_pct": ("% first-order", 0),
}


EVASIVE_STANDOFF_NOTE = (
    "Note: the evasive target applies the planner's worst-case acceleration d*; the standoff baseline "
    "computes none, so with it the 'evasive' target is not driven at all (it stays where the warm-up "
    "left it). These rows are therefore not comparable with the min-max ones."
)


@dataclass(frozen=True, slots=True)
class CaseOutcome:
    """One run's result (or its failure)."""

    case: CaseSpec
    planner: str
    seed: int
    folder: Path
    tracking: TrackingMetrics | None = None
    compute: ComputeMetrics | None = None
    error: str | None = None
    wall_time_s: float = math.nan
    figures: tuple[Path, ...] = ()
    notes: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class CaseSummary:
    """Outcomes of one (planner, case) over its seeds."""

    case: CaseSpec
    planner: str
    outcomes: tuple[CaseOutcome, ...]
    tracking: dict[str, Spread]
    compute: dict[str, Spread]

    @property
    def ok(self) -> tuple[CaseOutcome, ...]:
        return tuple(o for o in self.outcomes if o.error is None and o.tracking is not None)

    @property
    def errors(self) -> tuple[str, ...]:
        return tuple(f"seed {o.seed}: {o.error}" for o in self.outcomes if o.error is not None)


def summarise(outcomes: Sequence[CaseOutcome]) -> list[CaseSummary]:
    """Group outcomes by (planner, case), in first-seen order, with mean and spread over seeds."""
    groups: dict[tuple[str, str], list[CaseOutcome]] = {}
    for o in outcomes:
        groups.setdefault((o.planner, o.case.name), []).append(o)
    out: list[CaseSummary] = []
    for group in groups.values():
        ok = [o for o in group if o.error is None and o.tracking is not None]
        tracking = summarise_seeds([o.tracking.as_dict() for o in ok if o.tracking]) if ok else {}
        computes = [o.compute.as_dict() for o in ok if o.compute is not None]
        compute = summarise_seeds(computes) if computes else {}
        out.append(CaseSummary(group[0].case, group[0].planner, tuple(group), tracking, compute))
    return out


def _fmt(value: float | None, digits: int) -> str:
    if value is None or not math.isfinite(value):
        return "–"
    return f"{value:,.{digits}f}".replace(",", " ") if abs(value) >= 1e4 else f"{value:.{digits}f}"


def _fmt_spread(s: Spread | None, digits: int) -> str:
    if s is None or s.n == 0:
        return "failed"
    if s.n >= 2 and math.isfinite(s.ci95):
        return f"{_fmt(s.mean, digits)} ± {_fmt(s.ci95, digits)}"
    return _fmt(s.mean, digits)


def _find(summaries: Sequence[CaseSummary], planner: str, scenario: str, wind: float) -> CaseSummary | None:
    for s in summaries:
        if s.planner == planner and s.case.scenario == scenario and math.isclose(s.case.wind_speed_mps, wind):
            return s
    return None


def _winds(summaries: Sequence[CaseSummary], scenario: str) -> list[float]:
    winds = sorted({s.case.wind_speed_mps for s in summaries if s.case.scenario == scenario})
    return winds


def _tracking_table(
    summaries: Sequence[CaseSummary], paper: PaperTables, planner: str, scenario: str
) -> list[str]:
    winds = _winds([s for s in summaries if s.planner == planner], scenario)
    if not winds:
        return []
    head = "| Statistic | Units | " + " | ".join(f"{w:g} m/s paper | {w:g} m/s ours" for w in winds) + " |"
    sep = "|---|---|" + "---:|---:|" * len(winds)
    lines = [head, sep]
    for row in TRACKING_ROWS:
        label, units, digits = ROW_LABELS[row]
        cells = []
        for w in winds:
            s = _find(summaries, planner, scenario, w)
            cells.append(_fmt(paper.tracking_value(scenario, w, row), digits))
            cells.append(_fmt_spread(s.tracking.get(row) if s else None, digits))
        lines.append(f"| {label} | {units} | " + " | ".join(cells) + " |")
    return lines


def _compute_table(summaries: Sequence[CaseSummary], paper: PaperTables, planner: str) -> list[str]:
    mine = [s for s in summaries if s.planner == planner]
    if not mine:
        return []
    # the paper's "% converge" beside both of our criteria: first-order stationary, verified min-max
    extra = {"converge_pct": " first-order | ours verified"}
    head = "| Case | " + " | ".join(
        f"{COMPUTE_LABELS[c][0]} paper | ours" + extra.get(c, "") for c in COMPUTE_COLUMNS) + " |"
    lines = [head, "|---|" + "---:|---:|" * len(COMPUTE_COLUMNS) + "---:|"]
    for s in mine:
        cells = []
        for c in COMPUTE_COLUMNS:
            digits = COMPUTE_LABELS[c][1]
            cells.append(_fmt(paper.compute_value(s.case.scenario, s.case.wind_speed_mps, c), digits))
            if c == "converge_pct":
                cells.append(_fmt_spread(s.compute.get("first_order_pct"), digits))
            cells.append(_fmt_spread(s.compute.get(c), digits))
        lines.append(f"| {s.case.name} | " + " | ".join(cells) + " |")
    return lines


def _comparison_table(summaries: Sequence[CaseSummary]) -> list[str]:
    pairs: list[tuple[CaseSpec, CaseSummary, CaseSummary]] = []
    for c in (s.case for s in summaries if s.planner == "minmax"):
        a = _find(summaries, "minmax", c.scenario, c.wind_speed_mps)
        b = _find(summaries, "standoff", c.scenario, c.wind_speed_mps)
        if a is not None and b is not None:
            pairs.append((c, a, b))
    if not pairs:
        return []
    head = "| Case | " + " | ".join(ROW_LABELS[r][0] for r in TRACKING_ROWS) + " |"
    lines = [head, "|---|" + "---:|" * len(TRACKING_ROWS)]
    wins = {r: 0 for r in TRACKING_ROWS}
    for case, a, b in pairs:
        cells = []
        for r in TRACKING_ROWS:
            digits = ROW_LABELS[r][2]
            va, vb = a.tracking.get(r), b.tracking.get(r)
            ma = va.mean if va else math.nan
            mb = vb.mean if vb else math.nan
            if math.isfinite(ma) and math.isfinite(mb) and ma < mb:
                wins[r] += 1
                cells.append(f"**{_fmt(ma, digits)}** / {_fmt(mb, digits)}")
            elif math.isfinite(ma) and math.isfinite(mb) and mb < ma:
                cells.append(f"{_fmt(ma, digits)} / **{_fmt(mb, digits)}**")
            else:
                cells.append(f"{_fmt(ma, digits)} / {_fmt(mb, digits)}")
        lines.append(f"| {case.name} | " + " | ".join(cells) + " |")
    tally = " | ".join(f"{wins[r]}/{len(pairs)}" for r in TRACKING_ROWS)
    lines.append(f"| min-max better in | {tally} |")
    return lines


def summary_table(summary: CaseSummary, paper: PaperTables) -> str:
    """A short paper-vs-ours table of one case (the demo's closing table)."""
    c = summary.case
    lines = [f"{c.title}, planner {summary.planner}", "", "| Statistic | Units | paper | ours |",
             "|---|---|---:|---:|"]
    for row in TRACKING_ROWS:
        label, units, digits = ROW_LABELS[row]
        theirs = _fmt(paper.tracking_value(c.scenario, c.wind_speed_mps, row), digits)
        lines.append(f"| {label} | {units} | {theirs} | {_fmt_spread(summary.tracking.get(row), digits)} |")
    for col in ("mean_ms", "converge_pct"):
        label, digits = COMPUTE_LABELS[col]
        theirs = _fmt(paper.compute_value(c.scenario, c.wind_speed_mps, col), digits)
        lines.append(f"| solve time {label} | | {theirs} | {_fmt_spread(summary.compute.get(col), digits)} |")
    return "\n".join(lines)


def report_markdown(
    summaries: Sequence[CaseSummary],
    paper: PaperTables,
    header: Mapping[str, str] | None = None,
    figure_root: Path | None = None,
) -> str:
    """The whole report: header facts, Tables 3-5 and 2 per planner, the comparison, failures, figures."""
    out: list[str] = ["# Reproduction of section 0.4 (Tables 2-5)", ""]
    for key, value in (header or {}).items():
        out.append(f"- **{key}**: {value}")
    if header:
        out.append("")
    planners = list(dict.fromkeys(s.planner for s in summaries))
    for planner in planners:
        label = "min-max MPC/MHE (the paper's planner)" if planner == "minmax" else "standoff baseline"
        out += [f"## Planner: {label}", ""]
        for scenario in SCENARIOS:
            table = _tracking_table(summaries, paper, planner, scenario)
            if table:
                out += [f"### {SCENARIO_TITLES[scenario]}", "", *table, ""]
                if scenario == "evasive" and planner == "standoff":
                    out += [EVASIVE_STANDOFF_NOTE, ""]
        table = _compute_table(summaries, paper, planner)
        if table:
            out += ["### Computation (Table 2)", "",
                    "Paper: C on a 2.3 GHz Core i7. Ours: solve time per step as logged by the daemon "
                    "(Python + CasADi, on a shared 2-core machine); times over the steps whose own solve "
                    "was flown. % converge: first-order = KKT residuals within tolerance whatever the "
                    "curvature, verified = a verified local min-max (no inertia correction left); both "
                    "within T_s.", "", *table, ""]
    comparison = _comparison_table(summaries)
    if comparison:
        out += ["## Min-max versus standoff (ours; minmax / standoff, the lower in bold)", "",
                "Lower is better in every column (for ρ, more negative = stronger distance coordination). "
                "Evasive rows are not like for like (see the note under the standoff Table 4).",
                "", *comparison, ""]
    runs = [o for s in summaries for o in s.outcomes if o.error is None and o.notes]
    if runs:
        out += ["## Runs", "",
                "Engaged at: first tick the daemon commanded both aircraft (must precede the window). "
                "Engaged %: share of the window's ticks with commands.", "",
                "| Run | wall [s] | sim/wall | engaged at [s] | engaged % | ticks | avg wind error [m/s] |",
                "|---|---:|---:|---:|---:|---:|---:|"]
        for o in runs:
            n = o.notes
            out.append(
                f"| {o.planner} {o.case.name} seed {o.seed} | {_fmt(n.get('wall_time_s'), 0)} | "
                f"{_fmt(n.get('sim_over_wall'), 1)} | {_fmt(n.get('engaged_at_s'), 0)} | "
                f"{_fmt(n.get('engaged_pct'), 0)} | {_fmt(n.get('ticks_in_window'), 0)} | "
                f"{_fmt(n.get('avg_wind_error_mps'), 2)} |"
            )
        out.append("")
    failures = [(s, e) for s in summaries for e in s.errors]
    if failures:
        out += ["## Failed runs", ""]
        out += [f"- {s.planner} {s.case.name}: {e}" for s, e in failures]
        out.append("")
    figures = [(s, o.figures) for s in summaries for o in s.outcomes[:1] if o.figures]
    if figures:
        out += ["## Figures", ""]
        for s, figs in figures:
            rel = [str(f.relative_to(figure_root)) if figure_root else str(f) for f in figs]
            out.append(f"- {s.planner} {s.case.name}: " + ", ".join(f"[{Path(r).stem}]({r})" for r in rel))
        out.append("")
    return "\n".join(out)


def _spread_json(s: Spread | None) -> dict[str, Any]:
    if s is None:
        return {"mean": None, "std": None, "ci95_half_width": None, "n": 0}
    return {"mean": _num(s.mean), "std": _num(s.std), "ci95_half_width": _num(s.ci95), "n": s.n}


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def report_json(
    summaries: Sequence[CaseSummary], paper: PaperTables, header: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The report as a JSON-ready dict (NaN written as null)."""
    cases = []
    for s in summaries:
        c = s.case
        cases.append({
            "case": c.name,
            "scenario": c.scenario,
            "wind_speed_mps": c.wind_speed_mps,
            "wind_en_mps": list(c.wind_en_mps),
            "planner": s.planner,
            "tracking": {
                r: {"paper": _num(paper.tracking_value(c.scenario, c.wind_speed_mps, r)),
                    **_spread_json(s.tracking.get(r))}
                for r in TRACKING_ROWS
            },
            "compute": {
                k: {"paper": _num(paper.compute_value(c.scenario, c.wind_speed_mps, k))
                    if k in COMPUTE_COLUMNS else None, **_spread_json(s.compute.get(k))}
                for k in (*COMPUTE_COLUMNS, "first_order_pct", "planned_steps", "converged_steps",
                          "first_order_steps")
            },
            "runs": [
                {"seed": o.seed, "folder": str(o.folder), "error": o.error,
                 "wall_time_s": _num(o.wall_time_s),
                 "tracking": {k: _num(v) for k, v in o.tracking.as_dict().items()} if o.tracking else None,
                 "compute": {k: _num(v) for k, v in o.compute.as_dict().items()} if o.compute else None,
                 "figures": [str(f) for f in o.figures],
                 "notes": {k: _num(v) for k, v in o.notes.items()}}
                for o in s.outcomes
            ],
        })
    return {"meta": dict(header or {}), "paper_wind_speeds_mps": list(WIND_SPEEDS_MPS), "cases": cases}
