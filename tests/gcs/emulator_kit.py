"""Test kit for the daemon against the REAL emulator (autopilot_sim.world.Emulator) over loopback UDP.

- :class:`LossyRelay`: a bounded, loopback-only UDP relay between the emulator and the daemon that drops
  datagrams by rule (random loss, one aircraft's outage, one message type), both directions. Each
  vehicle address gets its own upstream socket, so the daemon still learns one route per aircraft;
  the daemon's replies go back to the vehicle from the relay's listening socket (the emulator's GCS
  address), so the emulator never sees a second GCS.
- :class:`Rig`: daemon (thread worker) + optional relay + an in-process emulator in lockstep with the
  kinematic airframe, so a test can read emulator truth (mode logic, endpoint and codec counters) and
  both JSON Lines logs after the run. ``router`` puts any router process (e.g. a real MAVProxy, see
  mavproxy_kit) between them.

Every loop is bounded (datagram counts, wall-clock timeouts); only 127.0.0.1 is used.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import random
import struct
import time
from collections.abc import Awaitable, Callable
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot_sim.modes import Profile
from autopilot_sim.world import Emulator, EmulatorConfig, NetworkConfig, TargetConfig
from gcs.config import GcsConfig
from gcs.daemon import Daemon
from gcs.planning import PlannerFactory, make_planner
from mavlink_io import Address, TransportClosedError, UdpTransport

LOOPBACK = "127.0.0.1"
ID_ATTITUDE = 30
ID_GLOBAL_POSITION_INT = 33
ID_SET_ATTITUDE_TARGET = 82
ID_CAMERA_TRACKING_GEO_STATUS = 276


@dataclass(frozen=True, slots=True)
class Packet:
    """What the relay knows of one datagram (from its first MAVLink header).

    Attributes:
        up: True for vehicle -> daemon, False for daemon -> vehicle.
        vehicle_sysid: the aircraft (or target) at the vehicle end of this relay link (0: not yet known).
        src_sysid, src_compid, msgid: of the first message in the datagram (-1: not MAVLink).
        vehicle_time_ms: the relay's estimate of vehicle time (latest telemetry time seen) [ms].
    """

    up: bool
    vehicle_sysid: int
    src_sysid: int
    src_compid: int
    msgid: int
    vehicle_time_ms: int


DropRule = Callable[[Packet], bool]


def header(data: bytes) -> tuple[int, int, int, int]:
    """(sysid, compid, msgid, payload offset) of the first MAVLink 1/2 frame, or -1s."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[5], data[6], data[7] | data[8] << 8 | data[9] << 16, 10
    if len(data) >= 6 and data[0] == 0xFE:
        return data[3], data[4], data[5], 6
    return -1, -1, -1, 0


def random_loss(fraction: float, seed: int = 0) -> DropRule:
    rng = random.Random(seed)
    return lambda _p: rng.random() < fraction


def outage(sysid: int, start_ms: int, end_ms: int) -> DropRule:
    """All traffic of one aircraft (both directions) during a window of vehicle time."""
    return lambda p: p.vehicle_sysid == sysid and start_ms <= p.vehicle_time_ms < end_ms


def message_dropout(msgid: int, start_ms: int, end_ms: int) -> DropRule:
    return lambda p: p.msgid == msgid and start_ms <= p.vehicle_time_ms < end_ms


@dataclass(slots=True)
class RelayStats:
    up: int = 0
    down: int = 0
    dropped_up: int = 0
    dropped_down: int = 0
    foreign: int = 0
    dropped_by_msgid: dict[int, int] = field(default_factory=dict)


