"""Orchestration with stand-in programs: ports, logs, progress, failures, timeouts and cleanup."""

from __future__ import annotations

import asyncio
import os
import sys
from pathlib import Path

import pytest

from experiments.errors import ProcessExitError, ProcessTimeoutError
from experiments.logs import read_run_log, read_truth_log
from experiments.runner import Programs, run_case
from experiments.scenarios import CaseSpec, RunOptions

FAKE = str(Path(__file__).with_name("exp_fake_programs.py"))
PROGRAMS = Programs(emulator=(sys.executable, FAKE, "emulator"), daemon=(sys.executable, FAKE, "daemon"))
OPTIONS = RunOptions(warmup_s=5.0, steady_s=20.0, margin_s=1.0, case_timeout_s=30.0)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


async def test_a_run_produces_both_logs_and_stops_the_daemon(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FAKE_MODE", "ok")
    seen: list[float] = []
    record = await run_case(CaseSpec("const_vel", 3.0), 7, OPTIONS, tmp_path, PROGRAMS, seen.append)
    assert record.sim_time_s == pytest.approx(26.0)
    assert seen
    assert seen[-1] == pytest.approx(26.0)
    assert (tmp_path / "daemon_stopped_cleanly").read_text() == "yes"  # SIGINT, not SIGKILL
    assert read_truth_log(record.paths.truth_log).end_time_s == pytest.approx(26.0)
    assert len(read_run_log(record.paths.run_log).ticks) == 27
    config = record.paths.daemon_config.read_text()
    assert "seed = 7" in config
    assert "evasive_target = false" in config
    assert "--seed" in record.emulator_argv
    # the daemon listens on port 0, and the emulator is pointed at the port it reported having bound
    assert 'listen = ["127.0.0.1:0"]' in config
    gcs = record.emulator_argv[record.emulator_argv.index("--gcs") + 1]
    assert gcs == f"127.0.0.1:{int((tmp_path / 'daemon_port').read_text())}"
    assert gcs != "127.0.0.1:0"
    assert f"it bound {gcs})" in (tmp_path / "commands.txt").read_text()


async def test_evasive_case_configures_the_daemon(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FAKE_MODE", "ok")
    record = await run_case(CaseSpec("evasive", 0.0), 1, OPTIONS, tmp_path, PROGRAMS)
    assert "evasive_target = true" in record.paths.daemon_config.read_text()


async def test_a_crashing_daemon_is_reported_with_its_stderr(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FAKE_MODE", "daemon_crashes")
    with pytest.raises(ProcessExitError, match="planner exploded") as info:
        await run_case(CaseSpec("const_vel", 0.0), 1, OPTIONS, tmp_path, PROGRAMS)
    assert info.value.stderr_path == tmp_path / "gcs.stderr.txt"


async def test_a_failing_emulator_is_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FAKE_MODE", "emulator_fails")
    with pytest.raises(ProcessExitError, match="bad flag"):
        await run_case(CaseSpec("const_vel", 0.0), 1, OPTIONS, tmp_path, PROGRAMS)


async def test_a_hanging_emulator_times_out_and_is_killed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FAKE_MODE", "emulator_hangs")
    options = RunOptions(warmup_s=5.0, steady_s=20.0, case_timeout_s=2.0)
    with pytest.raises(ProcessTimeoutError):
        await run_case(CaseSpec("const_vel", 0.0), 1, options, tmp_path, PROGRAMS)
    pid = int((tmp_path / "emulator.pid").read_text())
    assert not _pid_alive(pid)


async def test_cancellation_kills_both_children(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FAKE_MODE", "emulator_hangs")
    task = asyncio.create_task(run_case(CaseSpec("const_vel", 0.0), 1, OPTIONS, tmp_path, PROGRAMS))
    for _ in range(100):
        if (tmp_path / "emulator.pid").exists():
            break
        await asyncio.sleep(0.05)
    pid = int((tmp_path / "emulator.pid").read_text())
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert not _pid_alive(pid)


async def test_a_daemon_that_never_listens_times_out(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FAKE_MODE", "daemon_never_binds")
    with pytest.raises(ProcessTimeoutError, match="reported no bound UDP port"):
        await run_case(CaseSpec("const_vel", 0.0), 1, OPTIONS, tmp_path, PROGRAMS, daemon_ready_timeout_s=1.0)
