"""Real-time factor of the emulator in free run ("as fast as possible").

Two aircraft (6-DOF by default), the ground target, both cameras and the full default telemetry
(HEARTBEAT, SYS_STATUS, GPS_RAW_INT, ATTITUDE 10 Hz, GLOBAL_POSITION_INT 10 Hz, VFR_HUD,
EXTENDED_SYS_STATE, camera HEARTBEAT + CAMERA_TRACKING_GEO_STATUS 5 Hz, target HEARTBEAT), real UDP
sockets, and a plain UDP sink in a separate process draining and counting what arrives. Prints the
simulated seconds per wall second. Also prints the core World.step rate without sockets, and the
machine's load average before and after (the figures are only comparable at similar load).

    python benchmarks/bench_autopilot_sim.py [--sim-seconds 120] [--airframe 6dof|kinematic]
        [--nav-noise paper|none]
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import socket
import time
from dataclasses import replace
from multiprocessing.connection import Connection

from autopilot_sim.world import Emulator, EmulatorConfig, NetworkConfig, World


def _sink(port_out: Connection, stop: Connection) -> None:
    """Drain UDP datagrams until told to stop (bounded: at most 10 min); report the count."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    port_out.send(s.getsockname()[1])
    n = 0
    nbytes = 0
    deadline = time.monotonic() + 600.0
    while time.monotonic() < deadline and not stop.poll():
        try:
            data = s.recv(65536)
        except TimeoutError:
            continue
        n += 1
        nbytes += len(data)
    port_out.send((n, nbytes))
    s.close()


async def _run(config: EmulatorConfig) -> tuple[float, float, float, int]:
    emu = Emulator(config)
    t0 = time.perf_counter()
    c0 = time.process_time()
    async with emu:
        await emu.wait_finished()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    sent = sum(link.transport.stats.datagrams_out for link in emu.links)
    return emu.world.time_s, wall, cpu, sent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=120.0)
    ap.add_argument("--airframe", choices=["6dof", "kinematic"], default="6dof")
    ap.add_argument("--nav-noise", choices=["paper", "none"], default="paper")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]

    # Core stepping, no sockets.
    world = World(EmulatorConfig(airframe=args.airframe, nav_noise=args.nav_noise))
    world.initial_output()
    steps = 3000
    t0 = time.process_time()
    n_msgs = 0
    for _ in range(steps):
        n_msgs += len(world.step())
    core = steps * 0.01 / (time.process_time() - t0)
    print(
        f"core World.step (2 x {args.airframe}, messages built, not packed): {core:6.1f}x per CPU second "
        f"({n_msgs / (steps * 0.01):.0f} messages per simulated second)"
    )

    ctx = mp.get_context("spawn")
    port_r, port_w = ctx.Pipe(duplex=False)
    stop_r, stop_w = ctx.Pipe(duplex=False)
    sink = ctx.Process(target=_sink, args=(port_w, stop_r), daemon=True)
    sink.start()
    try:
        port = port_r.recv()
        cfg = EmulatorConfig(
            airframe=args.airframe,
            real_time_factor=None,
            duration_s=args.sim_seconds,
            nav_noise=args.nav_noise,
        )
        cfg = replace(cfg, network=NetworkConfig("127.0.0.1", 0, 0, ("127.0.0.1", port)))
        sim_s, wall_s, cpu_s, sent = asyncio.run(_run(cfg))
        stop_w.send(True)
        received, nbytes = port_r.recv()
    finally:
        sink.join(timeout=5)
        if sink.is_alive():
            sink.terminate()
    print(
        f"free run, UDP to a draining sink: {sim_s:.0f} s simulated in {wall_s:.2f} s wall = "
        f"{sim_s / wall_s:6.1f}x real time ({sim_s / cpu_s:.1f}x per CPU second of the emulator); "
        f"{sent} datagrams sent ({sent / sim_s:.0f} per simulated s), "
        f"{received} received ({nbytes / 1e6:.1f} MB)"
    )
    print(f"1-min load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after (2 cores shared)")


if __name__ == "__main__":
    main()
