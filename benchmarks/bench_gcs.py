"""Benchmarks of the gcs daemon against the real emulator over loopback UDP (prints figures; not a test).

(a) latency: wall time from a tick's last telemetry to the first setpoint of that tick (the run log's
    ``latency_s``) beside the planner's solve time (``solve_time_s``); their difference is the daemon's
    own overhead (target < 10 ms). Emulator in lockstep (kinematic airframe), daemon in this process
    with its planner worker (``--worker process`` by default, as deployed).
(b) CPU: the daemon as its own process (``gcs run``) flying 3 aircraft whose ATTITUDE and
    GLOBAL_POSITION_INT stream at 50 Hz each (SET_MESSAGE_INTERVAL from the daemon), emulator in real
    time; CPU seconds of the daemon process (and, separately, of its planner worker) from
    /proc/<pid>/stat over the wall time (target < 25 % of one core).

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_gcs.py [--planner standoff|minmax] [--seconds 60]
        [--cpu-seconds 30] [--worker process|thread] [--skip-latency] [--skip-cpu]

The machine is shared: the load average and the core count are printed with the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gcs.config import GcsConfig
from gcs.daemon import Daemon
from planner.blas import use_single_thread_blas

CLK_TCK = os.sysconf("SC_CLK_TCK")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process from /proc/<pid>/stat [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        path = task / "children"
        if path.exists():
            out += [int(c) for c in path.read_text().split()]
    return out


def count_in_window(tlog: Path, t0: float, t1: float) -> dict[str, int]:
    """Messages per type from the aircraft (sysid 1..3) recorded in a .tlog between two epoch times."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    counts: dict[str, int] = {}
    for _ in range(10_000_000):
        msg = conn.recv_match()
        if msg is None:
            break
        if t0 <= msg._timestamp < t1 and 1 <= msg.get_srcSystem() <= 3:
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    conn.close()
    return counts


def machine() -> str:
    load = os.getloadavg()
    return f"{os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def emulator_command(port: int, n: int, seconds: float, lockstep: bool, truth: Path | None) -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "autopilot_sim.cli",
        "--aircraft",
        str(n),
        "--airframe",
        "kinematic",
        "--duration",
        str(seconds),
        "--aircraft-port",
        "0",
        "--target-port",
        "0",
        "--gcs",
        f"127.0.0.1:{port}",
        "--target-start-s",
        "20",
        "--altitudes",
        ",".join(str(40 + 5 * j) for j in range(n)),
        "--log-level",
        "WARNING",
    ]
    if lockstep:
        cmd += ["--lockstep", "--rtf", "max"]
    if truth is not None:
        cmd += ["--truth-log", str(truth)]
    return cmd


