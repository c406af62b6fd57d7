"""What a router costs: the daemon flying two emulated aircraft directly and through a real MAVProxy
(prints figures; not a test).

For each setup (``direct``: emulator -> daemon; ``mavproxy``: emulator -> ``mavproxy.py --master=udpin
--out=udp --daemon --non-interactive`` -> daemon) the same lockstep run (kinematic airframe, in-process
emulator and daemon, as tests/gcs/test_router_rates.py) is flown and three figures are printed over
the commanded ticks:

- tick latency: the run log's ``latency_s``, wall time from a tick's last telemetry to its first
  setpoint sent, inside the daemon (it includes the wait for the tick's detections, which come
  through the router after the telemetry);
- solve time: the run log's ``solve_time_s``;
- detection lag: from the arrival of a tick's last telemetry (both ATTITUDE and
  GLOBAL_POSITION_INT of the tick's instant, every aircraft) to the arrival of its last detection
  (each camera's CAMERA_TRACKING_GEO_STATUS after that instant's GLOBAL_POSITION_INT), from the
  daemon's .tlog: the part of the tick latency that the daemon spends waiting for packets still in
  the router;
- the daemon's own: tick latency minus detection lag (what the daemon adds, router or not);
- round trip: wall time the emulator holds each engaged tick until its setpoints arrive (telemetry
  out, through the router, daemon, planner, setpoint back through the router): the router's whole
  cost, both ways.

Also: the telemetry rates the daemon received (its ``stats``) and how many times it re-asserted them
against MAVProxy's own stream requests. The machine is shared: the load average is printed.

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_router.py [--seconds 120] [--rtf 1]
        [--planner standoff|minmax] [--setups direct,mavproxy]
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "gcs"))

from emulator_kit import Rig  # the test kit, beside the tests
from mavproxy_kit import mavproxy, mavproxy_script

from autopilot_sim import world


def machine() -> str:
    load = os.getloadavg()
    return f"{os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def summary(name: str, values_ms: list[float]) -> str:
    if not values_ms:
        return f"    {name:12s} (none)"
    mean, median = statistics.fmean(values_ms), statistics.median(values_ms)
    return (
        f"    {name:12s} mean {mean:7.2f} ms  median {median:7.2f} ms"
        f"  p95 {percentile(values_ms, 0.95):7.2f} ms  (n={len(values_ms)})"
    )


def detection_lags_s(tlog: Path, period_ms: int = 1000) -> dict[float, float]:
    """Tick instant [s] -> arrival of its last detection minus arrival of its last telemetry [s]."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    telemetry: dict[int, dict[int, float]] = {}  # instant -> sysid -> last arrival of ATT/GPI
    detection: dict[int, dict[int, float]] = {}  # instant -> sysid -> its detection's arrival
    last_position: dict[int, int] = {}  # sysid -> time_boot_ms of its latest GLOBAL_POSITION_INT
    try:
        for _ in range(5_000_000):
            msg = conn.recv_match()
            if msg is None:
                break
            kind, sysid, arrived = msg.get_type(), msg.get_srcSystem(), float(msg._timestamp)
            if kind in ("ATTITUDE", "GLOBAL_POSITION_INT") and msg.get_srcComponent() == 1:
                t = int(msg.time_boot_ms)
                if kind == "GLOBAL_POSITION_INT":
                    last_position[sysid] = t
                if t % period_ms == 0:
                    telemetry.setdefault(t, {})[sysid] = arrived
            elif kind == "CAMERA_TRACKING_GEO_STATUS" and sysid in last_position:
                t = last_position[sysid]
                if t % period_ms == 0:
                    detection.setdefault(t, {}).setdefault(sysid, arrived)
    finally:
        conn.close()
    return {
        t * 1e-3: max(0.0, max(detection[t].values()) - max(arrivals.values()))
        for t, arrivals in telemetry.items()
        if t in detection and len(arrivals) >= 2
    }


def timed_holds(holds: list[float]) -> Callable[[], None]:
    """Time every lockstep hold of an engaged tick (an aircraft externally steered); returns undo."""
    original = world.Emulator._hold_at_tick

    async def hold(self: world.Emulator) -> None:
        steered = any(s.modes.is_externally_steered for s in self.world.slots)
        t0 = time.monotonic()
        await original(self)
        if steered and self.world.tick_satisfied():
            holds.append(time.monotonic() - t0)

    world.Emulator._hold_at_tick = hold  # type: ignore[method-assign]

    def undo() -> None:
        world.Emulator._hold_at_tick = original  # type: ignore[method-assign]

    return undo


