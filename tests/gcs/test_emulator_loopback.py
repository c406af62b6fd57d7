"""The daemon against the real emulator (autopilot-sim) over loopback UDP, in lockstep with the
kinematic airframe: distances and estimation error computed from the emulator's truth log."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs.config import GcsConfig
from gcs.daemon import Daemon

pytestmark = pytest.mark.slow


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


async def run_closed_loop(
    tmp_path: Path, planner: str, duration_s: float
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    port = free_udp_port()
    run_log, truth_log = tmp_path / "run.jsonl", tmp_path / "truth.jsonl"
    config = GcsConfig().with_overrides(
        {
            "link": {"listen": (f"127.0.0.1:{port}",)},
            # the min-max solver in a process (as deployed): in a thread it shares the GIL with the
            # event loop parsing telemetry, which stretches its solves (see the report)
            "planner": {
                "kind": planner,
                "worker": "process" if planner == "minmax" else "thread",
                "altitudes_m": (40.0, 45.0),
            },
            "recorder": {"run_log": str(run_log), "tlog": str(tmp_path / "run.tlog")},
            # after a disengagement the aircraft loiter and stop holding the lockstep clock
            "safety": {"disengage_mode": "loiter"},
        }
    )
    daemon = Daemon(config)
    task = asyncio.create_task(daemon.run(), name="daemon")
    await asyncio.wait_for(daemon.ready.wait(), 10)
    await asyncio.wait_for(daemon.planner_ready.wait(), 120)  # the min-max problem compiles first
    emulator = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "autopilot_sim.cli",
        "--aircraft",
        "2",
        "--airframe",
        "kinematic",
        "--lockstep",
        "--rtf",
        "max",
        # until both aircraft are in GUIDED nothing holds the clock: paced, so that a loaded host's
        # daemon is not outrun by the warm-up (it then misses ticks), as the experiments' default
        "--rtf-unheld",
        "5",
        "--duration",
        str(duration_s),
        "--aircraft-port",
        "0",
        "--target-port",
        "0",
        "--gcs",
        f"127.0.0.1:{port}",
        "--truth-log",
        str(truth_log),
        "--target",
        "constant-velocity",
        "--target-speed",
        "7.5",
        "--target-heading-deg",
        "90",
        "--lockstep-timeout",
        "0.5",
        "--log-level",
        "WARNING",
    )
    try:
        assert await asyncio.wait_for(emulator.wait(), 170) == 0
    finally:
        if emulator.returncode is None:
            emulator.kill()
        daemon.request_stop()
        await asyncio.wait_for(task, 10)
    return read_jsonl(run_log), read_jsonl(truth_log)


@pytest.mark.parametrize("planner", ["standoff", "minmax"])
async def test_two_aircraft_track_a_constant_velocity_target(tmp_path: Path, planner: str) -> None:
    run, truth = await run_closed_loop(tmp_path, planner, 120.0)
    ticks = [r for r in run if r["kind"] == "tick"]
    assert run[0]["kind"] == "meta"
    assert len(ticks) >= 100
    engaged = [t for t in ticks if t["engaged"]]
    assert len(engaged) >= 90
    target = {round(r["t_s"], 3): r for r in truth if r["kind"] == "target"}
    aircraft = {(round(r["t_s"], 3), r["sysid"]): r for r in truth if r["kind"] == "aircraft"}
    errors, sigmas, distances, estimate_errors = [], [], [], []
    for t in engaged:
        key = round(t["t_s"], 3)
        if key not in target or t["fused_target_en_m"] is None:
            continue
        tgt = target[key]
        fused = np.array(t["fused_target_en_m"])
        errors.append(float(np.hypot(fused[0] - tgt["east_m"], fused[1] - tgt["north_m"])))
        sigmas.append(math.sqrt(np.trace(np.array(t["fused_cov_en_m2"]))))
        if t["target_estimate_en_m"] is not None:
            est = np.array(t["target_estimate_en_m"])
            estimate_errors.append(float(np.hypot(est[0] - tgt["east_m"], est[1] - tgt["north_m"])))
        for s in (1, 2):
            a = aircraft.get((key, s))
            if a is not None:
                distances.append(math.hypot(a["east_m"] - tgt["east_m"], a["north_m"] - tgt["north_m"]))
    assert len(errors) >= 80
    # bounded distances: the aircraft stay with the target the whole time
    assert max(distances) < 250.0, max(distances)
    # the fused measurement error is of the order of its own predicted standard deviation
    rms = math.sqrt(float(np.mean(np.square(errors))))
    assert rms < 2.5 * float(np.median(sigmas)), (rms, float(np.median(sigmas)))
    # the planner's own target estimate (MHE, or the baseline's Kalman filter) is at least as good as
    # the fused measurement it is built from, within a margin
    assert len(estimate_errors) >= 80
    assert float(np.mean(estimate_errors)) < 1.2 * float(np.mean(errors)), (
        float(np.mean(estimate_errors)), float(np.mean(errors)))
    # every command respected the roll limit
    limit = math.radians(35.0) + 1e-9
    assert all(abs(u) <= limit for t in engaged for u in (t["roll_cmd_mav_rad"] or []))
