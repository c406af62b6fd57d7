"""The daemon: one asyncio.TaskGroup owning the links, the tracker tick loop, the planner worker, the
MQTT bridge and the recorders. The decisions live in :class:`gcs.tracker.TrackerCore`; this module is
the imperative shell that executes them and writes each tick's record (:class:`gcs.tick_record.
TickRecord`, to which it adds only the latency it measures) to the run log, the listeners and MQTT.

Tasks (all named): ``rx-<i>`` per endpoint, ``gcs-heartbeat``, ``link-monitor``, ``tracker``, ``mqtt``,
``stop-watch``, and short-lived ``streams-<sysid>`` / ``take-control-<sysid>`` / ``release-<sysid>``.
SIGINT/SIGTERM (or :meth:`Daemon.request_stop`) stop the setpoints first, then cancel the tasks,
flush the logs and close the sockets; the aircraft return to their own loiter when setpoints stop.
SIGUSR1 / SIGUSR2 are the operator's ``engage`` / ``disengage`` from the command line (as the MQTT
``command`` topic), e.g. ``kill -USR1 <pid>``.

Time: each aircraft's times are on its own boot clock; :class:`gcs.clock_sync.ClockSync` estimates
their offsets against the reference timeline (the first configured aircraft's clock), on which ticks
are detected, staleness and detection ages are judged and the run log's ``t_s`` is written; each
setpoint is stamped with its tick's instant on the receiving aircraft's own clock.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
import signal
import time
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any

from gcs.authority import RouteEvent, RouteTable, pins_from
from gcs.clock_sync import ClockEvent, ClockSync
from gcs.config import GcsConfig
from gcs.detections import Detection
from gcs.errors import CommandError, PlannerWorkerError
from gcs.link import STREAMED_MESSAGE_IDS, MavlinkLink, signing_config_from
from gcs.mqtt import MqttBridge, status_payload
from gcs.planning import PlannerFactory, PlannerSpec, PlannerWorker, make_planner
from gcs.recorder import RunLog, TlogWriter, jsonable
from gcs.safety import safe_roll_command
from gcs.setpoints import (
    SetpointStreamer,
    attitude_setpoint,
    guided_reposition,
    lockstep_ack,
    target_acceleration_setpoint,
)
from gcs.telemetry_rates import TelemetryRateMonitor, Verdict
from gcs.tick_record import TickRecord
from gcs.tracker import Event, TickActions, TickClock, TrackerCore, ends_engagement, telemetry_time_ms
from gcs.vehicle import CAMERA_COMPONENT, REBOOT_JUMP_MS, VehicleState, reduce
from mavlink_io import (
    Address,
    DatagramTransport,
    MavlinkCodec,
    MavlinkMessage,
    UdpTransport,
    dialect,
    parse_address,
)
from planner import PlanResult, PlanStatus

if TYPE_CHECKING:
    from gcs.web.live import LiveView

__all__ = ["Daemon", "EndpointOpener"]

log = logging.getLogger("gcs.daemon")

EndpointOpener = Callable[[Address], Awaitable[DatagramTransport]]

#: tick and event records kept in memory (Daemon.tick_records, Daemon.events); the run log has all.
RECENT_TICKS = 100
RECENT_EVENTS = 1000
#: operator commands from the command line: ``kill -USR1 <pid>`` engages, ``-USR2`` disengages.
OPERATOR_SIGNALS = {signal.SIGUSR1: "engage", signal.SIGUSR2: "disengage"}
#: events held until the run log's meta line (the first tick); beyond, the oldest are dropped.
EARLY_EVENTS = 1000
#: VFR_HUD (airspeed) stream interval requested from every aircraft [us] (4 Hz).
VFR_HUD_INTERVAL_US = 250_000.0


async def _open_udp(address: Address) -> DatagramTransport:
    return await UdpTransport.open(address)


class _ShutdownRequestedError(Exception):
    """Raised inside the task group to end it in order."""


class Daemon:
    """The ground-control daemon for the configured aircraft.

    Args:
        config: validated configuration.
        planner_factory: builds planners in the worker (tests inject fakes).
        open_endpoint: opens a datagram endpoint (UDP by default; a MemoryNetwork in unit tests).
    """

    def __init__(
        self,
        config: GcsConfig,
        *,
        planner_factory: PlannerFactory = make_planner,
        open_endpoint: EndpointOpener = _open_udp,
    ) -> None:
        self.config = config
        self.core = TrackerCore(config)
        self.sysids = tuple(config.engagement.sysids)
        self.vehicles: dict[int, VehicleState] = {s: VehicleState(s) for s in self.sysids}
        self.target_heard_s = -float("inf")
        self.clock = TickClock(config.planner.sample_period_s, config.engagement.tick_wait_s)
        self.clocks = ClockSync(self.sysids, reboot_jump_ms=REBOOT_JUMP_MS)
        self._clock_timer: asyncio.TimerHandle | None = None
        self._last_sent_wall: dict[int, float] = {}
        self.streamer = SetpointStreamer(config.setpoints.rate_hz)
        #: received rates of the requested streams; lowered ones are re-asserted (gcs.telemetry_rates)
        self.rates = TelemetryRateMonitor(
            self.sysids, dict.fromkeys(STREAMED_MESSAGE_IDS, config.link.telemetry_rate_hz)
        )
        self.worker = PlannerWorker(planner_factory, config.planner.worker)
        if open_endpoint is _open_udp:  # the configured burst-sized receive buffer
            rcvbuf = config.link.receive_buffer_bytes

            async def open_udp(address: Address) -> DatagramTransport:
                return await UdpTransport.open(address, receive_buffer_bytes=rcvbuf)

            open_endpoint = open_udp
        self._open_endpoint = open_endpoint
        #: per endpoint: (kernel drops last reported, wall time of that report)
        self._drops_reported: dict[int, tuple[int, float]] = {}
        #: connect endpoints, and per endpoint (datagrams in, wall time they last changed, warned)
        self._connect_endpoints: list[int] = []
        self._peer_heard: dict[int, tuple[int, float, bool]] = {}
        self.link: MavlinkLink | None = None
        self.tlog: TlogWriter | None = None
        self.run_log: RunLog | None = None
        self.mqtt: MqttBridge | None = None
        self.web: LiveView | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._stop = asyncio.Event()
        # ticks wait in order with a snapshot of the vehicle states at their instant, so a slow solve
        # does not break the consecutive-sample window of the estimator (bounded: drop the oldest)
        self._ticks: asyncio.Queue[tuple[int, int, float, dict[int, VehicleState], str]] = asyncio.Queue(
            maxsize=8
        )
        self._detection_arrived = asyncio.Event()
        self._heartbeat_seen: dict[int, asyncio.Event] = {s: asyncio.Event() for s in self.sysids}
        self._home_seen: dict[int, asyncio.Event] = {s: asyncio.Event() for s in self.sysids}
        #: set while the tracker waits for a tick (not planning one): what a shutdown waits for
        self._between_ticks = asyncio.Event()
        self._between_ticks.set()
        self._tick_wall: dict[int, float] = {}
        self._latency_pending: dict[int, float] = {}
        self._meta_written = False
        #: (kind, team, params) of the planner the run log's latest meta record describes
        self._meta_planner: tuple[str, tuple[int, ...], Any] | None = None
        # bounded: the run log keeps the whole history, memory keeps only the latest records (for
        # tests and tools; a day at 1 Hz would otherwise hold ~90 000 tick records)
        self._early_events: collections.deque[dict[str, Any]] = collections.deque(maxlen=EARLY_EVENTS)
        self.ticks_dropped = 0
        #: the latest event records (oldest dropped beyond RECENT_EVENTS).
        self.events: collections.deque[dict[str, Any]] = collections.deque(maxlen=RECENT_EVENTS)
        #: the latest tick records in their run-log form (TickRecord.log_fields; oldest dropped beyond
        #: RECENT_TICKS).
        self.tick_records: collections.deque[dict[str, Any]] = collections.deque(maxlen=RECENT_TICKS)
        #: ticks that waited detection_wait_s for a due detection that did not come
        self.detection_waits_timed_out = 0
        #: aircraft with a DO_REPOSITION in flight, and the repositions accepted / not
        self._repositioning: set[int] = set()
        self._loiter_point: dict[int, tuple[float, float, float]] = {}
        self.repositions = {"accepted": 0, "failed": 0}
        self._tick_listeners: list[asyncio.Queue[dict[str, Any]]] = []
        self._event_listeners: list[asyncio.Queue[dict[str, Any]]] = []
        self.ready = asyncio.Event()
        #: set once the start-up builds are done (every team size; see _prebuild).
        self.planner_ready = asyncio.Event()
        # build keys (gcs.planning.PlannerSpec.build_key) loaded in the worker / being built, and
        # those whose first step after a build must reset the planner (ticks went by unplanned)
        self._built: set[tuple[object, ...]] = set()
        self._building: set[tuple[object, ...]] = set()
        self._reset_pending: set[tuple[object, ...]] = set()
        self.local_addresses: list[Address] = []
        self.setpoints_sent = 0

    # -- public ----------------------------------------------------------------------------------
    def request_stop(self) -> None:
        self._stop.set()

    def subscribe_ticks(self) -> asyncio.Queue[dict[str, Any]]:
        """A queue receiving every tick record in its run-log form (for tests and tools)."""
        q: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._tick_listeners.append(q)
        return q

    def subscribe_events(self) -> asyncio.Queue[dict[str, Any]]:
        """A queue receiving every event record."""
        q: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._event_listeners.append(q)
        return q

    def operator_command(self, command: str) -> None:
        events = self.core.operator_command(command)
        for ev in events:
            self._event(ev)
        if ends_engagement(events):
            self._release_all()

    def stats(self) -> dict[str, Any]:
        link = self.link
        for t in link.endpoints if link else ():
            t.poll_kernel_stats()
        return {
            "codec": dataclasses.asdict(link.codec.stats) if link else {},
            "link": {k: v for k, v in dataclasses.asdict(link.stats).items() if k != "unknown_systems"}
            if link
            else {},
            "transports": [dataclasses.asdict(t.stats) for t in link.endpoints] if link else [],
            "vehicle_rejected": {s: v.rejected for s, v in self.vehicles.items()},
            "mqtt": dataclasses.asdict(self.mqtt.stats) if self.mqtt else {},
            "web": dataclasses.asdict(self.web.hub.stats) if self.web else {},
            "ticks_dropped": self.ticks_dropped,
            "detection_waits_timed_out": self.detection_waits_timed_out,
            "repositions": dict(self.repositions),
            "setpoints_sent": self.setpoints_sent,
            "telemetry_rates": self.rates.stats(),
            "clock": {
                "offsets_ms": self.clocks.offsets(),
                "sources": {s: self.clocks.source(s) for s in self.sysids},
                "reboots": {s: self.clocks.reboots(s) for s in self.sysids},
                "ignored_times": self.clocks.ignored,
                "ticks_by_telemetry": self.clock.by_telemetry,
                "ticks_by_wall": self.clock.by_wall,
            },
        }

    # -- lifecycle -------------------------------------------------------------------------------
    async def run(self, *, install_signal_handlers: bool = False) -> None:
        """Run until :meth:`request_stop` (or SIGINT/SIGTERM when installed)."""
        cfg = self.config
        endpoints: list[DatagramTransport] = []
        peers: list[tuple[int, Address]] = []
        try:
            for text in cfg.link.listen:
                endpoints.append(await self._open_endpoint(parse_address(text)))
            for text in cfg.link.connect:
                peer = parse_address(text)
                bind_host = "127.0.0.1" if peer[0] in ("127.0.0.1", "localhost") else "0.0.0.0"
                endpoints.append(await self._open_endpoint((bind_host, 0)))
                peers.append((len(endpoints) - 1, peer))
        except BaseException:
            for t in endpoints:
                t.close()
            raise
        self.local_addresses = [t.local_address for t in endpoints]
        signing = signing_config_from(
            cfg.link.signing_passphrase,
            cfg.link.signing_key_hex,
            cfg.link.signing_link_id,
            cfg.link.signing_required,
        )
        codec = MavlinkCodec(
            cfg.link.gcs_sysid, cfg.link.gcs_compid, signing=signing, on_rejected=self._on_rejected
        )
        if cfg.recorder.tlog:
            self.tlog = TlogWriter(cfg.recorder.tlog)
        if cfg.recorder.run_log:
            self.run_log = RunLog(cfg.recorder.run_log)
        for log_file in (self.tlog, self.run_log):
            if log_file is not None and log_file.rotated is not None:
                self._event(Event("info", "previous run's log rotated", {"to": str(log_file.rotated)}))
        self._connect_endpoints = [i for i, _ in peers]
        known = (*self.sysids, cfg.engagement.target_sysid)
        self.link = MavlinkLink(
            endpoints,
            codec,
            known,
            self._on_message,
            connect_peers=peers,
            on_packet=self.tlog.write if self.tlog else None,
            route_table=RouteTable(cfg.link.link_timeout_s, pins_from(cfg.link.pinned_addresses)),
            on_route_event=self._on_route_event,
        )
        if cfg.mqtt.enabled:
            self.mqtt = MqttBridge(cfg.mqtt, self._on_mqtt_detection, self.operator_command)
        if cfg.web.enabled:
            from gcs.web.live import LiveView  # aiohttp is imported only when the view is on

            self.web = LiveView(self, cfg.web)
            try:
                await self.web.start()
            except BaseException:
                self._shutdown_io()
                raise
        loop = asyncio.get_running_loop()
        if install_signal_handlers:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, self.request_stop)
            for sig, command in OPERATOR_SIGNALS.items():
                loop.add_signal_handler(sig, self.operator_command, command)
        self._event(
            Event("info", "daemon started", {"listen": [f"{h}:{p}" for h, p in self.local_addresses]})
        )
        try:
            async with asyncio.TaskGroup() as tg:
                self._tg = tg
                for i in range(len(endpoints)):
                    tg.create_task(self.link.receive_forever(i), name=f"rx-{i}")
                tg.create_task(self.link.heartbeat_forever(cfg.link.heartbeat_period_s), name="gcs-heartbeat")
                tg.create_task(self._monitor(), name="link-monitor")
                tg.create_task(self._setpoint_keepalive(), name="setpoint-keepalive")
                tg.create_task(self._tracker(), name="tracker")
                if self.mqtt is not None:
                    tg.create_task(self.mqtt.run(), name="mqtt")
                if self.web is not None:
                    tg.create_task(self.web.run(), name="web")
                tg.create_task(self._stop_watch(), name="stop-watch")
                tg.create_task(self._prebuild(), name="planner-prebuild")
                self.ready.set()
        except* _ShutdownRequestedError:
            pass
        finally:
            self._tg = None
            if self._clock_timer is not None:
                self._clock_timer.cancel()
                self._clock_timer = None
            self._shutdown_io()
            if self.web is not None:
                await self.web.close()
            if install_signal_handlers:
                for sig in (signal.SIGINT, signal.SIGTERM, *OPERATOR_SIGNALS):
                    loop.remove_signal_handler(sig)

    async def _prebuild(self) -> None:
        """Build the planners at start-up, before the first tick needs them: one per team size the
        configuration can fly (TrackerCore.prebuild_specs; altitudes, airspeeds and weights are
        runtime values of a build, so these cover every team and every value telemetry gives). The
        full team's is built in the worker itself (nothing can be flying before it exists), the
        others off the worker (PlannerWorker.build) and then loaded into it, so the worker keeps
        stepping the full team meanwhile; compiled code is cached on disk, so a restart only loads
        it. ``planner_ready`` is set when all are done. Ticks never wait for this: a tick whose
        planner is not loaded yet is not planned (see _tracker)."""
        t0 = time.monotonic()
        specs = self.core.prebuild_specs()
        for spec in specs:
            self._building.add(spec.build_key)
        for i, spec in enumerate(specs):
            await self._build(spec, "start-up", off_worker=i > 0)
        if not self._building:
            self.worker.close_builder()  # (a build needed later starts a new one)
        self._event(
            Event("info", "planners built", {"teams": len(specs), "build_s": time.monotonic() - t0})
        )
        self.planner_ready.set()

    async def _build(self, spec: PlannerSpec, why: str, off_worker: bool = True) -> None:
        """Build ``spec``'s planner off the worker (or in it: ``off_worker`` False), then load it into
        the worker; an event."""
        key = spec.build_key
        self._building.add(key)
        t0 = time.monotonic()
        try:
            if off_worker:
                await self.worker.build(spec)
            t1 = time.monotonic()
            await self.worker.prepare(spec)
            self._event(
                Event(
                    "info",
                    "planner built",
                    {
                        "n_aircraft": spec.params.n_aircraft,
                        "why": why,
                        "in_worker": not off_worker,
                        "build_s": t1 - t0,
                        "load_s": time.monotonic() - t1,
                    },
                )
            )
        except PlannerWorkerError as exc:
            # the steps go to the worker anyway: they fail there (FAILED results, failure counter)
            self._event(Event("error", "planner build failed", {"error": str(exc)}))
        finally:
            self._building.discard(key)
            self._built.add(key)

    def _planner_loaded(self, spec: PlannerSpec) -> bool:
        """True if the worker has ``spec``'s build; otherwise start it off the tick path (once, with
        an event) and return False: the tick is not planned and the planner resets when it is loaded."""
        key = spec.build_key
        if key in self._built:
            return True
        self._reset_pending.add(key)
        if key not in self._building:
            self._building.add(key)
            self._event(
                Event(
                    "warning",
                    "planner not built for this team size: building off the tick path, ticks go on unplanned",
                    {"n_aircraft": spec.params.n_aircraft},
                )
            )
            self._spawn(self._build(spec, "tick"), f"planner-build-{spec.params.n_aircraft}")
        return False
    async def _stop_watch(self) -> None:
        await self._stop.wait()
        # setpoints stop first: nothing is sent after this point except by the closing code
        self.streamer.stop_all()
        self._event(Event("info", "shutdown requested: setpoints stopped"))
        # a tick the planner is solving is finished and recorded (nothing is sent for it any more),
        # so every planner call has its tick record; bounded by the solve budget
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(self.config.planner.time_budget_s + 2.0):
                await self._between_ticks.wait()
        raise _ShutdownRequestedError

    def _shutdown_io(self) -> None:
        self.streamer.stop_all()
        if self.mqtt is not None:
            self.mqtt.publish("status", {"status": "offline"}, retain=True)
        self.worker.close()
        if self.run_log is not None:
            self._event(Event("info", "daemon stopped", {"stats": self.stats()}))
            for early in self._early_events:
                self.run_log.write(early)
            self.run_log.close()
        if self.tlog is not None:
            self.tlog.close()
        if self.link is not None:
            self.link.close()

    def _spawn(self, coro: Awaitable[Any], name: str) -> None:
        if self._tg is None or self._stop.is_set():
            if asyncio.iscoroutine(coro):
                coro.close()
            return
        self._tg.create_task(self._guard(coro, name), name=name)

    async def _guard(self, coro: Awaitable[Any], name: str) -> None:
        try:
            await coro
        except (CommandError, OSError) as exc:
            log.warning("%s failed: %s", name, exc)

    # -- events and records ----------------------------------------------------------------------
    def _vehicle_time_s(self) -> float | None:
        """The latest telemetry time on the reference timeline [s]."""
        times = [
            t
            for t in (self.clocks.to_reference(s, v.time_boot_ms) for s, v in self.vehicles.items())
            if t is not None
        ]
        return max(times) * 1e-3 if times else None

    def _clock_events(self, events: list[ClockEvent]) -> None:
        for ev in events:
            self._event(Event(ev.level, ev.what, ev.extra))

    def _event(self, ev: Event) -> None:
        record = {
            "kind": "event",
            "t_s": self._vehicle_time_s(),
            "wall_time": time.time(),
            "level": ev.level,
            "what": ev.what,
            **ev.extra,
        }
        self.events.append(record)
        for q in self._event_listeners:
            q.put_nowait(record)
        level = {"info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}.get(
            ev.level, logging.INFO
        )
        log.log(level, "%s %s", ev.what, ev.extra or "", extra={"event": ev.what})
        if self.run_log is not None:
            if self._meta_written:
                self.run_log.event(record["t_s"], ev.level, ev.what, **ev.extra)
            else:  # the meta line comes first (docs/INTERFACES.md section 4): hold events until then
                self._early_events.append(record)
        if self.mqtt is not None and ev.level != "info":
            self.mqtt.publish("events", record)

    def _on_route_event(self, ev: RouteEvent) -> None:
        self._event(Event(ev.level, ev.what, dict(ev.extra)))

    def _on_rejected(self, peer: Any, reason: str) -> None:
        log.debug("dropped datagram from %s: %s", peer, reason)

    # -- inbound ---------------------------------------------------------------------------------
    def _on_mqtt_detection(self, det: Detection) -> None:
        if not self.core.on_mqtt_detection(det):
            log.warning("MQTT detection from unknown aircraft %d ignored", det.sysid)
            return
        self._detection_arrived.set()

    def _on_message(self, msg: MavlinkMessage, now: float) -> None:
        """One message, whose datagram reached the socket at ``now`` (time.monotonic: the kernel's
        stamp, so a busy daemon that reads late still times telemetry and detections as they came)."""
        sysid = msg.get_srcSystem()
        if sysid == self.config.engagement.target_sysid:
            self.target_heard_s = now
            return
        old = self.vehicles[sysid]
        vs = reduce(old, msg, now)
        self.vehicles[sysid] = vs
        if vs.rejected != old.rejected:
            log.warning("system %d: rejected %s: %s", sysid, msg.get_type(), vs.last_rejection)
        kind = msg.get_type()
        component = msg.get_srcComponent()
        connected = self.core.on_heard(sysid, component)
        if connected is not None:
            self._event(connected)
            if self.config.link.request_streams:
                self._spawn(self._request_streams(sysid), f"streams-{sysid}")
        if component == 1 and vs.time_boot_ms is not None:
            self._watch_rates(sysid, msg.get_msgId(), vs.time_boot_ms)
        if component == CAMERA_COMPONENT:
            if vs.detection is not old.detection:
                self._detection_arrived.set()
            return
        if kind == "HEARTBEAT" and vs.heartbeat is not old.heartbeat:
            self._heartbeat_seen[sysid].set()
            ev = self.core.on_heartbeat(vs)
            if ev is not None:
                self.streamer.stop(sysid)
                self._event(ev)
        elif kind == "HOME_POSITION" and vs.home is not None:
            self._home_seen[sysid].set()
            ev = self.core.learn_origin(self.vehicles)
            if ev is not None:
                self._event(ev)
        elif kind in ("ATTITUDE", "GLOBAL_POSITION_INT"):
            new, before = (vs.attitude, old.attitude) if kind == "ATTITUDE" else (vs.position, old.position)
            if new is not None and new is not before:  # accepted (not a rejected or out-of-order copy)
                boots = self.clocks.reboots(sysid)
                self._clock_events(self.clocks.observe_telemetry(sysid, new.time_boot_ms, now))
                if self.clocks.reboots(sysid) != boots:
                    self._on_reboot(sysid)
            self._on_telemetry(sysid, vs, now)
        elif kind == "SYSTEM_TIME" and component == 1:
            self._clock_events(
                self.clocks.observe_system_time(sysid, int(msg.time_unix_usec), int(msg.time_boot_ms), now)
            )

    def _watch_rates(self, sysid: int, msg_id: int, time_boot_ms: int) -> None:
        """Count the message on the aircraft's clock; when a stream is found lowered (another GCS, a
        router's own stream requests: see gcs.telemetry_rates) re-assert them all, with an event."""
        self.rates.observe(sysid, msg_id, time_boot_ms)
        lowered = False
        for verdict in self.rates.judge(sysid):
            self._event(Event(*verdict.describe()))
            lowered = lowered or verdict.verdict is Verdict.REASSERT
        if lowered:  # another party's request changes the streams together: re-assert every one
            self.rates.asserted(sysid, time_boot_ms)
            self._spawn(self._reassert_streams(sysid), f"streams-reassert-{sysid}")

    async def _reassert_streams(self, sysid: int) -> None:
        interval_us = 1e6 / self.config.link.telemetry_rate_hz
        for msg_id in STREAMED_MESSAGE_IDS:
            await self._request(sysid, dialect.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us),
                                "stream re-assertion")

    def _on_reboot(self, sysid: int) -> None:
        """An aircraft's clock restarted (gcs.clock_sync: a new boot session): its setpoints stop at once
        (they were stamped on its old clock), its share of the estimation window is dropped (the others
        are re-planned at the next tick), and the authority policy decides on its re-engagement
        (safety.reengage_after_reboot)."""
        self.streamer.stop(sysid)
        for ev in self.core.on_new_boot_session(sysid):
            self._event(ev)

    def _on_telemetry(self, sysid: int, vs: VehicleState, now: float) -> None:
        t = vs.time_boot_ms
        if t is not None:
            due = self.streamer.due(sysid, t)
            if due is not None:
                self._send_setpoint(sysid, due[0], due[1])
        self._update_clock(now)

    def _update_clock(self, now: float) -> None:
        """Tick detection (see TickClock); arms a wall-clock timer when some aircraft lag."""
        if self.core.frame is None:  # no ticks yet: acknowledge the telemetry's instants (once the
            if self.config.link.lockstep_acks:  # tasks it woke have sent, hence call_soon)
                asyncio.get_running_loop().call_soon(self._acknowledge, None, -1)
            return
        timeout = self.config.link.link_timeout_s
        live = [v for v in self.vehicles.values() if v.connected(now, timeout)]
        ref = self.clocks.to_reference
        times = [t for t in (ref(v.sysid, telemetry_time_ms(v)) for v in live) if t is not None]
        latest = [t for t in (ref(v.sysid, v.time_boot_ms) for v in live) if t is not None]
        restarts = self.clock.restarts
        k = self.clock.update(times, now, latest)
        if self.clock.restarts != restarts:
            self.core.on_timeline_restart()
            self._event(Event("warning", "reference timeline went back (reboot): tick count restarted",
                              {"k": k}))
        if k is None:
            pending = self.clock.pending_since_s
            if pending is not None and self._clock_timer is None and not self._stop.is_set():
                delay = max(0.0, pending + self.clock.wait_s - now) + 1e-3
                self._clock_timer = asyncio.get_running_loop().call_later(delay, self._on_clock_timer)
            return
        if self._clock_timer is not None:
            self._clock_timer.cancel()
            self._clock_timer = None
        t_ms = round(k * self.clock.period_ms)
        if self._ticks.full():
            self._ticks.get_nowait()
            self.ticks_dropped += 1
        self._ticks.put_nowait((k, t_ms, now, dict(self.vehicles), self.clock.last_trigger))

    def _on_clock_timer(self) -> None:
        self._clock_timer = None
        self._update_clock(time.monotonic())

    async def _setpoint_keepalive(self) -> None:
        """Repeat each streamed setpoint on the wall clock when the vehicle-time schedule has not sent
        it for a period (its telemetry is lost or its clock is held in lockstep): ArduPlane drops a
        forced axis 3 s after the last message, whether or not we hear the aircraft."""
        period = 1.0 / self.config.setpoints.rate_hz
        while True:
            await asyncio.sleep(period / 2.0)
            now = time.monotonic()
            for s in self.streamer.sysids:
                cmd = self.streamer.command(s)
                if cmd is not None and now - self._last_sent_wall.get(s, -float("inf")) >= period:
                    self._send_setpoint(s, cmd[0], cmd[1])

    async def _request_streams(self, sysid: int) -> None:
        """SET_MESSAGE_INTERVAL for each message we use, then HOME_POSITION until it arrives, then
        SYSTEM_TIME at 1 Hz and VFR_HUD at 4 Hz (GPS time: the exact boot-clock offset, see
        gcs.clock_sync; the airspeed, see gcs.airspeed), asked last so that nothing waits for them:
        refused or unanswered, they leave the telemetry method and the orbit fit respectively.

        Each request stands alone (a lost ACK for one must not cancel the others) and the HOME request
        is repeated (bounded) because the origin, and so every tick, waits for it."""
        assert self.link is not None
        interval_us = 1e6 / self.config.link.telemetry_rate_hz
        for msg_id in STREAMED_MESSAGE_IDS:
            await self._request(sysid, dialect.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us), "stream")
        self.rates.asserted(sysid, self.vehicles[sysid].time_boot_ms)  # judged from here on
        for _ in range(30):
            if self.vehicles[sysid].home is not None or self.core.frame is not None:
                break
            await self._request(sysid, dialect.MAV_CMD_REQUEST_MESSAGE,
                                (dialect.MAVLINK_MSG_ID_HOME_POSITION,), "HOME_POSITION")
            with contextlib.suppress(TimeoutError):  # it follows the ACK: go on as soon as it is here
                async with asyncio.timeout(0.5):
                    await self._home_seen[sysid].wait()
        await self._request(sysid, dialect.MAV_CMD_SET_MESSAGE_INTERVAL,
                            (dialect.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6), "SYSTEM_TIME stream", logging.INFO)
        # the airspeed the planner uses (gcs.airspeed), needed only at the first plan, so asked last
        await self._request(sysid, dialect.MAV_CMD_SET_MESSAGE_INTERVAL,
                            (dialect.MAVLINK_MSG_ID_VFR_HUD, VFR_HUD_INTERVAL_US), "VFR_HUD stream")

    async def _request(self, sysid: int, command: int, params: tuple[float, ...], what: str,
                       level: int = logging.WARNING) -> None:
        """One COMMAND_LONG with the link's timeout and retries; a failure is logged, not raised."""
        assert self.link is not None
        lc = self.config.link
        try:
            await self.link.command_long(sysid, command, params, timeout_s=lc.command_timeout_s,
                                         retries=lc.command_retries)
        except CommandError as exc:
            log.log(level, "system %d: %s request failed: %s", sysid, what, exc)

    # -- monitor ---------------------------------------------------------------------------------
    async def _monitor(self) -> None:
        """Wall-clock housekeeping at 2 Hz: link loss/recovery, flushing, status."""
        timeout = self.config.link.link_timeout_s
        while True:
            await asyncio.sleep(0.5)
            now = time.monotonic()
            if self.link is not None:
                self.link.expire_routes()
                self._report_kernel_drops(now)
                self._watch_connect_peers(now, timeout)
            for s, lost in self.core.links_lost(self.vehicles, now):
                self.streamer.stop(s)
                self._event(lost)
            if self.tlog is not None:
                self.tlog.flush()
            if self.run_log is not None:
                self.run_log.flush()
            if self.mqtt is not None:
                status = status_payload(self.core.phase.value, self.core.authority, self.core.connected)
                self.mqtt.publish("status", status, retain=True)

    def _watch_connect_peers(self, now: float, timeout_s: float) -> None:
        """A warning event when a ``connect`` peer has sent nothing for ``link_timeout_s`` (once per
        silence; an info event when it answers again)."""
        assert self.link is not None
        for i in self._connect_endpoints:
            t = self.link.endpoints[i]
            count = t.stats.datagrams_in
            last_count, since, warned = self._peer_heard.setdefault(i, (count, now, False))
            peer = next(f"{h}:{p}" for e, (h, p) in self.link.connect_peers if e == i)
            if count != last_count:
                if warned:
                    self._event(Event("info", "connect peer answering", {"peer": peer}))
                self._peer_heard[i] = (count, now, False)
            elif not warned and now - since > timeout_s:
                self._peer_heard[i] = (count, since, True)
                self._event(Event(
                    "warning",
                    f"connect peer {peer} silent for more than link_timeout_s ({timeout_s:g} s)",
                    {"peer": peer, "silence_s": now - since},
                ))

    def _report_kernel_drops(self, now: float, every_s: float = 10.0) -> None:
        """Refresh the kernel's drop counters; a warning event when they grew (at most every 10 s)."""
        assert self.link is not None
        for i, t in enumerate(self.link.endpoints):
            t.poll_kernel_stats()
            drops = t.stats.kernel_drops
            reported, at = self._drops_reported.get(i, (0, -float("inf")))
            if drops > reported and now - at >= every_s:
                self._drops_reported[i] = (drops, now)
                host, port = t.local_address
                self._event(Event(
                    "warning",
                    "kernel dropped datagrams: socket receive buffer full",
                    {"endpoint": f"{host}:{port}", "dropped": drops - reported, "total": drops,
                     "receive_buffer_bytes": t.stats.receive_buffer_bytes},
                ))

    # -- ticks -----------------------------------------------------------------------------------
    async def _wait_detections(self, t_ms: int) -> None:
        """Let the detections due at the tick's instant arrive (a camera sampling at the telemetry
        instants sends them right after its aircraft's telemetry; see gcs.detections.detection_due):
        a free-running camera whose next detection is not due is not waited for."""
        wait_s = self.config.engagement.detection_wait_s
        deadline = time.monotonic() + wait_s
        while True:
            expecting = self.core.detections_awaited(self.vehicles, t_ms, self.clocks)
            remaining = deadline - time.monotonic()
            if not expecting or remaining <= 0.0:
                if expecting:
                    self.detection_waits_timed_out += 1
                return
            self._detection_arrived.clear()
            try:
                async with asyncio.timeout(remaining):
                    await self._detection_arrived.wait()
            except TimeoutError:
                return

    async def _tracker(self) -> None:
        while True:
            self._between_ticks.set()
            k, t_ms, trigger_wall, snapshot, trigger = await self._ticks.get()
            if self._stop.is_set():
                continue  # shutting down: no new tick
            self._between_ticks.clear()
            if self._ticks.empty():  # live: let this instant's detections arrive
                await self._wait_detections(t_ms)
            snapshot = self.core.states_at_tick(snapshot, self.vehicles, t_ms, self.clocks)
            now = time.monotonic()
            tick = self.core.prepare_tick(k, t_ms, snapshot, now, self.clocks)
            for ev in tick.events:
                self._event(ev)
            if ends_engagement(tick.events):
                self._release_all()
            if tick.spec is not None and tick.measurement is not None:
                self._log_planner(tick.spec, tick.sysids, k, t_ms)
            result: PlanResult | None = None
            unbuilt = False
            if tick.measurement is not None and tick.spec is not None:
                if not self._planner_loaded(tick.spec):
                    unbuilt = True  # never await a build: this tick goes on unplanned
                else:
                    try:
                        key = tick.spec.build_key
                        if tick.reset or key in self._reset_pending:
                            # a new session, or a planner loaded since: seeded with the kept window
                            self._reset_pending.discard(key)
                            history = tick.history if tick.reset else self.core.window.history(
                                tuple(tick.sysids), k, self.config.planner.past_horizon)
                            await self.worker.prime(tick.spec, history)
                        result = await self.worker.step(tick.spec, tick.measurement)
                    except PlannerWorkerError as exc:
                        self._event(Event("error", "planner worker error", {"error": str(exc)}))
                        result = PlanResult(PlanStatus.FAILED, None)
            now = time.monotonic()
            actions = self.core.finish_tick(
                tick,
                result,
                self.vehicles,
                now,
                route_conflicts=self.link.route_table.conflicted_sysids(now) if self.link else frozenset(),
                trigger=trigger,
                planner_building=unbuilt,
                clock_offsets_ms=self.clocks.offsets(),
            )
            self._execute(actions, t_ms, trigger_wall)

    def _execute(self, actions: TickActions, t_ms: int, trigger_wall: float) -> None:
        """Carry out a tick's actions, then write its record with the latency measured; ``t_ms`` is on
        the reference timeline, and each setpoint is stamped with that instant on its aircraft's own
        clock."""
        for ev in actions.events:
            self._event(ev)
        if actions.disengaged:
            self._release_all()
        for s in actions.release:
            self.streamer.stop(s)
        latency: float | None = None
        for s, roll in actions.prestream_mav_rad.items():
            self._stream_setpoint(s, roll, t_ms)
        for s, roll in actions.commands_mav_rad.items():
            if self._stream_setpoint(s, roll, t_ms) and latency is None:
                latency = time.monotonic() - trigger_wall
        for s in actions.mode_requests:
            self._spawn(self._take_control(s), f"take-control-{s}")
        for s, point in actions.loiter_points.items():
            self._loiter_point[s] = point  # the newest wins; one DO_REPOSITION in flight per aircraft
            if s not in self._repositioning:
                self._repositioning.add(s)
                self._spawn(self._reposition(s), f"reposition-{s}")
        if actions.evasive_accel_ned is not None and self.link is not None:
            target = self.config.engagement.target_sysid
            self.link.send(target_acceleration_setpoint(target, *actions.evasive_accel_ned, t_ms), target)
        self._write_tick(dataclasses.replace(actions.record, latency_s=latency))
        # after the tick's setpoints: the commands its tasks send act at the next tick
        self._acknowledge(t_ms, round(t_ms / self.clock.period_ms))

    def _acknowledge(self, t_ms: int | None, k: int) -> None:
        """[link] lockstep_acks: tick k (reference instant ``t_ms``; None: each aircraft's latest
        telemetry) is consumed, on each aircraft's clock and on a driven evasive target's."""
        if not self.config.link.lockstep_acks or self.link is None or self._stop.is_set():
            return
        for s in self.sysids:
            stamp = None if t_ms is None else self.clocks.to_vehicle(s, t_ms)
            if stamp is None:  # no tick, or no clock offset yet: what it has reported so far is consumed
                stamp = self.vehicles[s].time_boot_ms
            if stamp is not None:
                self.link.send(lockstep_ack(stamp, k), s)
        if t_ms is not None and self.core.evasive_target_driven:
            self.link.send(lockstep_ack(t_ms, k), self.config.engagement.target_sysid)

    def _stream_setpoint(self, sysid: int, roll_mav_rad: float, t_ms: int) -> bool:
        """Send a roll setpoint for the reference instant ``t_ms``, stamped on the aircraft's own clock,
        and keep streaming it; False if the aircraft's clock offset is unknown or nothing was sent."""
        stamp = self.clocks.to_vehicle(sysid, t_ms)
        if stamp is None or not self._send_setpoint(sysid, roll_mav_rad, stamp):
            return False
        self.streamer.set(sysid, roll_mav_rad, stamp)
        return True

    def _write_meta(self, kind: str, params: Any, **planned: Any) -> None:
        """A run-log meta record; the first one also releases the events held until then."""
        if self.run_log is None:
            return
        origin = self.core.frame.origin.as_dict() if self.core.frame is not None else {}
        self.run_log.meta(origin, list(self.sysids), kind, params, **planned)
        if not self._meta_written:
            self._meta_written = True
            for early in self._early_events:
                self.run_log.write(early)
            self._early_events.clear()

    def _log_planner(self, spec: PlannerSpec, team: tuple[int, ...], k: int, t_ms: int) -> None:
        """Describe in the run log the planner that tick k is planned with, when it is not the one the
        log last described: the first planner, a team change, new parameters (the header is written
        from the planner flown, never from defaults)."""
        params = jsonable(dataclasses.asdict(spec.params))
        key = (spec.kind, team, params)
        if key == self._meta_planner:
            return
        previous, self._meta_planner = self._meta_planner, key
        reason = "planner" if previous is None else "team change" if previous[1] != team else "parameters"
        self._write_meta(spec.kind, params, team=list(team), k=k, t_s=t_ms * 1e-3, reason=reason)

    def _write_tick(self, record: TickRecord) -> None:
        """The tick's record to the run log, the listeners (its run-log form) and MQTT."""
        if self.run_log is not None and not self._meta_written:
            # the first tick has no planner yet (warm-up, target not seen): its meta line says so
            self._write_meta(
                self.config.planner.kind, None, team=None, k=record.k, t_s=record.t_s, reason="start"
            )
        fields = record.log_fields()
        if self.run_log is not None:
            self.run_log.write(fields)
        self.tick_records.append(fields)
        for q in self._tick_listeners:
            q.put_nowait(fields)
        if self.mqtt is not None:
            for topic, payload in record.payloads().items():
                self.mqtt.publish(topic, payload)

    # -- outbound --------------------------------------------------------------------------------
    def _may_command(self, sysid: int) -> bool:
        conflicted = self.link is not None and self.link.route_conflicted(sysid)
        return self.core.may_command(sysid, self.vehicles[sysid], conflicted)

    def _send_setpoint(self, sysid: int, roll_mav_rad: float, stamp_ms: int) -> bool:
        """Send one SET_ATTITUDE_TARGET if (and only if) the safety rules allow it."""
        if self.link is None or self._stop.is_set() or not self._may_command(sysid):
            self.streamer.stop(sysid)
            return False
        roll = safe_roll_command(roll_mav_rad, self.core.roll_limit_rad)
        if roll is None:
            return False
        attitude = self.vehicles[sysid].attitude
        yaw = attitude.yaw_rad if attitude is not None else 0.0
        msg = attitude_setpoint(self.core.profile, sysid, roll, stamp_ms, self.config.setpoints, yaw)
        sent = self.link.send(msg, sysid)
        self.setpoints_sent += int(sent)
        if sent:
            self._last_sent_wall[sysid] = time.monotonic()
        return sent

    async def _take_control(self, sysid: int) -> None:
        """DO_SET_MODE to our control mode, confirmed by HEARTBEAT (PX4: after a setpoint pre-stream)."""
        assert self.link is not None
        cfg = self.config
        profile = self.core.profile
        confirmed = False
        try:
            if profile.needs_prestream:
                vs = self.vehicles[sysid]
                if self.streamer.command(sysid) is None:
                    roll = vs.attitude.roll_rad if vs.attitude else 0.0
                    self.streamer.set(sysid, roll, vs.time_boot_ms or 0)
                await self._prestream_wait(sysid, cfg.setpoints.px4_prestream_s)
            mode = profile.control_mode
            since = time.monotonic()
            await self.link.command_long(
                sysid,
                dialect.MAV_CMD_DO_SET_MODE,
                (dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode[0], mode[1]),
                timeout_s=cfg.link.command_timeout_s,
                retries=cfg.link.command_retries,
            )
            confirmed = await self._await_mode(sysid, mode, cfg.link.mode_confirm_timeout_s, since)
        except CommandError as exc:
            log.warning("system %d: mode change failed: %s", sysid, exc)
        finally:
            self._event(self.core.mode_request_done(sysid, confirmed))
            if not confirmed:
                self.streamer.stop(sysid)

    async def _reposition(self, sysid: int) -> None:
        """Move the aircraft's guided loiter point (TrackerCore.guided_loiter_points) to the newest
        point of its ticks: one COMMAND_INT at a time, never retried (a point decided while one was
        in flight is sent next, so the last point sent is the last one decided; a failed one is
        replaced by the next tick's), and only while the aircraft may be commanded."""
        try:
            while (point := self._loiter_point.pop(sysid, None)) is not None:
                if self.link is None or not self._may_command(sysid):
                    return
                msg = guided_reposition(sysid, *point)
                try:
                    await self.link.command_int(msg, timeout_s=self.config.link.command_timeout_s, retries=0)
                    self.repositions["accepted"] += 1
                except CommandError as exc:
                    self.repositions["failed"] += 1
                    log.debug("system %d: DO_REPOSITION failed: %s", sysid, exc)
        finally:
            self._repositioning.discard(sysid)

    async def _prestream_wait(self, sysid: int, duration_s: float) -> None:
        """Let the pre-stream run ``duration_s`` of the aircraft's own time (PX4 judges the stream on
        its clock) and of wall time (at least), bounded by 5x on the wall if its clock stalls."""
        wall0 = time.monotonic()
        t0 = self.vehicles[sysid].time_boot_ms
        while time.monotonic() - wall0 < 5.0 * duration_s:
            t = self.vehicles[sysid].time_boot_ms
            vehicle_done = t is None or t0 is None or (t - t0) * 1e-3 >= duration_s
            if vehicle_done and time.monotonic() - wall0 >= min(duration_s, 1.0):
                return
            await asyncio.sleep(0.02)

    async def _await_mode(self, sysid: int, mode: tuple[int, int], timeout_s: float, since_s: float) -> bool:
        """Wait for a HEARTBEAT received after ``since_s`` (wall) that reports ``mode``."""
        deadline = time.monotonic() + timeout_s
        seen = self._heartbeat_seen[sysid]
        while True:
            hb = self.vehicles[sysid].heartbeat
            if (
                hb is not None
                and hb.received_s >= since_s
                and self.core.profile.mode_matches(hb.custom_mode, mode)
            ):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            seen.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await seen.wait()

    def _release_all(self) -> None:
        """Stop every stream; command the configured fall-back mode if any."""
        self.streamer.stop_all()
        mode = self.core.fallback_mode()
        if mode is None or self.link is None:
            return
        for s in self.sysids:
            if self.core.connected[s]:
                self._spawn(
                    self.link.command_long(
                        s,
                        dialect.MAV_CMD_DO_SET_MODE,
                        (dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode[0], mode[1]),
                        timeout_s=self.config.link.command_timeout_s,
                        retries=self.config.link.command_retries,
                    ),
                    f"release-{s}",
                )
