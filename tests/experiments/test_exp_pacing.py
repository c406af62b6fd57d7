"""The default pacing (--rtf max with the pre-engagement phase capped, emulator --rtf-unheld) gives the
same run as a cap throughout (the old default was --rtf 5): same seed, same numbers, real programs.

Lockstep makes the held phase independent of host speed; what the cap protects is the daemon's mode
switch, which nothing waits for. Both runs must take it on the same tick and then fly the same
trajectory: the run logs' commands and the truth logs' states are compared exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.commands import CasePaths, emulator_argv
from experiments.reproduce import analyse_run
from experiments.runner import run_case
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


def _trajectory(folder: Path) -> tuple[list[object], list[object]]:
    commands = [(r["k"], r["roll_cmd_mav_rad"], r["target_estimate_en_m"])
                for r in map(json.loads, (folder / "run.jsonl").read_text().splitlines())
                if r.get("kind") == "tick"]
    states = [line for line in (folder / "truth.jsonl").read_text().splitlines()
              if '"kind":"event"' not in line]  # events name wall-clock incidents (lockstep timeouts)
    return commands, states


@pytest.mark.slow
@pytest.mark.timeout(400)
async def test_held_phase_at_full_speed_gives_the_numbers_of_a_capped_run(tmp_path: Path) -> None:
    # Before the daemon holds the clock nothing waits for it: that phase is paced on the wall clock in
    # both runs, at 1x here (the default 5x leaves the daemon 200 ms per tick, which a host at load 13
    # on 2 cores did not always give it). What is compared is the held phase: 2x against as fast as
    # the daemon answers. The two runs go one after the other: run at once on 2 cores, each loads the
    # other's wall-paced phase (a tick of the warm-up then planned with a late aircraft's state).
    def options(rtf: float | None) -> RunOptions:
        return RunOptions(warmup_s=16.0, steady_s=10.0, airframe="kinematic", seeds=(2,),
                          case_timeout_s=300.0, jobs=1, real_time_factor=rtf, unheld_real_time_factor=1.0)

    variants = {"default": options(RunOptions().real_time_factor), "capped": options(2.0)}
    records = [await run_case(CASE, 2, o, tmp_path / name) for name, o in variants.items()]
    outcomes = {name: analyse_run(rec, variants[name], None, draw=False)
                for name, rec in zip(variants, records, strict=True)}
    for o in outcomes.values():
        assert o.tracking is not None
        assert o.notes["engaged_at_s"] < 16.0
    assert outcomes["default"].tracking == outcomes["capped"].tracking
    assert outcomes["default"].notes["engaged_at_s"] == outcomes["capped"].notes["engaged_at_s"]
    a, b = (_trajectory(tmp_path / name) for name in variants)
    assert a[0] == b[0]
    assert a[1] == b[1]
