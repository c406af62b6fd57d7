"""The SITL launcher's and payload's parts that need no SITL: processes tied to their parent, the
step-timeout message, the reference clock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from autopilot_sim.errors import SitlError, SitlStepTimeoutError
from autopilot_sim.sitl import SitlAircraftConfig, SitlTeam, SitlTeamConfig, find_sitl_binary
from autopilot_sim.sitl.payload import ReferenceClock
from autopilot_sim.sitl.process import spawn_tied_to_parent, stop_process


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0): look at its state
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
def test_a_child_dies_when_the_process_that_started_it_is_killed(tmp_path: Path) -> None:
    parent_code = textwrap.dedent(
        f"""
        import sys, time
        from pathlib import Path
        sys.path.insert(0, {str(Path(__file__).resolve().parents[2] / "src")!r})
        from autopilot_sim.sitl.process import spawn_tied_to_parent
        p = spawn_tied_to_parent(["sleep", "60"], Path({str(tmp_path)!r}))
        print(p.pid, flush=True)
        time.sleep(60)
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", parent_code], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        assert _alive(child_pid)
        # the child has its own session: a terminal's Ctrl-C to the parent's group does not reach it
        assert os.getsid(child_pid) == child_pid
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while _alive(child_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child_pid), "the child outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_stop_process_terminates_by_pid(tmp_path: Path) -> None:
    p = spawn_tied_to_parent(["sleep", "60"], tmp_path)
    assert stop_process(p, timeout_s=5.0) == -signal.SIGTERM


def test_a_missing_binary_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ARDUPLANE_SITL", raising=False)
    with pytest.raises(SitlError, match="ARDUPLANE_SITL"):
        find_sitl_binary()
    with pytest.raises(SitlError, match="not an executable"):
        find_sitl_binary(tmp_path / "nothing")


async def test_a_step_that_times_out_names_the_aircraft_and_the_step(tmp_path: Path) -> None:
    # a "SITL" that starts and never speaks MAVLink
    fake = tmp_path / "arduplane"
    fake.write_text("#!/bin/sh\nexec sleep 60\n")
    fake.chmod(0o755)
    parm = tmp_path / "plane.parm"
    parm.write_text("")
    cfg = SitlTeamConfig(
        binary=fake, defaults=parm, aircraft=(SitlAircraftConfig(7, 40.0),), gcs=("127.0.0.1", 9),
        run_dir=tmp_path / "run", step_timeout_scale=0.05,
    )  # fmt: skip
    team = SitlTeam(cfg)
    try:
        with pytest.raises(SitlStepTimeoutError, match=r"SITL aircraft 7 .*step 'boot \(first HEARTBEAT\)'"):
            await team.start()
        pid = team.aircraft[7].pid
    finally:
        team.stop()
    assert not _alive(pid)
    # the run's own parameters were written next to the aircraft's working directory
    text = (tmp_path / "run" / "plane7" / "run.parm").read_text()
    assert "TKOFF_ALT 40" in text
    assert "SIM_WIND_SPD 0" in text


def test_reference_clock_follows_the_anchor_and_never_runs_back() -> None:
    c = ReferenceClock(anchor=1, rate=4.0, lead_ms=100.0, silence_s=1.0)
    assert c.observe(2, 5_000, 0.0) is None  # before the anchor nothing has a reference time
    assert c.observe(1, 10_000, 0.0) == 10_000
    assert c.now_ms(0.01) == pytest.approx(10_040)  # runs at the speed-up between samples...
    assert c.now_ms(0.2) == pytest.approx(10_100)  # ...for at most lead_ms
    # aircraft 2's offset is learnt at its sample: its boot clock reads 70 ms ahead of the anchor
    assert c.observe(2, 10_170, 0.2) == pytest.approx(10_100)
    assert c.offsets_ms[2] == pytest.approx(70.0)
    # a slower anchor sample does not move the clock back
    assert c.observe(1, 10_050, 0.21) == pytest.approx(10_100)
    # a silent anchor (killed) no longer holds the clock: it runs free at the speed-up
    assert c.now_ms(3.0) == pytest.approx(10_050 + 4.0 * 2.79 * 1e3)
    # the anchor reboots: its new clock gets an offset and the timeline goes on
    t = c.observe(1, 500, 3.0)
    assert t is not None
    assert t >= 10_050 + 4.0 * 2.79 * 1e3 - 1e-6
    assert c.offsets_ms[1] == pytest.approx(500 - t)
