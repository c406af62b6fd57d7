"""Benchmarks of the gcs daemon against the real emulator over loopback UDP (prints figures; not a test).

(a) latency: wall time from a tick's last telemetry to the first setpoint of that tick (the run log's
    ``latency_s``) beside the planner's solve time (``solve_time_s``); their difference is the daemon's
    own overhead (target < 10 ms). Emulator in lockstep (kinematic airframe), daemon in this process
    with its planner worker (``--worker process`` by default, as deployed).
(b) CPU: the daemon as its own process (``gcs run``) flying 3 aircraft whose ATTITUDE and
    GLOBAL_POSITION_INT stream at 50 Hz each (SET_MESSAGE_INTERVAL from the daemon), emulator in real
    time; CPU seconds of the daemon process (and, separately, of its planner worker) from
    /proc/<pid>/stat over the wall time (target < 25 % of one core).
(c) the operator's view (gcs.web): the daemon process flying 3 aircraft at 10 Hz telemetry, run once
    without the view and once with ``--web`` and one headless chromium page connected (Playwright,
    Debian's /usr/bin/chromium); the difference of the daemon's CPU is the view's cost (target < 2 % of
    a core), beside the hub's own count of the CPU time it spent encoding and queueing messages.
(d) memory (``--memory``): the daemon in this process (standoff planner, thread worker, run log and
    tlog on disk) against two scripted aircraft over loopback UDP in lockstep (each tick's telemetry
    waits for the daemon's record of the previous tick); VmRSS after 1 000 ticks and after
    ``--memory-ticks`` (20 000; target: within 5 MB), then ``--senders`` (35 000) datagrams each from its
    own source port (unknown systems and forged sysid-1 camera packets): VmRSS before, just after and
    after 1 000 more ticks (target: no lasting growth).

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_gcs.py [--planner standoff|minmax] [--seconds 60]
        [--cpu-seconds 30] [--worker process|thread] [--skip-latency] [--skip-cpu]
        [--view-seconds 30] [--skip-view]
        [--memory [--memory-ticks 20000] [--senders 35000]]

The machine is shared: the load average and the core count are printed with the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import math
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
from mavlink_io import MavlinkCodec, UdpTransport, dialect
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


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def view_run(seconds: float, web: bool) -> dict[str, float]:
    """CPU of a daemon flying 3 aircraft at 10 Hz telemetry, with or without the view and a browser."""
    port = free_udp_port()
    http = free_tcp_port()
    token = "bench-token-0123456789"
    with tempfile.TemporaryDirectory() as tmp:
        run_log = Path(tmp) / "run.jsonl"
        gcs_cmd = [
            sys.executable, "-m", "gcs.cli", "run", "--link-listen", f"127.0.0.1:{port}", "--sysids", "1,2,3",
            "--link-telemetry-rate-hz", "10", "--planner", "standoff", "--planner-altitudes-m", "40,45,50",
            "--run-log", str(run_log), "--log-level", "WARNING",
        ]
        if web:
            gcs_cmd += ["--web", f"127.0.0.1:{http}", "--web-token", token]
        daemon = subprocess.Popen(gcs_cmd, stderr=subprocess.DEVNULL)
        out: dict[str, float] = {}
        try:
            time.sleep(3.0)
            emu = subprocess.Popen(emulator_command(port, 3, seconds + 60.0, False, None))
            try:
                from contextlib import ExitStack

                with ExitStack() as stack:
                    page = None
                    if web:
                        from playwright.sync_api import sync_playwright

                        pw = stack.enter_context(sync_playwright())
                        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_FLAGS)
                        stack.callback(browser.close)
                        page = browser.new_page(viewport={"width": 1280, "height": 800})
                        page.goto(f"http://127.0.0.1:{http}/#token={token}")
                    time.sleep(10.0)  # streams requested, engaged
                    if page is not None:
                        out["messages_before"] = float(page.evaluate("window.gcsView.snapshot().messages"))
                    wall0 = time.monotonic()
                    c0 = cpu_seconds(daemon.pid)
                    time.sleep(seconds)
                    c1 = cpu_seconds(daemon.pid)
                    out["wall_s"] = time.monotonic() - wall0
                    out["cpu_percent"] = 100.0 * (c1 - c0) / out["wall_s"]
                    if page is not None:
                        out["messages"] = float(page.evaluate("window.gcsView.snapshot().messages"))
                        out["messages"] -= out.pop("messages_before")
            finally:
                emu.send_signal(signal.SIGINT)
                emu.wait(10)
        finally:
            daemon.send_signal(signal.SIGINT)
            daemon.wait(20)
        records = [json.loads(line) for line in run_log.read_text().splitlines()]
    stats = next(r for r in records if r.get("what") == "daemon stopped")["stats"]
    ticks = [r for r in records if r["kind"] == "tick"]
    out["ticks"] = float(len(ticks))
    out["commanded"] = float(sum(1 for t in ticks if t["commanded_sysids"] == [1, 2, 3]))
    if web:
        out["publish_cpu_s"] = float(stats["web"]["publish_cpu_s"])
        out["published"] = float(stats["web"]["published"])
        out["sent"] = float(stats["web"]["sent"])
        out["dropped"] = float(stats["web"]["dropped"])
    return out


def view_cpu(seconds: float) -> None:
    base = view_run(seconds, web=False)
    view = view_run(seconds, web=True)
    print("(c) the operator's view, 3 aircraft, 10 Hz ATTITUDE + GLOBAL_POSITION_INT each, standoff planner:")
    print(f"    daemon without the view: {base['cpu_percent']:.2f} % of one core over {base['wall_s']:.0f} s "
          f"({base['commanded']:.0f}/{base['ticks']:.0f} ticks commanded)")
    print(f"    daemon with the view and one browser: {view['cpu_percent']:.2f} % of one core over "
          f"{view['wall_s']:.0f} s ({view['commanded']:.0f}/{view['ticks']:.0f} ticks commanded)")
    print(f"    difference (the view's cost): {view['cpu_percent'] - base['cpu_percent']:+.2f} % of one core")
    whole = view["publish_cpu_s"] / max(view["wall_s"], 1.0)
    print(f"    hub's own encode+queue CPU, whole run: {view['publish_cpu_s'] * 1e3:.0f} ms for "
          f"{view['published']:.0f} messages ({view['sent']:.0f} sent, {view['dropped']:.0f} dropped)"
          f"; the browser got {view['messages'] / view['wall_s']:.1f} messages/s in the window"
          f" (~{100 * whole:.2f} % of a core if spread over the window alone)")


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS")


class LockstepAircraft:
    """A scripted ArduPlane-like aircraft for the memory benchmark: answers COMMAND_LONG, switches mode
    on DO_SET_MODE, flies a circle, and reports a camera detection of a fixed target each tick."""

    ORIGIN = (35.7185, -120.7623, 250.0)

    def __init__(self, sysid: int, gcs: tuple[str, int]) -> None:
        self.sysid = sysid
        self.gcs = gcs
        self.codec = MavlinkCodec(sysid, 1)
        self.mode = 10
        self.transport: UdpTransport | None = None

    async def open(self) -> None:
        self.transport = await UdpTransport.open(("127.0.0.1", 0))

    def send(self, msg: object, component: int = 1) -> None:
        assert self.transport is not None
        self.transport.send_to(self.codec.pack(msg, source_component=component), self.gcs)

    async def serve(self) -> None:
        assert self.transport is not None
        while True:
            dg = await self.transport.receive()
            for msg in self.codec.parse(dg.data, dg.source):
                if msg.get_type() == "COMMAND_LONG" and msg.target_system == self.sysid:
                    if msg.command == dialect.MAV_CMD_DO_SET_MODE:
                        self.mode = int(msg.param2)
                    self.send(dialect.MAVLink_command_ack_message(msg.command, dialect.MAV_RESULT_ACCEPTED))

    def emit(self, k: int) -> None:
        lat0, lon0, alt0 = self.ORIGIN
        angle = 0.1 * k + self.sysid
        east, north = 100.0 * math.cos(angle), 100.0 * math.sin(angle)
        lat = lat0 + north / 111_111.0
        lon = lon0 + east / (111_111.0 * math.cos(math.radians(lat0)))
        t_ms = k * 1000
        self.send(dialect.MAVLink_heartbeat_message(1, 3, 129 | 1, self.mode, 4, 3))
        if k % 10 == 0:
            self.send(dialect.MAVLink_home_position_message(
                int(lat0 * 1e7), int(lon0 * 1e7), int(alt0 * 1e3), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
        yaw = math.remainder(angle + math.pi / 2.0, 2.0 * math.pi)
        self.send(dialect.MAVLink_attitude_message(t_ms, 0.2, 0.0, yaw, 0, 0, 0))
        self.send(dialect.MAVLink_global_position_int_message(
            t_ms, int(lat * 1e7), int(lon * 1e7), int((alt0 + 40) * 1e3), 40_000, 1500, 0, 0, 0))
        nan = float("nan")
        self.send(dialect.MAVLink_camera_tracking_geo_status_message(
            dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, int(lat0 * 1e7), int(lon0 * 1e7), alt0,
            nan, nan, nan, nan, nan, nan, 50.0, nan, nan), component=100)


async def memory(ticks: int, senders: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        config = GcsConfig().with_overrides({
            "link": {"listen": ("127.0.0.1:0",), "request_streams": False},
            "planner": {"kind": "standoff", "worker": "thread", "altitudes_m": (40.0, 40.0)},
            "engagement": {"tick_wait_s": 1.0, "detection_wait_s": 0.0},
            "recorder": {"run_log": str(Path(tmp) / "run.jsonl"), "tlog": str(Path(tmp) / "run.tlog")},
        })
        daemon = Daemon(config)
        records = daemon.subscribe_ticks()
        task = asyncio.create_task(daemon.run(), name="daemon")
        async with asyncio.timeout(120):
            await daemon.planner_ready.wait()
        gcs = daemon.local_addresses[0]
        aircraft = [LockstepAircraft(s, gcs) for s in (1, 2)]
        servers = []
        for a in aircraft:
            await a.open()
            servers.append(asyncio.create_task(a.serve(), name=f"aircraft-{a.sysid}"))
        k = 0
        commanded = 0

        async def run_ticks(n: int) -> None:
            nonlocal k, commanded
            for _ in range(n):
                for a in aircraft:
                    a.emit(k)
                async with asyncio.timeout(30):
                    while True:  # lockstep: the daemon's record of this tick before the next
                        rec = await records.get()
                        if rec["k"] >= k:
                            break
                commanded += rec["commanded_sysids"] == [1, 2]
                k += 1

        wall0 = time.monotonic()
        await run_ticks(1000)
        gc.collect()
        rss_1000 = rss_mb()
        await run_ticks(ticks - 1000)
        gc.collect()
        rss_end = rss_mb()
        wall = time.monotonic() - wall0
        print(f"(d) memory, lockstep, 2 aircraft, planner=standoff: {ticks} ticks in {wall:.0f} s wall, "
              f"{commanded} commanded")
        print(f"    VmRSS after 1000 ticks {rss_1000:.1f} MB, after {ticks} ticks {rss_end:.1f} MB: "
              f"{rss_end - rss_1000:+.2f} MB (target within 5 MB)")
        forged = MavlinkCodec(1, 100).pack(dialect.MAVLink_heartbeat_message(30, 8, 0, 0, 4, 3))
        unknown = MavlinkCodec(77, 1).pack(dialect.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3))
        rss_before = rss_mb()
        t0 = time.monotonic()
        for i in range(senders):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                sock.sendto(forged if i % 2 else unknown, gcs)
            if i % 500 == 0:
                await asyncio.sleep(0)  # let the daemon read
        await asyncio.sleep(1.0)
        gc.collect()
        rss_after = rss_mb()
        flood_s = time.monotonic() - t0
        await asyncio.sleep(max(0.0, config.link.link_timeout_s + 1.0 - flood_s))  # conflicts expire
        await run_ticks(1000)
        gc.collect()
        rss_later = rss_mb()
        stats = daemon.stats()
        print(f"    {senders} senders (each its own source port) in {flood_s:.1f} s: VmRSS "
              f"{rss_before:.1f} MB before, {rss_after:.1f} MB just after ({rss_after - rss_before:+.2f}), {rss_later:.1f} MB "
              f"after 1000 more ticks ({rss_later - rss_before:+.2f})")
        routes = stats["link"]["routes"]
        print(f"    datagrams in {stats['transports'][0]['datagrams_in']}, kernel drops "
              f"{stats['transports'][0]['kernel_drops']}, route conflicts {routes['conflicts']}, tick records kept {len(daemon.tick_records)}, events kept {len(daemon.events)}")
        for t in servers:
            t.cancel()
        for a in aircraft:
            assert a.transport is not None
            a.transport.close()
        daemon.request_stop()
        async with asyncio.timeout(30):
            await task


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planner", default="standoff", choices=["standoff", "minmax"])
    ap.add_argument("--worker", default="process", choices=["process", "thread"])
    ap.add_argument("--seconds", type=float, default=60.0, help="vehicle seconds of the latency run")
    ap.add_argument("--cpu-seconds", type=float, default=30.0, help="wall seconds of the CPU measurement")
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--skip-cpu", action="store_true")
    ap.add_argument("--view-seconds", type=float, default=30.0, help="wall seconds of each view measurement")
    ap.add_argument("--skip-view", action="store_true")
    ap.add_argument("--memory", action="store_true", help="run (c) memory (alone: skips (a) and (b))")
    ap.add_argument("--memory-ticks", type=int, default=20_000)
    ap.add_argument("--senders", type=int, default=35_000)
    args = ap.parse_args()
    use_single_thread_blas()
    print(f"machine: {machine()}")
    if args.memory:
        asyncio.run(memory(args.memory_ticks, args.senders))
        print(f"machine after: {machine()}")
        return
    if not args.skip_latency:
        asyncio.run(latency(args.planner, args.worker, args.seconds))
    if not args.skip_cpu:
        cpu(args.planner, args.cpu_seconds)
    if not args.skip_view:
        view_cpu(args.view_seconds)
    print(f"machine after: {machine()}")


if __name__ == "__main__":
    main()
