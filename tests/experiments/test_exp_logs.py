"""Truth-log and run-log readers (INTERFACES.md s.3-4)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from exp_synthetic import Scene, write_logs

from experiments.errors import LogFormatError
from experiments.logs import read_run_log, read_truth_log


def _scene() -> Scene:
    return Scene(target_en=lambda t: (t, 2.0 * t), uav_en=[lambda t: (10.0, 0.0), lambda t: (0.0, 20.0)],
                 wind_en_mps=(3.0, -1.0), duration_s=5.0)


def test_truth_log_fields_and_frames(tmp_path: Path) -> None:
    truth_path, _ = write_logs(_scene(), tmp_path)
    truth = read_truth_log(truth_path)
    assert sorted(truth.aircraft) == [1, 2]
    # 10 Hz for 5 s = 51 instants; the tick duplicates are removed
    assert truth.target.t_s.size == 51
    assert np.all(np.diff(truth.target.t_s) > 0)
    # NED in the file: target east = t, north = 2 t
    np.testing.assert_allclose(truth.target.east_m, truth.target.t_s)
    np.testing.assert_allclose(truth.target.north_m, 2.0 * truth.target.t_s)
    np.testing.assert_allclose(truth.aircraft[2].down_m, -45.0)
    np.testing.assert_allclose(truth.wind_ned_mps, [-1.0, 3.0, 0.0])
    assert truth.end_time_s == pytest.approx(5.0)


def test_run_log_fields(tmp_path: Path) -> None:
    _, run_path = write_logs(_scene(), tmp_path)
    run = read_run_log(run_path)
    assert run.sysids == (1, 2)
    assert run.planner == "minmax"
    assert len(run.ticks) == 6
    assert run.ticks.uav_states_en.shape == (6, 2, 4)
    assert run.ticks.status[0] == "converged"
    assert len(run.events) == 1
    np.testing.assert_allclose(run.ticks.fused_cov_en_m2[0], [[4.0, 0.0], [0.0, 4.0]])


def test_truncated_last_line_is_ignored_but_a_bad_middle_line_is_an_error(tmp_path: Path) -> None:
    _, run_path = write_logs(_scene(), tmp_path)
    text = run_path.read_text()
    run_path.write_text(text + '{"kind": "tick", "k": 99, "t_')
    assert len(read_run_log(run_path).ticks) == 6
    lines = text.splitlines()
    lines.insert(2, "{not json")
    run_path.write_text("\n".join(lines))
    with pytest.raises(LogFormatError, match=r":3:"):
        read_run_log(run_path)


def test_nulls_become_nan(tmp_path: Path) -> None:
    _, run_path = write_logs(_scene(), tmp_path)
    text = run_path.read_text().replace('"target_estimate_en_m": [', '"target_estimate_en_m": null, "x": [')
    run_path.write_text(text)
    run = read_run_log(run_path)
    assert math.isnan(run.ticks.target_estimate_en_m[0, 0])


def test_missing_meta_is_an_error(tmp_path: Path) -> None:
    p = tmp_path / "x.jsonl"
    p.write_text('{"kind": "tick", "t_s": 0}\n')
    with pytest.raises(LogFormatError):
        read_run_log(p)
    with pytest.raises(LogFormatError):
        read_truth_log(tmp_path / "absent.jsonl")
