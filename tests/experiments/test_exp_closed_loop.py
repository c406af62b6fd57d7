"""A quick closed-loop case with the real programs: ``gcs run`` and ``autopilot-sim`` as separate
processes over loopback UDP, lockstep, 6-DOF airframe, about 60 simulated seconds.

It checks the whole pipeline (processes, logs, frames, metrics, figures) on a real run: the daemon
engaged before the window, the distances stay bounded, the estimation error is plausible.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from experiments.reproduce import plan_runs, run_experiments
from experiments.scenarios import CaseSpec, RunOptions

pytest.importorskip("autopilot_sim.cli")
pytest.importorskip("gcs.cli")


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_quick_constant_velocity_case(tmp_path: Path) -> None:
    options = RunOptions(warmup_s=20.0, steady_s=40.0, seeds=(3,), case_timeout_s=300.0, jobs=1)
    plans = plan_runs([CaseSpec("const_vel", 3.0)], (3,), ("minmax",))
    outcomes, wall = run_experiments(plans, options, tmp_path, show_progress=False)
    (outcome,) = outcomes
    assert outcome.error is None, outcome.error
    assert outcome.tracking is not None
    assert outcome.compute is not None
    m = outcome.tracking
    notes = outcome.notes
    print(f"quick case: {wall:.1f} s wall, metrics {m}, notes {dict(notes)}")
    assert notes["engaged_at_s"] < options.warmup_s  # the daemon commanded both aircraft before the window
    assert notes["engaged_pct"] > 90.0
    assert notes["ticks_in_window"] >= 38  # lockstep: (almost) every tick answered and logged
    # bounded tracking: two 15 m/s aircraft never lose a 7.5 m/s target
    assert 40.0 <= m.avg_min_r_m < 200.0  # r >= the 40 m altitude by geometry
    assert m.max_r_m < 400.0
    # plausible estimation: metres, not tens of metres (paper: ~5 m)
    assert 0.3 < m.avg_est_err_m < 25.0
    assert 0.3 < m.avg_noise_m < 40.0
    assert -1.0 <= m.pearson_rho <= 1.0 or math.isnan(m.pearson_rho)
    assert outcome.compute.planned_steps >= 38
    assert len(outcome.figures) == 3