class LossyRelay:
    """UDP relay vehicle side <-> daemon, dropping datagrams for which ``drop`` says so."""

    MAX_LINKS = 16

    def __init__(self, daemon: Address, drop: DropRule | None = None) -> None:
        self.daemon = daemon
        self.drop = drop
        self.stats = RelayStats()
        self.vehicle_time_ms = 0
        self._listen: UdpTransport | None = None
        self._links: dict[Address, tuple[UdpTransport, list[int]]] = {}
        self._tasks: list[asyncio.Task[None]] = []

    @property
    def address(self) -> Address:
        assert self._listen is not None
        return self._listen.local_address

    async def __aenter__(self) -> LossyRelay:
        self._listen = await UdpTransport.open((LOOPBACK, 0))
        self._tasks.append(asyncio.create_task(self._up_loop(), name="relay-up"))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        if self._listen is not None:
            self._listen.close()
        for sock, _ in self._links.values():
            sock.close()

    def _packet(self, data: bytes, up: bool, vehicle_sysid: int) -> Packet:
        sysid, compid, msgid, off = header(data)
        if up and msgid in (ID_ATTITUDE, ID_GLOBAL_POSITION_INT) and len(data) >= off + 4:
            self.vehicle_time_ms = max(self.vehicle_time_ms, struct.unpack_from("<I", data, off)[0])
        return Packet(up, vehicle_sysid, sysid, compid, msgid, self.vehicle_time_ms)

    def _dropped(self, p: Packet) -> bool:
        if self.drop is None or not self.drop(p):
            return False
        if p.up:
            self.stats.dropped_up += 1
        else:
            self.stats.dropped_down += 1
        self.stats.dropped_by_msgid[p.msgid] = self.stats.dropped_by_msgid.get(p.msgid, 0) + 1
        return True

    async def _up_loop(self) -> None:
        assert self._listen is not None
        while True:
            try:
                dg = await self._listen.receive()
            except TransportClosedError:
                return
            link = self._links.get(dg.source)
            if link is None:
                if len(self._links) >= self.MAX_LINKS:
                    self.stats.foreign += 1
                    continue
                sock = await UdpTransport.open((LOOPBACK, 0))
                link = (sock, [0])
                self._links[dg.source] = link
                self._tasks.append(
                    asyncio.create_task(self._down_loop(dg.source, link), name=f"relay-down-{dg.source[1]}")
                )
            sysid = header(dg.data)[0]
            if link[1][0] == 0 and 0 < sysid < 255:
                link[1][0] = sysid
            self.stats.up += 1
            if not self._dropped(self._packet(dg.data, True, link[1][0])):
                link[0].send_to(dg.data, self.daemon)

    async def _down_loop(self, vehicle: Address, link: tuple[UdpTransport, list[int]]) -> None:
        assert self._listen is not None
        sock, sysid = link
        while True:
            try:
                dg = await sock.receive()
            except TransportClosedError:
                return
            if dg.source != self.daemon:
                self.stats.foreign += 1
                continue
            self.stats.down += 1
            if not self._dropped(self._packet(dg.data, False, sysid[0])):
                self._listen.send_to(dg.data, vehicle)


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@dataclass
class RunResult:
    run: list[dict[str, Any]]
    truth: list[dict[str, Any]]
    emulator: Emulator
    daemon: Daemon
    relay: LossyRelay | None
    wall_s: float

    @property
    def ticks(self) -> list[dict[str, Any]]:
        return [r for r in self.run if r["kind"] == "tick"]

    @property
    def events(self) -> list[dict[str, Any]]:
        return [r for r in self.run if r["kind"] == "event"]

    def truth_aircraft(self, sysid: int) -> list[dict[str, Any]]:
        return [r for r in self.truth if r["kind"] == "aircraft" and r["sysid"] == sysid]

    def emulator_events(self) -> list[dict[str, Any]]:
        return [r for r in self.truth if r["kind"] == "event"]


Scenario = Callable[["Rig"], Awaitable[None]]
#: given the daemon's address, runs a router forwarding to it and yields the address vehicles send to
Router = Callable[[Address], AbstractAsyncContextManager[Address]]


