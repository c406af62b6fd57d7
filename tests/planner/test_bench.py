"""Smoke test of ``planner-bench`` itself: a short run of one case writes a JSON with its fields."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_planner_bench_short_run_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, "-m", "planner.bench", "--steps", "36", "--cases", "cv-3", "--seeds", "2",
         "--json", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "cv-3" in proc.stdout
    data = json.loads(out.read_text())
    # by default the bench measures what the daemon flies, and says so
    assert "formulation 'daemon', what the daemon flies" in proc.stdout
    assert data["formulation"] == "daemon"
    assert data["lambda_d"] == 55.0
    assert data["mhe_residual_weights"] == "noise"
    assert (data["first_order_policy"], data["restart_rule"]) == ("fallback", "daemon")
    assert data["n_aircraft"] == 2
    assert data["lambda_d_future"] == 55.0
    assert data["steps"] == 36
    assert data["seeds"] == [0, 1]
    assert len(data["load_average_start"]) == 3
    (res,) = data["results"]
    assert res["case"] == "cv-3"
    assert res["steps"] == 12  # 2 seeds x 6 steps after the 30 warm-up steps
    assert res["seeds"] == 2
    assert len(res["converged_pct_per_seed"]) == 2
    assert res["converged_pct_seed_min"] <= res["converged_pct"] <= res["converged_pct_seed_max"]
    for key in ("min_ms", "mean_ms", "std_ms", "p95_ms", "max_ms", "mean_iterations", "p95_iterations",
                "first_attempt_pct", "converged_pct", "mean_attempts", "over_budget_steps", "max_cpu_ms",
                "cpu_ms_per_iteration"):
        assert math.isfinite(res[key]), key
    assert 0.0 <= res["converged_pct"] <= 100.0
    # both criteria: a verified local min-max is also first-order stationary
    assert res["verified_pct"] == res["converged_pct"] <= res["first_order_pct"] <= 100.0
    assert res["min_ms"] <= res["mean_ms"] <= res["max_ms"]
    assert sum(res["statuses"].values()) == 12


def _record(times: list[float], iters: list[int], conv: list[bool]) -> dict[str, list[object]]:
    n = len(times)
    return {"time_ms": list(times), "cpu_ms": [0.5 * t for t in times], "iterations": list(iters),
            "attempts": [1] * n, "first": list(conv), "converged": list(conv),
            "status": ["converged" if c else "max_iterations" for c in conv], "est_err_m": [1.0] * n,
            "noise_m": [2.0] * n, "wind_err_mps": [0.1] * n}


def test_summarize_pools_all_steps_of_all_seeds() -> None:
    from planner.bench import summarize

    a = _record([1.0, 2.0, 3.0], [10, 20, 30], [True, True, False])
    b = _record([10.0], [40], [True])
    s = summarize("cv-0", [a, b], time_budget_s=0.0025)
    assert s["steps"] == 4
    assert s["seeds"] == 2
    # pooled over the 4 steps (16 / 4), not the mean of the per-seed means ((2 + 10) / 2 = 6)
    assert s["mean_ms"] == pytest.approx(4.0)
    assert s["min_ms"] == 1.0
    assert s["max_ms"] == 10.0
    assert s["std_ms"] == pytest.approx(math.sqrt((9 + 4 + 1 + 36) / 4))
    assert s["mean_iterations"] == pytest.approx(25.0)
    assert s["mean_iterations_converged"] == pytest.approx((10 + 20 + 40) / 3)
    assert s["cpu_ms_per_iteration"] == pytest.approx(8.0 / 100)
    assert s["converged_pct"] == pytest.approx(75.0)
    assert s["converged_pct_per_seed"] == pytest.approx([200.0 / 3, 100.0])
    assert s["converged_pct_seed_min"] == pytest.approx(200.0 / 3)
    assert s["converged_pct_seed_max"] == pytest.approx(100.0)
    assert s["over_budget_steps"] == 2  # 3 ms and 10 ms exceed 2.5 ms
    assert s["statuses"] == {"converged": 3, "max_iterations": 1}
    # p95 by linear interpolation between the two largest of 1, 2, 3, 10: 3 + 0.85 * 7
    assert s["p95_ms"] == pytest.approx(3.0 + 0.85 * 7.0)


def test_summarize_single_seed_matches_its_own_figures() -> None:
    from planner.bench import summarize

    s = summarize("cv-0", [_record([4.0, 6.0], [5, 7], [True, False])], time_budget_s=1.0)
    assert s["seeds"] == 1
    assert s["mean_ms"] == pytest.approx(5.0)
    assert s["converged_pct"] == s["converged_pct_seed_min"] == s["converged_pct_seed_max"] == 50.0


def test_parse_seeds() -> None:
    from planner.bench import parse_seeds

    assert parse_seeds("3") == [0, 1, 2]
    assert parse_seeds("4,7") == [4, 7]
    assert parse_seeds("5,") == [5]
    for bad, why in (("0", ">= 1"), ("", "no seeds"), ("1,1", "distinct"), ("-1,2", "distinct"),
                     ("x", "invalid literal")):
        with pytest.raises(ValueError, match=why):
            parse_seeds(bad)


@pytest.mark.slow
def test_formulation_paper_measures_table_1_with_the_papers_rules(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from planner.bench import main

    out = tmp_path / "bench.json"
    # 9 steps: the estimation window fills and one step is solved; none is counted (30 warm-up steps)
    assert main(["--formulation", "paper", "--steps", "9", "--cases", "cv-0", "--json", str(out)]) == 0
    assert "formulation 'paper', Table 1's formulation with the paper's rules" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert (data["lambda_d"], data["mhe_residual_weights"]) == (10.0, "paper")
    assert (data["first_order_policy"], data["restart_rule"]) == ("apply", "paper")
    assert (data["max_iterations"], data["max_attempts"]) == (140, 5)