async def latency(planner: str, worker: str, seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        run_log = Path(tmp) / "run.jsonl"
        port = free_udp_port()
        config = GcsConfig().with_overrides(
            {
                "link": {"listen": (f"127.0.0.1:{port}",)},
                "planner": {"kind": planner, "worker": worker, "altitudes_m": (40.0, 45.0)},
                "recorder": {"run_log": str(run_log)},
            }
        )
        daemon = Daemon(config)
        task = asyncio.create_task(daemon.run(), name="daemon")
        t0 = time.monotonic()
        await asyncio.wait_for(daemon.planner_ready.wait(), 600)
        build_s = time.monotonic() - t0
        emu = await asyncio.create_subprocess_exec(*emulator_command(port, 2, seconds, True, None))
        wall0 = time.monotonic()
        try:
            await asyncio.wait_for(emu.wait(), 30 * seconds)
        finally:
            if emu.returncode is None:
                emu.kill()
                await emu.wait()
            daemon.request_stop()
            await asyncio.wait_for(task, 30)
        wall = time.monotonic() - wall0
        records = [json.loads(line) for line in run_log.read_text().splitlines()]
    ticks = [r for r in records if r["kind"] == "tick" and r["latency_s"] is not None]
    print(
        f"(a) latency, planner={planner}, worker={worker}: {len(ticks)} commanded ticks in {wall:.1f} s wall"
    )
    print(f"    planners built at start-up in {build_s:.1f} s")
    if not ticks:
        print("    no commanded tick")
        return
    lat = [1e3 * t["latency_s"] for t in ticks]
    solve = [1e3 * t["solve_time_s"] for t in ticks]
    over = [a - b for a, b in zip(lat, solve, strict=True)]
    statuses: dict[str, int] = {}
    for t in records:
        if t["kind"] == "tick":
            statuses[t["status"]] = statuses.get(t["status"], 0) + 1
    for name, v in (("latency", lat), ("solve time", solve), ("overhead (latency - solve)", over)):
        print(
            f"    {name:27s} median {statistics.median(v):7.2f} ms  p95 {percentile(v, 0.95):7.2f} ms"
            f"  max {max(v):7.2f} ms"
        )
    print(f"    statuses: {statuses}")


def cpu(planner: str, seconds: float) -> None:
    port = free_udp_port()
    with tempfile.TemporaryDirectory() as tmp:
        gcs_cmd = [
            sys.executable,
            "-m",
            "gcs.cli",
            "run",
            "--link-listen",
            f"127.0.0.1:{port}",
            "--sysids",
            "1,2,3",
            "--link-telemetry-rate-hz",
            "50",
            "--planner",
            planner,
            "--planner-altitudes-m",
            "40,45,50",
            "--run-log",
            str(Path(tmp) / "run.jsonl"),
            "--tlog",
            str(Path(tmp) / "run.tlog"),
            "--log-level",
            "WARNING",
        ]
        daemon = subprocess.Popen(gcs_cmd)
        try:
            # wait for the planners (the run log's meta line comes at the first tick; poll the worker)
            time.sleep(3.0 if planner == "standoff" else 20.0)
            emu = subprocess.Popen(emulator_command(port, 3, seconds + 15.0, False, None))
            try:
                time.sleep(10.0)  # streams requested, engaged
                wall0 = time.monotonic()
                epoch0 = time.time()
                c0 = cpu_seconds(daemon.pid)
                w0 = {c: cpu_seconds(c) for c in children(daemon.pid)}
                time.sleep(seconds)
                c1 = cpu_seconds(daemon.pid)
                w1 = {c: cpu_seconds(c) for c in children(daemon.pid)}
                wall = time.monotonic() - wall0
                epoch1 = time.time()
            finally:
                emu.send_signal(signal.SIGINT)
                emu.wait(10)
        finally:
            daemon.send_signal(signal.SIGINT)
            daemon.wait(20)
        records = [json.loads(line) for line in (Path(tmp) / "run.jsonl").read_text().splitlines()]
        in_window = count_in_window(Path(tmp) / "run.tlog", epoch0, epoch1)
    stats = next(r for r in records if r.get("what") == "daemon stopped")["stats"]
    ticks = [r for r in records if r["kind"] == "tick"]
    commanded = sum(1 for t in ticks if t["commanded_sysids"] == [1, 2, 3])
    worker_cpu = sum(w1.get(c, 0.0) - w0.get(c, 0.0) for c in w1)
    print(f"(b) CPU, 3 aircraft, 50 Hz ATTITUDE + GLOBAL_POSITION_INT each, planner={planner}:")
    print(f"    daemon process: {100 * (c1 - c0) / wall:.1f} % of one core over {wall:.0f} s wall")
    print(f"    planner worker process: {100 * worker_cpu / wall:.1f} % of one core")
    rates = ", ".join(f"{k} {v / wall:.1f}/s" for k, v in sorted(in_window.items()))
    print(f"    received in the window (tlog): {rates}")
    print(
        f"    messages in (whole run): {stats['codec']['messages_in']}, ticks {len(ticks)}, "
        f"commanded {commanded}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planner", default="standoff", choices=["standoff", "minmax"])
    ap.add_argument("--worker", default="process", choices=["process", "thread"])
    ap.add_argument("--seconds", type=float, default=60.0, help="vehicle seconds of the latency run")
    ap.add_argument("--cpu-seconds", type=float, default=30.0, help="wall seconds of the CPU measurement")
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--skip-cpu", action="store_true")
    args = ap.parse_args()
    use_single_thread_blas()
    print(f"machine: {machine()}")
    if not args.skip_latency:
        asyncio.run(latency(args.planner, args.worker, args.seconds))
    if not args.skip_cpu:
        cpu(args.planner, args.cpu_seconds)
    print(f"machine after: {machine()}")


if __name__ == "__main__":
    main()
