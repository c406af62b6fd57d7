"""End to end as a user runs it: the ``autopilot-sim`` CLI in its own process with ``--boot-offsets``
(aircraft 2 booted 37.2 s after aircraft 1: a negative offset against the reference) and no GPS time
(``--unix-time-at-start 0``), so the daemon has only the telemetry pairing; lockstep as fast as
possible once both aircraft are GUIDED (5x before). The offsets, the tick detection, the lockstep
answers and the run log's t_s are checked against the emulator's truth log."""

from __future__ import annotations

import asyncio
import itertools
import json
import socket
import sys
from pathlib import Path
from typing import Any

import pytest

from gcs.config import GcsConfig
from gcs.daemon import Daemon

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def setpoint_stamps(tlog: Path) -> list[tuple[int, int]]:
    """(target system, time_boot_ms) of every SET_ATTITUDE_TARGET the daemon sent (pymavlink reads
    its .tlog)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    out: list[tuple[int, int]] = []
    for _ in range(1_000_000):
        msg = conn.recv_match(type="SET_ATTITUDE_TARGET")
        if msg is None:
            break
        out.append((int(msg.target_system), int(msg.time_boot_ms)))
    conn.close()
    return out


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


async def test_cli_emulator_with_boot_offsets_and_no_gps_time(tmp_path: Path) -> None:
    port = free_udp_port()
    run_log, truth_log = tmp_path / "run.jsonl", tmp_path / "truth.jsonl"
    config = GcsConfig().with_overrides(
        {
            "link": {"listen": (f"127.0.0.1:{port}",)},
            "planner": {"kind": "standoff", "worker": "thread", "altitudes_m": (40.0, 45.0)},
            "recorder": {"run_log": str(run_log), "tlog": str(tmp_path / "run.tlog")},
            "safety": {"disengage_mode": "loiter"},
        }
    )
    daemon = Daemon(config)
    task = asyncio.create_task(daemon.run(), name="daemon")
    async with asyncio.timeout(60):
        await daemon.ready.wait()
        await daemon.planner_ready.wait()
    emulator = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "autopilot_sim.cli", "--aircraft", "2", "--airframe", "kinematic",
        # until both aircraft are GUIDED nothing holds the clock: paced at 5x, so that the engagement's
        # wall-time round trips on a loaded host cost seconds of vehicle time, not tens
        "--lockstep", "--rtf", "max", "--rtf-unheld", "5", "--duration", "60",
        "--aircraft-port", "0", "--target-port", "0",
        "--gcs", f"127.0.0.1:{port}", "--truth-log", str(truth_log), "--lockstep-timeout", "2",
        "--log-level", "WARNING", "--boot-offsets", "37.2,0", "--unix-time-at-start", "0",
    )  # fmt: skip
    try:
        async with asyncio.timeout(150):
            assert await emulator.wait() == 0
    finally:
        if emulator.returncode is None:
            emulator.kill()
        daemon.request_stop()
        async with asyncio.timeout(10):
            await task
    run, truth = read_jsonl(run_log), read_jsonl(truth_log)
    assert truth[0]["boot_offsets_s"] == [37.2, 0.0]
    stats = run[-1]["stats"]["clock"]
    assert stats["offsets_ms"] == {"1": 0, "2": -37_200}
    assert stats["sources"] == {"1": "anchor", "2": "telemetry"}
    ticks = [r for r in run if r["kind"] == "tick"]
    assert len(ticks) >= 52
    assert stats["ticks_by_wall"] == 0
    assert all(t["tick_trigger"] == "telemetry" for t in ticks)
    # one tick per second of vehicle time (a loaded machine may lose one: UDP buffers overflow)
    steps = [b["k"] - a["k"] for a, b in itertools.pairwise(ticks)]
    assert all(s >= 1 for s in steps)
    assert sum(s != 1 for s in steps) <= 2
    engaged = [t for t in ticks if t["commanded_sysids"] == [1, 2]]
    assert len(engaged) >= 45
    # every setpoint carries its tick's instant on its aircraft's own clock (read back from the tlog):
    # aircraft 1's clock is the reference, aircraft 2's reads 37.2 s less
    sent = setpoint_stamps(tmp_path / "run.tlog")
    tick_ms = {t["k"] * 1000 for t in ticks}
    assert {t for s, t in sent if s == 1} <= tick_ms
    assert {t + 37_200 for s, t in sent if s == 2} <= tick_ms
    assert len({t for s, t in sent if s == 2}) >= 45
    # so lockstep waited for its timeout only where it does with one clock (the switch to GUIDED),
    # or where a loaded machine delayed an answer (2 s of wall time)
    assert sum(r["kind"] == "event" and "lockstep timeout" in r["what"] for r in truth) <= 3
    # t_s is aircraft 1's clock: world time + 37.2 s; the states used are those of that world instant
    nav = {(round(r["t_s"], 3), r["sysid"]): r for r in truth if r["kind"] == "aircraft"}
    for t in engaged:
        world = round(t["t_s"] - 37.2, 3)
        for s, (east, north, _psi, _phi) in zip(t["sysids"], t["uav_states"], strict=True):
            assert abs(east - nav[(world, s)]["nav_east_m"]) < 0.05
            assert abs(north - nav[(world, s)]["nav_north_m"]) < 0.05
