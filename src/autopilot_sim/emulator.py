"""The runnable emulator, the asyncio shell around :class:`autopilot_sim.world.World`.

One UDP socket per aircraft and one for the target (``mavlink_io.UdpTransport``, each an
:class:`~autopilot_sim.link.EmulatorLink`), a receive task per socket and a clock task, all in one
TaskGroup. The clock runs free at a requested real-time factor ("as fast as possible" when None) or in
lockstep (docs/INTERFACES.md section 2): messages received between ticks are queued and applied at
the next tick instant, which then holds until every steered aircraft (and an input-taking target) has
answered, or ``lockstep_timeout_s`` of wall time passes.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import time
from collections import deque
from collections.abc import Callable, Hashable
from typing import Any

from autopilot_sim.config import EmulatorConfig
from autopilot_sim.errors import EmulatorStartError
from autopilot_sim.link import EmulatorLink
from autopilot_sim.mavlink._ratelimit import RateLimitedLog
from autopilot_sim.world import World, WorldOutput
from mavlink_io import (
    Address,
    MavlinkCodec,
    MavlinkMessage,
    SigningConfig,
    TransportClosedError,
    UdpTransport,
    signing_key_from_passphrase,
)

__all__ = ["Emulator", "run_emulator"]

_log = logging.getLogger("autopilot_sim.emulator")


class Emulator:
    """The runnable emulator: sockets, receive tasks and the clock in one TaskGroup.

    Use as ``async with Emulator(config) as emu: await emu.wait_finished()`` or with
    :meth:`start` / :meth:`stop`. ``emu.addresses`` gives the bound (host, port) of each aircraft
    (index 0 = sysid 1) and ``emu.target_address`` the target's, useful with ephemeral ports.

    Args:
        config: the run.
        open_transport: async factory binding a datagram transport to an address (default
            ``UdpTransport.open``; tests may pass a ``MemoryNetwork``-backed one).
    """

    def __init__(
        self,
        config: EmulatorConfig,
        *,
        open_transport: Callable[[Address], Any] | None = None,
    ) -> None:
        self.config = config
        self.world = World(config)
        self._open_transport = open_transport or UdpTransport.open
        self._links: list[EmulatorLink] = []
        self._tg: asyncio.TaskGroup | None = None
        self._stop = asyncio.Event()
        self._finished = asyncio.Event()
        self._wake = asyncio.Event()
        self._pending: deque[tuple[int, MavlinkMessage]] = deque(maxlen=10_000)
        self.lockstep_timeouts = 0
        self._reject_log = RateLimitedLog(_log)
        self.wall_start: float | None = None
        self._signing = (
            None
            if config.signing_passphrase is None
            else SigningConfig(signing_key_from_passphrase(config.signing_passphrase), accept_unsigned=False)
        )

    # -- addresses -------------------------------------------------------------------------------
    @property
    def addresses(self) -> list[Address]:
        return [link.transport.local_address for link in self._links[: self.config.n_aircraft]]

    @property
    def target_address(self) -> Address:
        return self._links[self.config.n_aircraft].transport.local_address

    @property
    def links(self) -> list[EmulatorLink]:
        return self._links

    # -- lifecycle -------------------------------------------------------------------------------
    async def __aenter__(self) -> Emulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Bind the sockets, open the truth log and start the receive and clock tasks."""
        cfg = self.config
        net = cfg.network
        try:
            for s in self.world.slots:
                t = await self._open_transport((net.host, net.aircraft_port(s.sysid)))
                codec = MavlinkCodec(s.sysid, 1, signing=self._signing, on_rejected=self._rejected)
                self._links.append(EmulatorLink(f"aircraft {s.sysid}", t, codec, net.gcs))
            t = await self._open_transport((net.host, net.target_port))
            self._links.append(
                EmulatorLink(
                    "target",
                    t,
                    MavlinkCodec(cfg.target.sysid, 1, signing=self._signing, on_rejected=self._rejected),
                    net.gcs,
                )
            )
            if cfg.truth_log is not None:
                self.world.open_truth_log(cfg.truth_log)
        except (OSError, ValueError) as exc:
            self._close_links()
            raise EmulatorStartError(f"cannot start the emulator: {exc}") from exc
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()
        for i, link in enumerate(self._links):
            self._tg.create_task(self._receive_loop(i, link), name=f"autopilot-sim receive {link.name}")
        self._tg.create_task(self._clock_loop(), name="autopilot-sim clock")
        _log.info(
            "emulator started: %d aircraft at %s, target at %s:%d, GCS %s",
            cfg.n_aircraft,
            ", ".join(f"{h}:{p}" for h, p in self.addresses),
            *self.target_address,
            "none" if net.gcs is None else f"{net.gcs[0]}:{net.gcs[1]}",
        )

    def _rejected(self, peer: Hashable, reason: str) -> None:
        """Codec callback: a datagram (or part of it) was dropped (garbage, bad CRC, unsigned...)."""
        self._reject_log.warning(f"{peer}:{reason[:40]}", "dropped input from %s: %s", peer, reason)

    def request_stop(self) -> None:
        """Ask the clock to stop at the next step (safe from signal handlers)."""
        self._stop.set()
        self._wake.set()

    async def wait_finished(self) -> None:
        """Wait until the run ends (duration reached or stop requested)."""
        await self._finished.wait()

    async def stop(self) -> None:
        """Stop the clock, close the sockets, flush and close the truth log."""
        self.request_stop()
        tg, self._tg = self._tg, None
        try:
            if tg is not None:
                await self._finished.wait()
                self._close_links()
                await tg.__aexit__(None, None, None)
        finally:
            self._close_links()
            self.world.close_truth_log()

    def _close_links(self) -> None:
        for link in self._links:
            link.transport.close()

    # -- tasks -----------------------------------------------------------------------------------
    async def _receive_loop(self, index: int, link: EmulatorLink) -> None:
        while True:
            try:
                dgram = await link.transport.receive()
            except TransportClosedError:
                return
            for msg in link.codec.parse(dgram.data, dgram.source):
                link.note_peer(msg.get_srcSystem(), dgram.source)
                if self.config.lockstep_acks and self.config.lockstep:
                    self._pending.append((index, msg))
                    if _is_lockstep_ack(msg):
                        self._wake.set()
                elif self.config.lockstep and not self._holding:
                    self._pending.append((index, msg))
                else:
                    self._deliver(index, msg)

    _holding = False
    #: acknowledged lockstep: the target's link has had an acknowledgement (it holds ticks from then on)
    _target_acked = False
    #: aircraft (slot indices) that entered GUIDED/OFFBOARD at the latest tick (see _hold_at_tick)
    _switching: frozenset[int] = frozenset()

    def _deliver(self, index: int, msg: MavlinkMessage) -> None:
        self._send(self.world.deliver(index, msg))
        self._wake.set()

    def _send(self, outputs: list[WorldOutput]) -> None:
        """Send the messages of one instant: all packed first, then sent back to back with the
        garbage collector held off, so that they leave within microseconds of each other.

        A receiver times a detection, which carries no time, by its arrival after the telemetry of
        the same instant (``gcs.vehicle.arrival_time_ms``). Packing between the sends allocated, and
        a collection that an allocation set off (tens of ms in a large process) put a detection's
        departure that much after its telemetry's.
        """
        if not outputs:
            return
        links = self._links
        packed = [(link, link.pack(comp, m)) for i, comp, m in outputs if (link := links[i]).has_destinations]
        collecting = gc.isenabled()
        gc.disable()
        try:
            for link, data in packed:
                link.send_packed(data)
        finally:
            if collecting:
                gc.enable()

    async def _clock_loop(self) -> None:
        try:
            await self._run_clock()
        except TransportClosedError:
            pass
        finally:
            self.world.close_truth_log()
            self._finished.set()

    async def _run_clock(self) -> None:
        cfg = self.config
        world = self.world
        end_us = None if cfg.duration_s is None else round(cfg.duration_s * 1e6)
        rtf = cfg.real_time_factor
        wall0 = time.monotonic()
        self.wall_start = wall0
        sim0_us = world.time_us
        self._send(world.initial_output())
        # acknowledged lockstep does not hold the first instant: what the GCS sends in answer to it
        # comes before its acknowledgement of the next tick, and acts there
        if cfg.lockstep and not cfg.lockstep_acks and world.is_tick():
            await self._hold_at_tick()
        while not self._stop.is_set():
            if end_us is not None and world.time_us >= end_us:
                break
            pace = self._pace_now()
            if pace != rtf:  # the pacing changed (GCS took or released the clock): restart its schedule
                rtf, wall0, sim0_us = pace, time.monotonic(), world.time_us
            # Free run yields to the event loop every `chunk` steps (about 10 ms of wall time).
            chunk_steps = max(1, round(0.01 * cfg.physics_rate_hz * (rtf if rtf is not None else 1.0)))
            if rtf is None:
                chunk_steps = max(1, round(0.1 * cfg.physics_rate_hz))  # 100 ms sim (~2 ms wall) per yield
            for _ in range(chunk_steps):
                self._send(world.step())
                if cfg.lockstep and world.is_tick():
                    break
                if end_us is not None and world.time_us >= end_us:
                    break
            at_end = end_us is not None and world.time_us >= end_us
            if cfg.lockstep and world.is_tick() and not at_end:
                await self._hold_at_tick()
            if rtf is not None:
                ahead_s = (world.time_us - sim0_us) * 1e-6 / rtf - (time.monotonic() - wall0)
                if ahead_s > 0.0:
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(ahead_s):
                            await self._stop.wait()
                    continue
            await asyncio.sleep(0)

    def _pace_now(self) -> float | None:
        """The real-time factor that applies now (EmulatorConfig.unheld_real_time_factor)."""
        cfg = self.config
        if cfg.lockstep and not cfg.lockstep_acks and cfg.unheld_real_time_factor is not None and (
            self._switching or not self.world.gcs_holds_clock()
        ):
            return cfg.unheld_real_time_factor
        return cfg.real_time_factor

    async def _hold_at_tick(self) -> None:
        """Lockstep: apply queued input, then hold until the tick is answered or the timeout passes."""
        if self.config.lockstep_acks:
            await self._hold_for_acks()
            return
        world = self.world
        self._holding = True
        try:
            steered = {s.index for s in world.slots if s.modes.is_externally_steered}
            while self._pending:
                self._deliver(*self._pending.popleft())
            # switched to GUIDED/OFFBOARD just now: the GCS has not seen the mode yet (tick_satisfied)
            exempt = frozenset(s.index for s in world.slots
                               if s.modes.is_externally_steered and s.index not in steered)
            # ... and until the next tick the GCS is still taking control: pace it as unheld
            self._switching = exempt
            await asyncio.sleep(0)  # let already-arrived datagrams in
            deadline = time.monotonic() + self.config.lockstep_timeout_s
            while not world.tick_satisfied(exempt) and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    self.lockstep_timeouts += 1
                    world.record_event(f"lockstep timeout at tick {world.tick_index}")
                    break
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(remaining):
                        await self._wake.wait()
        finally:
            self._holding = False

    async def _hold_for_acks(self) -> None:
        """Acknowledged lockstep: hold until every aircraft's link (and the target's, once it has had an
        acknowledgement) has one for this tick, then apply each link's messages up to it."""
        world = self.world
        n = self.config.n_aircraft
        need = [s.endpoint.boot_time_ms(world.time_us) for s in world.slots]
        need.append(world.lockstep_time_us // 1000)  # the target: the lockstep clock
        deadline = time.monotonic() + self.config.lockstep_timeout_s
        while True:
            links = set(range(n)) | ({n} if self._target_acked else set())
            done = {i for i, m in self._pending if _is_lockstep_ack(m) and int(m.time_boot_ms) >= need[i]}
            if links <= done or self._stop.is_set():
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self.lockstep_timeouts += 1
                world.record_event(f"lockstep timeout at tick {world.tick_index}")
                done = set(range(n + 1))  # apply everything that came
                break
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await self._wake.wait()
        # each link's messages up to its acknowledgement act now, the later ones at the next tick; a
        # target that does not acknowledge (yet) takes all that came, as in plain lockstep
        later: deque[tuple[int, MavlinkMessage]] = deque(maxlen=self._pending.maxlen)
        acked: set[int] = set()
        for i, m in self._pending:
            if i in acked or (i not in done and i != n):
                later.append((i, m))
            elif _is_lockstep_ack(m):
                self._target_acked = self._target_acked or i == n
                if i in done and int(m.time_boot_ms) >= need[i]:
                    acked.add(i)
            else:
                self._deliver(i, m)
        self._pending = later


def _is_lockstep_ack(msg: MavlinkMessage) -> bool:
    """A GCS's acknowledgement of a lockstep tick (docs/INTERFACES.md section 2)."""
    return bool(msg.get_type() == "NAMED_VALUE_INT" and msg.name == LOCKSTEP_ACK_NAME)


#: NAMED_VALUE_INT name of a GCS's tick acknowledgement (acknowledged lockstep).
LOCKSTEP_ACK_NAME = "LOCKSTEP"


async def run_emulator(
    config: EmulatorConfig, *, on_started: Callable[[Emulator], None] | None = None
) -> Emulator:
    """Run the emulator until its duration ends or it is cancelled; returns it (with its counters)."""
    emu = Emulator(config)
    async with emu:
        if on_started is not None:
            on_started(emu)
        await emu.wait_finished()
    return emu
