"""Team-size study, pure parts: t confidence intervals, the per-N summary, its tables, JSON and figure."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as st

from experiments.errors import ScenarioError
from experiments.executors import Progress, TaskResult, fused_term_mean
from experiments.scenarios import CaseSpec, RunOptions
from experiments.stats import mean_ci, percentile
from experiments.study import draw_teams_figure, plan_team_tasks, summarise_teams, teams_json, teams_markdown
from experiments.study_cli import parse_sizes
from experiments.teams import team_altitudes_m, with_team


def test_mean_ci_is_the_student_t_interval() -> None:
    x = [3.1, 2.4, 5.0, 4.2, 3.3]
    ci = mean_ci(x)
    lo, hi = st.t.interval(0.95, len(x) - 1, loc=np.mean(x), scale=st.sem(x))
    assert ci.mean == pytest.approx(np.mean(x), rel=1e-12)
    assert (ci.low, ci.high) == (pytest.approx(lo, rel=1e-12), pytest.approx(hi, rel=1e-12))
    # two seeds: t_{0.975,1} = 12.706
    assert mean_ci([1.0, 3.0]).half_width == pytest.approx(12.7062047 * math.sqrt(2.0) / math.sqrt(2.0))
    assert math.isnan(mean_ci([2.0]).half_width)
    nan = mean_ci([1.0, math.nan, 3.0])
    assert (nan.n, nan.n_missing, nan.mean) == (2, 1, 2.0)
    assert nan.as_dict()["per_seed"] == [1.0, None, 3.0]
    assert mean_ci([2.0, 4.0]).format(1) == "3.0 ± 12.7"
    with pytest.raises(ValueError, match="confidence"):
        mean_ci([1.0], confidence=1.0)
    assert percentile([1.0, 2.0, 3.0, 4.0, math.nan], 50.0) == 2.5


def test_teams_are_spread_and_sized() -> None:
    assert team_altitudes_m(1) == (40.0,)
    assert team_altitudes_m(4) == (40.0, 45.0, 50.0, 55.0)
    with pytest.raises(ScenarioError):
        team_altitudes_m(5)
    opts = with_team(RunOptions(), 3)
    assert (opts.n_aircraft, opts.altitudes_m) == (3, (40.0, 45.0, 50.0))
    assert parse_sizes("1-4") == (1, 2, 3, 4)
    assert parse_sizes("4,1") == (1, 4)
    with pytest.raises(ScenarioError):
        parse_sizes("0-2")
    tasks = plan_team_tasks((1, 2), [CaseSpec("log", 0.0)], (5,), RunOptions())
    assert [t.key for t in tasks] == ["runs/n1/minmax/log-0-seed5", "runs/n2/minmax/log-0-seed5"]
    assert len({t.key for t in tasks}) == len(tasks)


def test_fused_term_is_the_scalar_fused_covariance() -> None:
    r = np.array([[30.0, 40.0], [50.0, 50.0]])
    expected = np.mean([1 / (1 / 900 + 1 / 1600), 1 / (2 / 2500)])
    assert fused_term_mean(r) == pytest.approx(expected, rel=1e-12)


def _result(n: int, case: str, seed: int, g: float, error: str | None = None) -> TaskResult:
    ok = error is None
    return TaskResult(
        key=f"runs/n{n}/minmax/{case}-seed{seed}", case=CaseSpec(*_case(case)), seed=seed, n_aircraft=n,
        planner="minmax", host="h", folder=f"/x/n{n}/{case}-seed{seed}", error=error,
        tracking={"avg_g_m2": g, "avg_min_r_m": 50.0 / n, "avg_est_err_m": 4.0, "pearson_rho": math.nan,
                  "max_r_m": 100.0} if ok else None,
        compute={"converge_pct": 100.0, "mean_ms": 5.0 * n} if ok else None,
        notes={"avg_fused_term_m2": g / 2} if ok else {},
        solve_times_s=tuple(0.001 * n * (1 + i) for i in range(20)) if ok else (),
    )


def _case(name: str) -> tuple[str, float]:
    scenario, _, wind = name.rpartition("-")
    return scenario, float(wind)


def test_summary_by_size_case_and_marginal() -> None:
    cases = [CaseSpec("const_vel", 0.0), CaseSpec("log", 6.0)]
    seeds = (1, 2, 3)
    results = [
        _result(n, c.name, s, g=100.0 / n + 10.0 * s + (5.0 if c.scenario == "log" else 0.0))
        for n in (1, 2) for c in cases for s in seeds
    ]
    results[-1] = _result(2, "log-6", 3, 0.0, error="gcs exited with status 3")
    summary = summarise_teams(results, (1, 2), cases, seeds)
    g1 = summary.by_size["avg_g_m2"][1]
    # per seed: mean over the two cases = 100 + 10 s + 2.5
    assert g1.values == pytest.approx((112.5, 122.5, 132.5))
    assert g1.mean == pytest.approx(122.5)
    assert g1.half_width == pytest.approx(st.t.ppf(0.975, 2) * 10.0 / math.sqrt(3))
    g2 = summary.by_size["avg_g_m2"][2]
    assert g2.n == 2
    assert g2.n_missing == 1
    diff = summary.marginal["avg_g_m2"][2]
    assert diff.mean == pytest.approx(-50.0)
    assert diff.n == 2
    assert summary.by_case["avg_g_m2"][1]["log-6"].mean == pytest.approx(125.0)
    pooled = summary.solve_pooled[1]
    assert pooled["mean_ms"] == pytest.approx(10.5)
    assert pooled["steps"] == 6 * 20
    assert pooled["p95_ms"] == pytest.approx(np.percentile(np.arange(1, 21), 95))
    assert summary.failures == ("FAILED minmax N=2 log-6 seed 3: gcs exited with status 3 "
                                "(logs: h:/x/n2/log-6-seed3)",)
    md = teams_markdown(summary, {"seeds": "1-3"})
    assert "| avg g(x) | m² | 122.5 ± 24.8 | " in md
    assert "| avg g(x) | m² | -50.0 ± 0.0 |" in md
    assert "gcs exited with status 3" in md
    data = json.loads(json.dumps(teams_json(summary), allow_nan=False))
    assert data["by_size"]["avg_g_m2"]["1"]["per_seed"] == [112.5, 122.5, 132.5]
    assert data["by_size"]["pearson_rho"]["1"]["mean"] is None
    assert len(data["runs"]) == 12
    assert data["runs"][-1]["error"] == "gcs exited with status 3"


@pytest.mark.slow  # matplotlib: ~6 s on the shared machine
def test_figure_is_written(tmp_path: Path) -> None:
    cases = [CaseSpec("const_vel", 0.0)]
    results = [_result(n, "const_vel-0", s, 10.0 * n + s) for n in (1, 2, 3) for s in (1, 2)]
    path = draw_teams_figure(summarise_teams(results, (1, 2, 3), cases, (1, 2)), tmp_path / "t.png")
    assert path.stat().st_size > 10_000


def test_progress_counts_and_eta() -> None:
    p = Progress(total=10, slots=3, started_at=100.0)
    assert p.line(now=100.0) == "0/10 done, 3 running, 0 failed, ETA ?"
    p.done, p.failed = 3, 1
    assert p.eta_s(now=140.0) == pytest.approx(60.0)  # 10 s per finished run, 6 to go
    assert p.line(now=140.0) == "3/10 done, 3 running, 1 failed, ETA 1m00s"
    p.done = 9
    assert p.running == 0
