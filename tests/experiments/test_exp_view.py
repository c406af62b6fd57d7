"""experiments view: the emulator's truth, in the run log's frame at the run's ticks, for the page."""

from __future__ import annotations

from pathlib import Path

import pytest
from exp_synthetic import Scene, write_logs

from experiments.cli import main
from experiments.logs import read_run_log, read_truth_log
from experiments.view import truth_samples
from gcs.web.replay import read_replay


def test_truth_samples_are_in_the_daemon_frame_at_the_ticks(tmp_path: Path) -> None:
    scene = Scene(
        target_en=lambda t: (7.5 * t, 10.0),
        uav_en=[lambda t: (100.0, 0.5 * t), lambda t: (-50.0, 20.0)],
        wind_en_mps=(3.0, -1.0),
        daemon_origin_shift_en_m=(40.0, -25.0),  # the daemon's origin is not the emulator's
        duration_s=20.0,
    )
    truth_path, run_path = write_logs(scene, tmp_path)
    run = read_run_log(run_path)
    samples = truth_samples(read_truth_log(truth_path), run)
    assert [s["t_s"] for s in samples] == pytest.approx(list(run.ticks.t_s))
    s = samples[10]
    t = s["t_s"]
    assert s["target_en_m"] == pytest.approx([7.5 * t - 40.0, 10.0 + 25.0], abs=0.05)
    assert s["wind_en_mps"] == pytest.approx([3.0, -1.0])
    by_id = {a["sysid"]: a for a in s["aircraft"]}
    assert (by_id[1]["east_m"], by_id[1]["north_m"]) == pytest.approx((60.0, 0.5 * t + 25.0), abs=0.05)
    doc = read_replay(run_path, samples)  # what `experiments view` serves
    assert len(doc["ticks"]) == len(samples)
    assert doc["truth"][10]["target_en_m"] == s["target_en_m"]


def test_view_of_a_folder_without_a_run_log_is_an_error(tmp_path: Path) -> None:
    assert main(["view", str(tmp_path), "--web", "127.0.0.1:0"]) == 2
