"""Issue 10, resources and the command line, with real sockets and processes: kernel drops under a
flood counted and reported, the planner worker (and multiprocessing's resource tracker) dying with a
SIGKILLed daemon, a port in use, a silent ``connect`` peer, and log files of one run each."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from gcs_testkit import FakePlanner
from trust_kit import LOOPBACK, Attacker, UdpHarness, free_udp_port

from experiments.logs import read_run_log
from gcs.config import GcsConfig
from gcs.daemon import RECENT_TICKS, Daemon
from mavlink_io import MavlinkCodec, dialect

pytestmark = pytest.mark.timeout(120)

SRC = Path(__file__).resolve().parents[2] / "src"


def read_jsonl_lines(path: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(SRC), "OPENBLAS_NUM_THREADS": "1"}


async def test_a_flood_is_counted_kernel_drops_included_and_reported(tmp_path: Path) -> None:
    """Before: datagrams the kernel dropped (receive buffer full) were counted nowhere."""
    run_log = tmp_path / "run.jsonl"
    overrides = {
        "link": {"receive_buffer_bytes": 16_384},
        "recorder": {"run_log": str(run_log)},
    }
    flood = Attacker()
    sent = 0
    async with UdpHarness(overrides) as h:
        await h.tick()
        packet = MavlinkCodec(77, 1).pack(dialect.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3))
        for _ in range(3000):  # while the event loop (and so the daemon) cannot read
            try:
                flood.send(packet, h.gcs)
                sent += 1
            except BlockingIOError:
                pass
        transport = h.daemon.link.endpoints[0]  # type: ignore[union-attr]
        await h.wait_for(lambda: transport.stats.datagrams_in + transport.stats.kernel_drops >= sent + 1)
        ev = await h.event(lambda e: e["what"].startswith("kernel dropped datagrams"))
        assert ev["level"] == "warning"
        assert ev["dropped"] > 0
        assert 0 < transport.stats.kernel_drops < sent
        await h.tick()
    flood.close()
    assert sent > 2900
    stats = read_jsonl_lines(run_log)[-1]["stats"]
    assert stats["transports"][0]["kernel_drops"] > 0
    assert stats["transports"][0]["kernel_drops"] + stats["link"]["unknown_system_messages"] >= sent


RMEM_MAX = int(Path("/proc/sys/net/core/rmem_max").read_text())


async def test_default_receive_buffer_is_sized_for_bursts() -> None:
    rmem_max = RMEM_MAX
    async with UdpHarness() as h:
        granted = h.daemon.stats()["transports"][0]["receive_buffer_bytes"]
    assert granted >= min(GcsConfig().link.receive_buffer_bytes, rmem_max)


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        with_children = task / "children"
        if with_children.exists():
            out |= {int(c) for c in with_children.read_text().split()}
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


@pytest.mark.slow
def test_sigkill_of_the_daemon_leaves_no_planner_worker_or_resource_tracker() -> None:
    port = free_udp_port()
    cmd = [sys.executable, "-m", "gcs.cli", "run", "--link-listen", f"{LOOPBACK}:{port}",
           "--planner", "standoff", "--planner-worker", "process", "--planner-altitudes-m", "40,45",
           "--log-level", "ERROR"]
    daemon = subprocess.Popen(cmd, env=env(), stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        kids: set[int] = set()
        while len(kids) < 2:  # the planner worker and the resource tracker
            assert daemon.poll() is None, "the daemon exited"
            assert time.monotonic() < deadline, f"no planner worker started: {kids}"
            time.sleep(0.2)
            kids = _children(daemon.pid)
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(10)
        deadline = time.monotonic() + 30
        while any(_alive(k) for k in kids):
            assert time.monotonic() < deadline, f"orphans left: {[k for k in kids if _alive(k)]}"
            time.sleep(0.1)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(10)


@pytest.mark.slow
def test_a_port_in_use_is_one_line_and_exit_2() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind((LOOPBACK, 0))
        port = taken.getsockname()[1]
        done = subprocess.run(
            [sys.executable, "-m", "gcs.cli", "run", "--link-listen", f"{LOOPBACK}:{port}"],
            env=env(), capture_output=True, text=True, timeout=60,
        )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("gcs: cannot start: cannot bind UDP 127.0.0.1:")
    assert "in use" in lines[0]


async def test_a_silent_connect_peer_is_a_warning_event() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind((LOOPBACK, 0))
        peer = f"{LOOPBACK}:{silent.getsockname()[1]}"
        config = GcsConfig().with_overrides({
            "link": {"listen": (), "connect": (peer,), "link_timeout_s": 0.5, "request_streams": False},
            "planner": {"worker": "thread"},
        })
        daemon = Daemon(config, planner_factory=lambda spec: FakePlanner(2))
        events = daemon.subscribe_events()
        task = asyncio.create_task(daemon.run(), name="daemon")
        try:
            async with asyncio.timeout(20):
                while True:
                    ev = await events.get()
                    if "silent" in ev["what"]:
                        break
        finally:
            daemon.request_stop()
            async with asyncio.timeout(10):
                await task
    assert ev["level"] == "warning"
    assert ev["what"] == f"connect peer {peer} silent for more than link_timeout_s (0.5 s)"


async def test_a_restart_with_the_same_log_paths_starts_new_files(tmp_path: Path) -> None:
    """Before: the second run appended a second meta line and restarted the tick count in the file."""
    run_log, tlog = tmp_path / "run.jsonl", tmp_path / "run.tlog"
    overrides = {"recorder": {"run_log": str(run_log), "tlog": str(tlog)}}
    for _run in range(2):
        async with UdpHarness(overrides) as h:
            for _ in range(3):
                await h.tick()
            assert h.daemon.tick_records.maxlen == RECENT_TICKS
    for path in (run_log, run_log.with_name("run.jsonl.1")):
        lines = read_jsonl_lines(path)
        assert [r["kind"] for r in lines].count("meta") == 1
        assert lines[0]["kind"] == "meta"
        ks = [r["k"] for r in lines if r["kind"] == "tick"]
        assert ks == sorted(set(ks))
        assert len(read_run_log(path).ticks.k) == len(ks)  # experiments read each run on its own
    assert tlog.with_name("run.tlog.1").stat().st_size > 0
    assert any(r.get("what") == "previous run's log rotated" for r in read_jsonl_lines(run_log))


async def test_operator_engage_and_disengage_from_the_command_line_by_signal() -> None:
    config = GcsConfig().with_overrides({
        "link": {"listen": (f"{LOOPBACK}:0",)},
        "engagement": {"auto_engage": False},
        "planner": {"worker": "thread"},
    })
    daemon = Daemon(config, planner_factory=lambda spec: FakePlanner(2))
    events = daemon.subscribe_events()
    task = asyncio.create_task(daemon.run(install_signal_handlers=True), name="daemon")
    seen = []
    try:
        async with asyncio.timeout(20):
            await daemon.ready.wait()
            for sig, what in ((signal.SIGUSR1, "operator engage"), (signal.SIGUSR2, "operator disengage")):
                os.kill(os.getpid(), sig)
                while True:
                    ev = await events.get()
                    if ev["what"] == what:
                        seen.append(what)
                        break
    finally:
        daemon.request_stop()
        async with asyncio.timeout(10):
            await task
    assert seen == ["operator engage", "operator disengage"]
    assert not daemon.core.operator_engage
