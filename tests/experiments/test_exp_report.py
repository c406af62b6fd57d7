"""Report tables, figures and the CLI end to end with the stand-in programs."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from experiments import cli
from experiments.metrics import ComputeMetrics, TrackingMetrics
from experiments.paper import load_paper_tables
from experiments.report import CaseOutcome, report_json, report_markdown, summarise
from experiments.reproduce import plan_runs, run_experiments
from experiments.runner import Programs
from experiments.scenarios import CaseSpec, RunOptions, parse_case_selection

FAKE = str(Path(__file__).with_name("exp_fake_programs.py"))
PROGRAMS = Programs(emulator=(sys.executable, FAKE, "emulator"), daemon=(sys.executable, FAKE, "daemon"))


def _tm(g: float, rho: float) -> TrackingMetrics:
    return TrackingMetrics(g, 10.0, 50.0, 100.0, 5.0, 4.0, rho)


def _cm() -> ComputeMetrics:
    return ComputeMetrics(30.0, 40.0, 5.0, 95.0, 300, 285, first_order_pct=98.0, first_order_steps=294)


def test_case_selection() -> None:
    assert len(parse_case_selection("all")) == 9
    assert [c.name for c in parse_case_selection("evasive-3,log")] == ["evasive-3", "log-0", "log-3", "log-6"]
    half = 6 / math.sqrt(2)
    assert parse_case_selection("log-6")[0].wind_en_mps == pytest.approx((half, -half))
    assert CaseSpec("const_vel", 3.0).wind_ned_mps == (0.0, 3.0, 0.0)
    with pytest.raises(ValueError, match="unknown case"):
        parse_case_selection("fast-3")


def test_seed_parsing() -> None:
    assert cli.parse_seeds("1-3,7") == (1, 2, 3, 7)
    with pytest.raises(ValueError, match="seed"):
        cli.parse_seeds("a")


def test_markdown_puts_the_paper_beside_ours_and_compares_planners(tmp_path: Path) -> None:
    case = CaseSpec("const_vel", 6.0)
    outcomes = [
        CaseOutcome(case, "minmax", 1, tmp_path, _tm(120.0, -0.5), _cm()),
        CaseOutcome(case, "minmax", 2, tmp_path, _tm(140.0, -0.3), _cm()),
        CaseOutcome(case, "standoff", 1, tmp_path, _tm(200.0, 0.1), _cm()),
        CaseOutcome(CaseSpec("evasive", 0.0), "minmax", 1, tmp_path, error="gcs exited with status 3"),
    ]
    summaries = summarise(outcomes)
    paper = load_paper_tables()
    md = report_markdown(summaries, paper, {"seeds": "1, 2"})
    # mean ± 95 % CI over the 2 seeds: t_{0.975, 1} s / sqrt(2) = 12.706 x 14.142 / 1.414 = 127.1
    assert "| avg g(x) | m² | 130.7 | 130.0 ± 127.1 |" in md  # paper 130.7 for const_vel 6 m/s
    assert "| ρ(r1, r2) | – | -0.430 | -0.400 ± 1.271 |" in md
    assert "**130.0** / 200.0" in md  # min-max has the lower cost
    assert "gcs exited with status 3" in md
    # Table 2: the paper's "% converge" beside both of our criteria (first-order, verified)
    assert "| % converge paper | ours first-order | ours verified |" in md
    assert "| 95 | 98 ± 0 | 95 ± 0 |" in md
    data = report_json(summaries, paper)
    assert data["cases"][0]["compute"]["first_order_pct"]["mean"] == 98.0
    row = data["cases"][0]["tracking"]["avg_g_m2"]
    assert row == {"paper": 130.7, "mean": 130.0, "std": pytest.approx(14.142, abs=1e-3),
                   "ci95_half_width": pytest.approx(127.062, abs=1e-3), "n": 2}
    json.dumps(data, allow_nan=False)  # strict JSON: NaN became null


@pytest.mark.slow
def test_reproduce_pipeline_with_stand_ins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FAKE_MODE", "ok")
    options = RunOptions(warmup_s=5.0, steady_s=20.0, margin_s=1.0, case_timeout_s=30.0, seeds=(1, 2))
    plans = plan_runs([CaseSpec("const_vel", 3.0)], (1, 2), ("minmax",))
    outcomes, wall = run_experiments(plans, options, tmp_path, PROGRAMS, show_progress=False)
    assert wall > 0
    assert [o.error for o in outcomes] == [None, None]
    first = outcomes[0]
    assert first.tracking is not None
    assert first.tracking.avg_est_err_m == pytest.approx(5.0, abs=1e-6)
    assert first.tracking.avg_noise_m == pytest.approx(2.0, abs=1e-6)
    assert first.tracking.avg_min_r_m <= 50.0 + 1e-6
    assert len(first.figures) == 3
    assert all(f.stat().st_size > 10_000 for f in first.figures)
    assert outcomes[1].figures == ()  # figures for the first seed only
    assert first.notes["avg_wind_error_mps"] > 0


def test_cli_analyse(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from exp_synthetic import Scene, write_logs

    truth, run = write_logs(Scene(target_en=lambda t: (t, 0.0), uav_en=[lambda t: (t + 30.0, 0.0),
                                                                         lambda t: (t, 60.0)],
                                  duration_s=20.0), tmp_path)
    rc = cli.main(["analyse", "--truth-log", str(truth), "--run-log", str(run), "--warmup-s", "2",
                   "--duration", "15", "--figures", str(tmp_path / "figs")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["tracking"]["avg_min_r_m"] == pytest.approx(50.0)
    assert out["tracking"]["max_r_m"] == pytest.approx(math.hypot(60.0, 45.0))
    assert len(out["figures"]) == 3


def test_cli_reports_errors_without_a_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["reproduce", "--cases", "nonsense"]) == 2
    assert "unknown case" in capsys.readouterr().err


def test_summary_table_of_one_case(tmp_path: Path) -> None:
    from experiments.report import summary_table

    case = CaseSpec("log", 3.0)
    (summary,) = summarise([CaseOutcome(case, "minmax", 1, tmp_path, _tm(150.0, -0.2), _cm())])
    text = summary_table(summary, load_paper_tables())
    assert "| avg g(x) | m² | 135.0 | 150.0 |" in text  # paper Table 5, 3 m/s
    assert "| solve time % converge | | 91 | 95 |" in text
