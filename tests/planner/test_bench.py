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
        [sys.executable, "-m", "planner.bench", "--steps", "36", "--cases", "cv-3", "--json", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "cv-3" in proc.stdout
    data = json.loads(out.read_text())
    assert data["lambda_d"] == 10.0
    assert data["lambda_d_future"] == 10.0
    assert data["steps"] == 36
    assert len(data["load_average_start"]) == 3
    (res,) = data["results"]
    assert res["case"] == "cv-3"
    assert res["steps"] == 6  # after the 30 warm-up steps
    for key in ("min_ms", "mean_ms", "std_ms", "p95_ms", "max_ms", "mean_iterations", "p95_iterations",
                "first_attempt_pct", "converged_pct", "mean_attempts", "over_budget_steps", "max_cpu_ms",
                "cpu_ms_per_iteration"):
        assert math.isfinite(res[key]), key
    assert 0.0 <= res["converged_pct"] <= 100.0
    assert res["min_ms"] <= res["mean_ms"] <= res["max_ms"]
    assert sum(res["statuses"].values()) == 6
