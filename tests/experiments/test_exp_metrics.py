"""Metrics of the paper's Tables 2-5 against answers computed by hand or by an independent formula."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import numpy as np
import pytest
from exp_synthetic import Scene, moving_with, planner_stage_cost, radial_offsets, write_logs
from hypothesis import given, settings
from hypothesis import strategies as st

from experiments.errors import FrameMismatchError, InsufficientDataError
from experiments.logs import read_run_log, read_truth_log
from experiments.metrics import (
    ComputeMetrics,
    SteadyWindow,
    TrackingMetrics,
    align,
    case_metrics,
    compute_metrics,
    distances_3d,
    pearson,
    stage_cost,
    summarise_seeds,
)
from experiments.paper import COMPUTE_COLUMNS, TRACKING_ROWS, load_paper_tables


def _target_cv(t: float) -> tuple[float, float]:
    return (7.5 * t, 0.0)


def test_metric_names_are_the_papers_rows() -> None:
    assert tuple(TrackingMetrics.__dataclass_fields__) == TRACKING_ROWS
    assert tuple(ComputeMetrics.__dataclass_fields__)[:4] == COMPUTE_COLUMNS
    paper = load_paper_tables()
    assert paper.tracking_value("evasive", 6.0, "avg_g_m2") == pytest.approx(343.6)
    assert paper.compute_value("log", 3.0, "mean_ms") == pytest.approx(51.0)


def test_stage_cost_by_hand() -> None:
    # r1 = 50, r2 = 75: 0.04 * 2500 * 5625 / 8125 + 0.002 * 8125
    expected = 0.04 * 2500 * 5625 / 8125 + 0.002 * 8125
    assert float(stage_cost(np.array([50.0, 75.0]))) == pytest.approx(expected, rel=1e-12)
    second = planner_stage_cost(50.0, 75.0)
    assert float(stage_cost(np.array([50.0, 75.0]))) == pytest.approx(second, rel=1e-12)
    # N = 3: beta1 / sum r^-2 + beta2 sum r^2
    r = np.array([50.0, 60.0, 70.0])
    assert float(stage_cost(r)) == pytest.approx(0.04 / np.sum(r**-2.0) + 0.002 * np.sum(r**2), rel=1e-12)


def test_distances_3d_pythagoras() -> None:
    uav = np.array([[[3.0, 4.0, 12.0], [0.0, 0.0, 40.0]]])
    r = distances_3d(uav, np.array([[0.0, 0.0]]))
    np.testing.assert_allclose(r, [[13.0, 40.0]])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), min_size=3, max_size=50))
def test_pearson_matches_numpy(pairs: list[tuple[float, float]]) -> None:
    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    rho = pearson(a, b)
    if np.ptp(a) < 1e-6 or np.ptp(b) < 1e-6:
        return
    assert -1.0 - 1e-12 <= rho <= 1.0 + 1e-12
    assert rho == pytest.approx(float(np.corrcoef(a, b)[0, 1]), abs=1e-9)


def test_constant_geometry_case(tmp_path: Path) -> None:
    """UAVs at fixed offsets from a 7.5 m/s target: r1 = 50, r2 = 75 exactly, var g = 0."""
    scene = Scene(
        target_en=_target_cv,
        uav_en=[moving_with(_target_cv, lambda t: (30.0, 0.0)),
                moving_with(_target_cv, lambda t: (0.0, -60.0))],
        estimate_offset_en=lambda t: (3.0, 4.0) if t >= 10 else (300.0, 400.0),  # warm-up junk is cut
        fused_offset_en=lambda t: (0.0, 2.0),
        duration_s=45.0,
    )
    truth_path, run_path = write_logs(scene, tmp_path)
    case = align(read_truth_log(truth_path), read_run_log(run_path), SteadyWindow(10.0, 30.0))
    tracking, compute = case_metrics(case)
    assert case.grid_t_s.size == 30
    assert tracking.avg_min_r_m == pytest.approx(50.0, abs=1e-6)
    assert tracking.max_r_m == pytest.approx(75.0, abs=1e-6)
    assert tracking.avg_g_m2 == pytest.approx(planner_stage_cost(50.0, 75.0), rel=1e-9)
    assert tracking.var_g_m4 == pytest.approx(0.0, abs=1e-6)
    assert tracking.avg_est_err_m == pytest.approx(5.0, abs=1e-6)
    assert tracking.avg_noise_m == pytest.approx(2.0, abs=1e-6)
    assert math.isnan(tracking.pearson_rho)  # constant distances have no correlation
    assert compute.planned_steps == 30
    assert compute.converge_pct == pytest.approx(100.0)
    assert compute.mean_ms == pytest.approx(50.0)


def _anti_phase_scene(shift: tuple[float, float] = (0.0, 0.0)) -> Scene:
    c, b, period = 80.0, 20.0, 20.0

    def r1(t: float) -> float:
        return c + b * math.sin(2 * math.pi * t / period)

    def r2(t: float) -> float:
        return c - b * math.sin(2 * math.pi * t / period)

    return Scene(
        target_en=_target_cv,
        uav_en=[moving_with(_target_cv, radial_offsets(r1, 40.0, (0.6, 0.8))),
                moving_with(_target_cv, radial_offsets(r2, 45.0, (-1.0, 0.0)))],
        estimate_offset_en=lambda t: (math.cos(t), math.sin(t)),  # |error| = 1 always
        fused_offset_en=lambda t: (0.0, -3.0 if int(t) % 2 else 1.0),  # alternating 3, 1 -> mean 2
        duration_s=305.0,
        daemon_origin_shift_en_m=shift,
    )


@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.4, -0.3)])
def test_anti_phase_distances(tmp_path: Path, shift: tuple[float, float]) -> None:
    """r1 = c + b sin, r2 = c - b sin (c = 80, b = 20, period 20 s): rho = -1, closed-form min and max."""
    truth_path, run_path = write_logs(_anti_phase_scene(shift), tmp_path)
    case = align(read_truth_log(truth_path), read_run_log(run_path), SteadyWindow(0.0, 300.0))
    tracking, _ = case_metrics(case)
    # mean over one period's 20 samples of |sin(2 pi i / 20)| = 2 cot(pi / 20) / 20
    mean_abs_sin = 2.0 / math.tan(math.pi / 20.0) / 20.0
    assert tracking.avg_min_r_m == pytest.approx(80.0 - 20.0 * mean_abs_sin, abs=1e-6)
    assert tracking.max_r_m == pytest.approx(100.0, abs=1e-6)
    assert tracking.pearson_rho == pytest.approx(-1.0, abs=1e-9)
    sines = [20.0 * math.sin(math.pi * i / 10) for i in range(300)]
    g = [planner_stage_cost(80.0 + s, 80.0 - s) for s in sines]
    assert tracking.avg_g_m2 == pytest.approx(statistics.fmean(g), rel=1e-9)
    assert tracking.var_g_m4 == pytest.approx(statistics.variance(g), rel=1e-6)
    assert tracking.avg_est_err_m == pytest.approx(1.0, abs=1e-6)
    assert tracking.avg_noise_m == pytest.approx(2.0, abs=1e-6)
    assert case.origin_offset_m == pytest.approx(math.hypot(*shift), abs=1e-3)


def test_origins_too_far_apart_are_refused(tmp_path: Path) -> None:
    truth_path, run_path = write_logs(_anti_phase_scene((50.0, 0.0)), tmp_path)
    truth, run = read_truth_log(truth_path), read_run_log(run_path)
    with pytest.raises(FrameMismatchError):
        align(truth, run, SteadyWindow(0.0, 300.0))
    # allowed explicitly, the conversion keeps the metrics exact
    tracking, _ = case_metrics(align(truth, run, SteadyWindow(0.0, 300.0), max_origin_offset_m=100.0))
    assert tracking.avg_est_err_m == pytest.approx(1.0, abs=1e-4)
    assert tracking.max_r_m == pytest.approx(100.0, abs=1e-3)


def test_window_beyond_the_log_is_an_error(tmp_path: Path) -> None:
    scene = Scene(target_en=_target_cv, uav_en=[lambda t: (0.0, 0.0)] * 2)
    truth_path, run_path = write_logs(scene, tmp_path)
    with pytest.raises(InsufficientDataError):
        align(read_truth_log(truth_path), read_run_log(run_path), SteadyWindow(30.0, 300.0))


def test_compute_metrics_by_hand() -> None:
    status = ["warming_up", "converged", "converged", "fallback", "converged", "converged"]
    times = [0.0, 0.030, 0.050, 0.9, 0.070, 1.2]  # the last converged too late: not counted
    m = compute_metrics(status, times, sample_period_s=1.0)
    assert m.planned_steps == 5
    assert m.converged_steps == 3
    assert m.min_ms == pytest.approx(30.0)
    assert m.mean_ms == pytest.approx(50.0)
    assert m.std_ms == pytest.approx(20.0)  # sample std of 30, 50, 70
    assert m.converge_pct == pytest.approx(60.0)


def test_compute_metrics_reports_first_order_and_verified_steps() -> None:
    # the "apply" policy flies stationary (first-order, not verified) steps; a fallback step may still
    # have reached a first-order point that the "fallback" policy did not fly
    status = ["warming_up", "converged", "stationary", "fallback", "stationary", "fallback"]
    times = [0.0, 0.030, 0.050, 0.4, 0.070, 0.5]
    first_order = [False, True, True, True, True, False]
    m = compute_metrics(status, times, sample_period_s=1.0, first_order=first_order)
    assert m.planned_steps == 5
    assert m.converge_pct == pytest.approx(20.0)  # verified: the one "converged" step
    assert m.first_order_pct == pytest.approx(80.0)
    assert m.first_order_steps == 4
    assert m.mean_ms == pytest.approx(50.0)  # over the flown solves: 30, 50, 70 ms
    # a log without the flag: first-order = the steps whose own solve was flown
    assert compute_metrics(status, times).first_order_pct == pytest.approx(60.0)


def test_summarise_seeds() -> None:
    s = summarise_seeds([{"a": 1.0, "b": math.nan}, {"a": 3.0, "b": 2.0}])
    assert s["a"].mean == pytest.approx(2.0)
    assert s["a"].std == pytest.approx(math.sqrt(2.0))
    assert s["b"].n == 1
    assert math.isnan(s["b"].std)
