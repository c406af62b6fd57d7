"""The default pacing flags (--rtf max with the pre-engagement phase capped: emulator --rtf-unheld).

That the default gives the numbers of a run capped throughout holds only while the host keeps up with
the cap of the pre-engagement phase, which is paced on the wall clock (nothing holds the lockstep
clock before GUIDED): measured identical on an idle host (docs/TEAMS.md), but a loaded host moves the
daemon's warm-up ticks in either run, so it is not a test.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from experiments.commands import CasePaths, emulator_argv
from experiments.scenarios import CaseSpec, RunOptions

pytest.importorskip("autopilot_sim.cli")
pytest.importorskip("gcs.cli")

CASE = CaseSpec("const_vel", 6.0)


def test_default_pacing_flags() -> None:
    paths = CasePaths(Path("/x"))
    default = emulator_argv(["sim"], CASE, RunOptions(), 1, paths, 1)
    assert default[default.index("--rtf") + 1] == "max"
    assert default[default.index("--rtf-unheld") + 1] == "5"
    capped = emulator_argv(["sim"], CASE, RunOptions(real_time_factor=5.0), 1, paths, 1)
    assert "--rtf-unheld" not in capped  # a cap at or below 5x paces both phases already
    slow = emulator_argv(["sim"], CASE, RunOptions(real_time_factor=5.0, unheld_real_time_factor=1.0),
                         1, paths, 1)
    assert slow[slow.index("--rtf-unheld") + 1] == "1"
    free = emulator_argv(["sim"], CASE, RunOptions(lockstep=False, real_time_factor=1.0), 1, paths, 1)
    assert "--rtf-unheld" not in free