async def fly(setup: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    router: Callable[..., Any] | None = None
    if setup == "mavproxy":
        router = functools.partial(mavproxy, workdir=tmp / "mavproxy")
    # the same command timeout both ways: a round trip through MAVProxy on a loaded host exceeds 0.3 s
    overrides: dict[str, dict[str, Any]] = {
        "planner": {"kind": args.planner},
        "link": {"command_timeout_s": 1.0},
    }
    if args.planner == "minmax":
        overrides["planner"].update({"worker": "process", "altitudes_m": (40.0, 45.0)})
    rig = Rig(
        tmp,
        duration_s=args.seconds,
        real_time_factor=args.rtf,
        wall_limit_s=60.0 + 3.0 * args.seconds,
        router=router,
        daemon_overrides=overrides,
    )
    holds: list[float] = []
    undo = timed_holds(holds)
    try:
        result = await rig.run()
    finally:
        undo()
    ticks = [t for t in result.ticks if t["latency_s"] is not None]
    stats = result.daemon.stats()
    lags = detection_lags_s(tmp / "run.tlog")
    paired = [(t["latency_s"], lags[round(t["t_s"], 3)]) for t in ticks if round(t["t_s"], 3) in lags]
    return {
        "latency_ms": [1e3 * t["latency_s"] for t in ticks],
        "lag_ms": [1e3 * lag for _, lag in paired],
        "own_ms": [1e3 * (lat - lag) for lat, lag in paired],
        "solve_ms": [1e3 * t["solve_time_s"] for t in ticks if t["solve_time_s"] is not None],
        "hold_ms": [1e3 * h for h in holds],
        "rates": stats["telemetry_rates"],
        "wall_s": result.wall_s,
        "commanded": sum(1 for t in result.ticks if t["commanded_sysids"] == [1, 2]),
        "lockstep_timeouts": result.emulator.lockstep_timeouts,
    }


async def main_async(args: argparse.Namespace) -> None:
    print(f"machine: {machine()}")
    results: dict[str, dict[str, Any]] = {}
    for setup in args.setups:
        if setup == "mavproxy" and mavproxy_script() is None:
            print("mavproxy: not installed (pip install MAVProxy), skipped")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            r = await fly(setup, args, Path(tmp))
        results[setup] = r
        print(f"{setup}: {r['commanded']} ticks commanding both aircraft, {r['wall_s']:.1f} s wall, "
              f"{r['lockstep_timeouts']} lockstep timeouts; {machine()}")
        print(summary("tick latency", r["latency_ms"]))
        print(summary("solve time", r["solve_ms"]))
        print(summary("det. lag", r["lag_ms"]))
        print(summary("daemon's own", r["own_ms"]))
        print(summary("round trip", r["hold_ms"]))
        for sysid, streams in r["rates"].items():
            text = ", ".join(
                f"{name} {v['received_hz']:.1f} Hz ({v['reasserts']} re-assertions)"
                for name, v in streams.items()
            )
            print(f"    aircraft {sysid}: {text}")
    if "direct" in results and "mavproxy" in results:
        d, m = results["direct"], results["mavproxy"]
        for key, name in (("latency_ms", "tick latency"), ("lag_ms", "detection lag"),
                          ("own_ms", "the daemon's own latency"), ("hold_ms", "round trip")):
            if d[key] and m[key]:
                extra = statistics.fmean(m[key]) - statistics.fmean(d[key])
                extra_med = statistics.median(m[key]) - statistics.median(d[key])
                print(f"MAVProxy adds {extra:+.2f} ms mean ({extra_med:+.2f} ms median) of {name}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=120.0, help="vehicle seconds per run")
    ap.add_argument("--rtf", type=float, default=1.0, help="emulator real-time factor (1: as flown)")
    ap.add_argument("--planner", default="standoff", choices=["standoff", "minmax"])
    ap.add_argument("--setups", type=lambda s: s.split(","), default=["direct", "mavproxy"])
    args = ap.parse_args()
    run: Callable[[], Awaitable[None]] = functools.partial(main_async, args)
    asyncio.run(run())


if __name__ == "__main__":
    main()