@dataclass
class Rig:
    """Daemon + (relay) + emulator; :meth:`run` flies ``duration_s`` of vehicle time in lockstep."""

    tmp_path: Path
    duration_s: float = 60.0
    n_aircraft: int = 2
    drop: DropRule | None = None
    relay: bool = False
    daemon_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    emulator_options: dict[str, Any] = field(default_factory=dict)
    planner_factory: PlannerFactory = make_planner
    lockstep_timeout_s: float = 0.5
    #: the in-process emulator shares the event loop with the daemon: uncapped, its free-run bursts
    #: (warm-up loiter, nobody holds the clock) overflow the daemon's UDP receive buffer.
    real_time_factor: float | None = 12.0
    #: ... and 5x until the daemon holds the clock (warm-up, engagement): the engagement's wall-time
    #: round trips (mode commands, their retries) then cost vehicle seconds in proportion, so a loaded
    #: host engages at nearly the same vehicle time (at 12x, 13-19 s under three CPU burners).
    unheld_real_time_factor: float | None = 5.0
    wall_limit_s: float = 60.0
    router: Router | None = None

    emu: Emulator | None = None
    daemon: Daemon | None = None
    relay_obj: LossyRelay | None = None

    def _unheld_pace(self) -> float | None:
        """The real-time factor until the daemon holds the clock: never faster than the held one."""
        cap, rtf = self.unheld_real_time_factor, self.real_time_factor
        return rtf if cap is None else cap if rtf is None else min(cap, rtf)

    def vehicle_time_s(self) -> float:
        return 0.0 if self.emu is None else self.emu.world.time_s

    async def wait_vehicle_time(self, t_s: float) -> None:
        deadline = time.monotonic() + self.wall_limit_s
        while self.vehicle_time_s() < t_s:
            if time.monotonic() > deadline:
                raise TimeoutError(f"vehicle time {self.vehicle_time_s():.1f} s never reached {t_s} s")
            await asyncio.sleep(0.005)

    def config(self, port: int = 0) -> GcsConfig:
        base: dict[str, dict[str, Any]] = {
            "link": {"listen": (f"{LOOPBACK}:{port}",), "link_timeout_s": 1.0, "command_timeout_s": 0.3},
            "engagement": {"sysids": tuple(range(1, self.n_aircraft + 1))},
            "planner": {"kind": "standoff", "worker": "thread"},
            "recorder": {
                "run_log": str(self.tmp_path / "run.jsonl"),
                "tlog": str(self.tmp_path / "run.tlog"),
            },
        }
        for section, values in self.daemon_overrides.items():
            base.setdefault(section, {}).update(values)
        return GcsConfig().with_overrides(base)

    async def run(self, scenario: Scenario | None = None) -> RunResult:
        wall0 = time.monotonic()
        daemon = Daemon(self.config(), planner_factory=self.planner_factory)
        self.daemon = daemon
        task = asyncio.create_task(daemon.run(), name="daemon")
        await asyncio.wait_for(daemon.ready.wait(), 10)
        await asyncio.wait_for(daemon.planner_ready.wait(), 120)
        gcs_address = daemon.local_addresses[0]
        async with contextlib.AsyncExitStack() as stack:
            if self.relay:
                self.relay_obj = await stack.enter_async_context(LossyRelay(gcs_address, self.drop))
                gcs_address = self.relay_obj.address
            if self.router is not None:
                gcs_address = await stack.enter_async_context(self.router(gcs_address))
            opts: dict[str, Any] = {
                "n_aircraft": self.n_aircraft,
                "airframe": "kinematic",
                "lockstep": True,
                "lockstep_timeout_s": self.lockstep_timeout_s,
                "real_time_factor": self.real_time_factor,
                "unheld_real_time_factor": self._unheld_pace(),
                "duration_s": self.duration_s,
                "truth_log": self.tmp_path / "truth.jsonl",
                "network": NetworkConfig(LOOPBACK, 0, 0, gcs_address),
                "target": TargetConfig(speed_mps=5.0, heading_deg=90.0, start_time_s=20.0),
                "altitudes_m": (40.0, 45.0, 50.0)[: self.n_aircraft],
                **self.emulator_options,
            }
            if isinstance(opts.get("profile"), str):
                opts["profile"] = Profile(opts["profile"])
            self.emu = Emulator(EmulatorConfig(**opts))
            try:
                await self.emu.start()
                waits = [asyncio.create_task(self.emu.wait_finished(), name="emulator-run")]
                if scenario is not None:
                    waits.append(asyncio.create_task(scenario(self), name="scenario"))
                try:
                    await asyncio.wait_for(asyncio.gather(*waits), self.wall_limit_s)
                finally:
                    for w in waits:
                        w.cancel()
                if task.done():  # surface the daemon's own error, if any
                    await task
                    raise AssertionError("the daemon stopped during the run")
            finally:
                try:
                    await asyncio.wait_for(self.emu.stop(), 10)
                finally:
                    daemon.request_stop()
                    await asyncio.wait_for(task, 10)
        return RunResult(
            read_jsonl(self.tmp_path / "run.jsonl"),
            read_jsonl(self.tmp_path / "truth.jsonl"),
            self.emu,
            daemon,
            self.relay_obj,
            time.monotonic() - wall0,
        )
