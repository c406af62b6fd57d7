"""Acknowledged lockstep: the default runs as fast as the daemon answers and a run is a function of its
seed, whatever the host's load.

The emulator holds every tick, warm-up included, until the daemon has acknowledged it (docs/INTERFACES.md
section 2), so nothing in a run depends on how fast either program goes. The closed-loop test flies
one short evasive case (the target's link takes acknowledgements too) three times with one seed: twice
as the host is, once with the test's own CPU burners on every core, and requires the same metrics,
the same roll command at every tick and the same aircraft trajectories.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from experiments.commands import CasePaths, daemon_config, emulator_argv, to_toml
from experiments.reproduce import plan_runs, run_experiments
from experiments.scenarios import CaseSpec, RunOptions

pytest.importorskip("autopilot_sim.cli")
pytest.importorskip("gcs.cli")

CASE = CaseSpec("evasive", 3.0)
SEED = 2
#: 20 s warm-up + 50 s steady state + 3 s margin: 73 simulated seconds
OPTIONS = RunOptions(warmup_s=20.0, steady_s=50.0, seeds=(SEED,), case_timeout_s=300.0, jobs=1)
#: wall-clock bound of each CPU burner (it is also killed when its run ends)
BURN_S = 240


def test_default_pacing_flags() -> None:
    paths = CasePaths(Path("/x"))
    default = emulator_argv(["sim"], CASE, RunOptions(), 1, paths, 1)
    assert default[default.index("--rtf") + 1] == "max"
    assert "--lockstep" in default
    assert "--lockstep-acks" in default
    assert "--rtf-unheld" not in default  # nothing is paced on the wall clock
    config = to_toml(daemon_config(CASE, RunOptions(), 1, paths, 1))
    assert "lockstep_acks = true" in config
    free = emulator_argv(["sim"], CASE, RunOptions(lockstep=False, real_time_factor=1.0), 1, paths, 1)
    assert "--lockstep" not in free
    assert "--lockstep-acks" not in free
    assert "lockstep_acks" not in to_toml(daemon_config(CASE, RunOptions(lockstep=False), 1, paths, 1))


@contextlib.contextmanager
def _cpu_burners(n: int) -> Iterator[None]:
    """``n`` busy-looping processes, each ending by itself after BURN_S and killed on the way out."""
    code = f"import time\nend = time.monotonic() + {BURN_S}\nwhile time.monotonic() < end:\n    pass\n"
    procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def _fly(out: Path) -> tuple[str, list[tuple[int, Any]], list[str], list[str]]:
    """Metrics (their repr: exact, and NaN equals NaN), (k, roll commands) of every tick, the aircraft
    truth records, the emulator's lockstep timeouts (truth log events)."""
    plans = plan_runs([CASE], (SEED,), ("minmax",))
    (outcome,), _ = run_experiments(plans, OPTIONS, out, show_progress=False, figures=False)
    assert outcome.error is None, outcome.error
    paths = CasePaths(outcome.folder)
    ticks = [json.loads(line) for line in paths.run_log.read_text().splitlines()]
    rolls = [(r["k"], r["roll_cmd_mav_rad"]) for r in ticks if r.get("kind") == "tick"]
    truth_lines = paths.truth_log.read_text().splitlines()
    truth = [line for line in truth_lines if '"kind":"aircraft"' in line]
    timeouts = [line for line in truth_lines if "lockstep timeout" in line]
    return repr(outcome.tracking), rolls, truth, timeouts


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_same_seed_same_numbers_under_load(tmp_path: Path) -> None:
    first = _fly(tmp_path / "first")
    second = _fly(tmp_path / "second")
    with _cpu_burners(os.cpu_count() or 2):
        loaded = _fly(tmp_path / "loaded")
    metrics, rolls, truth, timeouts = first
    # the comparison is about a real flight: commanded from the warm-up on, every tick logged
    commanded = [k for k, roll in rolls if roll is not None]
    assert len(rolls) >= 70  # ticks from the origin (k = 3) to the end
    assert commanded
    assert commanded[0] < OPTIONS.warmup_s
    assert len(commanded) >= len(rolls) - 20
    assert len(truth) > 1000
    assert "TrackingMetrics" in metrics
    assert timeouts == []  # every tick was acknowledged: none went on by the wall clock
    for other in (second, loaded):
        assert other[0] == metrics
        assert other[1] == rolls
        assert other[2] == truth
        assert other[3] == []
