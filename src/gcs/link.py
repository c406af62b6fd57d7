"""MAVLink links of the daemon: UDP endpoints (listening and/or connecting), sysid routing, the GCS
HEARTBEAT, stream requests and COMMAND_LONG / COMMAND_ACK matching.

Several aircraft may share one port: packets teach the routes ``(sysid, compid) -> (endpoint,
address)`` under the rules of :class:`gcs.authority.RouteTable` (a route never moves on one packet;
with signing only a validly signed packet moves it; without, a second source is a conflict), every
message is used only if its route allows it, and every targeted send goes only to the autopilot
component's route (pymavlink's udpin would answer the last peer heard).
Systems other than the configured aircraft and target are counted and ignored. Commands: one in
flight per vehicle, matched to COMMAND_ACK by a future, retried with ``confirmation`` incremented.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from gcs.authority import RouteEvent, RouteStats, RouteTable
from gcs.errors import CommandRejectedError, CommandTimeoutError
from mavlink_io import (
    Address,
    DatagramTransport,
    MavlinkCodec,
    MavlinkMessage,
    SigningConfig,
    TransportClosedError,
    dialect,
    parse_address,
    signing_key_from_passphrase,
)

__all__ = ["LinkStats", "MavlinkLink", "Route", "signing_config_from"]

log = logging.getLogger("gcs.link")

#: the messages the daemon asks every aircraft to stream.
STREAMED_MESSAGE_IDS = (dialect.MAVLINK_MSG_ID_ATTITUDE, dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)


def signing_config_from(passphrase: str, key_hex: str, link_id: int, required: bool) -> SigningConfig | None:
    """SigningConfig of the link options (None when signing is off)."""
    if key_hex:
        key = bytes.fromhex(key_hex)
    elif passphrase:
        key = signing_key_from_passphrase(passphrase)
    else:
        return None
    return SigningConfig(secret_key=key, link_id=link_id, sign_outgoing=True, accept_unsigned=not required)


@dataclass(frozen=True, slots=True)
class Route:
    """Where a system was last heard: endpoint index and remote address."""

    endpoint: int
    address: Address


@dataclass(slots=True)
class LinkStats:
    unknown_system_messages: int = 0
    unroutable_sends: int = 0
    commands_sent: int = 0
    command_retries: int = 0
    command_timeouts: int = 0
    routes: RouteStats = field(default_factory=RouteStats)
    unknown_systems: set[int] = field(default_factory=set)


PacketHook = Callable[[str, bytes], None]


class MavlinkLink:
    """The daemon's MAVLink side over one or more datagram endpoints.

    Args:
        endpoints: bound transports (UDP or memory); the first is the default for ``connect`` peers.
        codec: the GCS identity (255/190), with signing when configured.
        known_systems: system ids accepted (aircraft and target); others are ignored.
        on_message: called for every accepted message (after routing), with the time its datagram
            reached the socket (time.monotonic's clock; mavlink_io.Datagram.received_s).
        connect_peers: (endpoint index, address) pairs to send to before anything is heard from them.
        on_packet: recorder hook, called with ("in" | "out", raw packet bytes).
        route_table: the route authority (default: no pins, sources hold routes for 3 s of silence).
        on_route_event: called with every route event (conflicts, moves, refused sources).
    """

    def __init__(
        self,
        endpoints: list[DatagramTransport],
        codec: MavlinkCodec,
        known_systems: Iterable[int],
        on_message: Callable[[MavlinkMessage, float], None],
        *,
        connect_peers: Iterable[tuple[int, Address]] = (),
        on_packet: PacketHook | None = None,
        clock: Callable[[], float] = time.monotonic,
        route_table: RouteTable | None = None,
        on_route_event: Callable[[RouteEvent], None] | None = None,
    ) -> None:
        self.endpoints = endpoints
        self.codec = codec
        self.known_systems = frozenset(known_systems)
        self._on_message = on_message
        self._connect_peers = list(connect_peers)
        self._on_packet = on_packet
        self._clock = clock
        self.route_table = route_table if route_table is not None else RouteTable(hold_s=3.0)
        self._on_route_event = on_route_event
        self.stats = LinkStats(routes=self.route_table.stats)
        self._acks: dict[tuple[int, int], asyncio.Future[MavlinkMessage]] = {}
        self._locks: dict[int, asyncio.Lock] = {}
        self.closed = False

    # -- receiving -------------------------------------------------------------------------------
    async def receive_forever(self, endpoint: int) -> None:
        """Receive, decode and dispatch datagrams of one endpoint until it is closed."""
        transport = self.endpoints[endpoint]
        while True:
            try:
                datagram = await transport.receive()
            except TransportClosedError:
                return
            self.handle_datagram(endpoint, datagram.data, datagram.source, datagram.received_s)

    @property
    def routes(self) -> dict[int, Route]:
        """Where commands go, per system heard (its autopilot component's source)."""
        out = {}
        for sysid in self.known_systems:
            src = self.route_table.command_route(sysid)
            if src is not None:
                out[sysid] = Route(*src)
        return out

    @property
    def connect_peers(self) -> list[tuple[int, Address]]:
        """The (endpoint index, address) pairs configured with ``connect``."""
        return list(self._connect_peers)

    def handle_datagram(
        self, endpoint: int, data: bytes, source: Address, received_s: float | None = None
    ) -> None:
        """Decode one datagram that reached the socket at ``received_s`` (None: now) (never raises
        on its content) and dispatch the messages its route authority allows."""
        now = self._clock()
        arrived = now if received_s is None else received_s
        origin = (endpoint, source)
        self.route_table.heard(origin, now)
        for msg in self.codec.parse(data, peer=origin):
            sysid = msg.get_srcSystem()
            if sysid not in self.known_systems:
                self.stats.unknown_system_messages += 1
                if sysid not in self.stats.unknown_systems and len(self.stats.unknown_systems) < 256:
                    self.stats.unknown_systems.add(sysid)
                    log.warning("ignoring messages from unknown system %d at %s:%d", sysid, *source)
                continue
            compid = msg.get_srcComponent()
            use, events = self.route_table.observe(sysid, compid, origin, msg.get_signed(), now)
            for ev in events:
                self._route_event(ev)
            if not use:
                continue
            if self._on_packet is not None:
                self._on_packet("in", bytes(msg.get_msgbuf()))
            if msg.get_type() == "COMMAND_ACK":
                self._resolve_ack(sysid, msg)
            try:
                self._on_message(msg, arrived)
            except Exception:  # a bug in a handler must not kill the receiver on hostile input
                log.exception("error handling %s from system %d", msg.get_type(), sysid)

    def _route_event(self, ev: RouteEvent) -> None:
        if self._on_route_event is not None:
            self._on_route_event(ev)
        else:
            log.log(logging.WARNING if ev.level == "warning" else logging.INFO, "%s", ev.what)

    def expire_routes(self) -> None:
        """Housekeeping (call about once a second): end conflicts whose other source fell silent."""
        for ev in self.route_table.expire(self._clock()):
            self._route_event(ev)

    def route_conflicted(self, sysid: int) -> bool:
        """Sources of ``sysid`` conflict now: the aircraft must not be commanded."""
        return self.route_table.conflicted(sysid, self._clock())

    def _resolve_ack(self, sysid: int, msg: MavlinkMessage) -> None:
        fut = self._acks.get((sysid, int(msg.command)))
        if fut is not None and not fut.done():
            if msg.result == dialect.MAV_RESULT_IN_PROGRESS:
                return
            fut.set_result(msg)

    # -- sending ---------------------------------------------------------------------------------
    def _send_bytes(self, data: bytes, endpoint: int, address: Address) -> None:
        try:
            self.endpoints[endpoint].send_to(data, address)
        except TransportClosedError:
            self.closed = True

    def send(self, msg: MavlinkMessage, sysid: int) -> bool:
        """Send to system ``sysid`` by its learnt route (or the connect peers before it is heard)."""
        if self.closed:
            return False
        data = self.codec.pack(msg)
        if self._on_packet is not None:
            self._on_packet("out", data)
        route = self.route_table.command_route(sysid)
        if route is not None:
            self._send_bytes(data, *route)
            return True
        if self._connect_peers:
            for endpoint, address in self._connect_peers:
                self._send_bytes(data, endpoint, address)
            return True
        self.stats.unroutable_sends += 1
        return False

    def broadcast(self, msg: MavlinkMessage) -> None:
        """Send once to every distinct known address and connect peer (e.g. the GCS HEARTBEAT)."""
        if self.closed:
            return
        data = self.codec.pack(msg)
        if self._on_packet is not None:
            self._on_packet("out", data)
        targets = self.route_table.sources() | set(self._connect_peers)
        for endpoint, address in sorted(targets):
            self._send_bytes(data, endpoint, address)

    def gcs_heartbeat(self) -> MavlinkMessage:
        return dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_ACTIVE, 3
        )

    async def heartbeat_forever(self, period_s: float) -> None:
        """The GCS HEARTBEAT at ``1 / period_s`` Hz (wall clock)."""
        while not self.closed:
            self.broadcast(self.gcs_heartbeat())
            await asyncio.sleep(period_s)

    # -- commands --------------------------------------------------------------------------------
    async def command_long(
        self,
        sysid: int,
        command: int,
        params: tuple[float, ...] = (),
        *,
        component: int = 1,
        timeout_s: float = 0.5,
        retries: int = 3,
    ) -> MavlinkMessage:
        """Send COMMAND_LONG and await its COMMAND_ACK; retry with confirmation incremented.

        Raises:
            CommandTimeoutError: no ACK after ``1 + retries`` attempts.
            CommandRejectedError: ACK with a result other than ACCEPTED.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))

        def attempt(confirmation: int) -> MavlinkMessage:
            return dialect.MAVLink_command_long_message(sysid, component, command, confirmation, *p)

        return await self._command(sysid, command, attempt, timeout_s, retries)

    async def command_int(
        self, msg: MavlinkMessage, *, timeout_s: float = 0.5, retries: int = 0
    ) -> MavlinkMessage:
        """Send a COMMAND_INT (``msg``, addressed) and await its COMMAND_ACK; the same message is sent
        again on a timeout (COMMAND_INT has no confirmation field). Raises like :meth:`command_long`."""
        sysid, command = int(msg.target_system), int(msg.command)
        return await self._command(sysid, command, lambda _: msg, timeout_s, retries)

    async def _command(
        self,
        sysid: int,
        command: int,
        message_for_attempt: Callable[[int], MavlinkMessage],
        timeout_s: float,
        retries: int,
    ) -> MavlinkMessage:
        """One command in flight per vehicle: send attempt 0, 1, ... and await the COMMAND_ACK of each
        for ``timeout_s``."""
        lock = self._locks.setdefault(sysid, asyncio.Lock())
        async with lock:
            loop = asyncio.get_running_loop()
            for attempt in range(retries + 1):
                fut: asyncio.Future[MavlinkMessage] = loop.create_future()
                self._acks[(sysid, command)] = fut
                self.stats.commands_sent += 1
                if attempt:
                    self.stats.command_retries += 1
                self.send(message_for_attempt(attempt), sysid)
                try:
                    async with asyncio.timeout(timeout_s):
                        ack = await fut
                except TimeoutError:
                    continue
                finally:
                    self._acks.pop((sysid, command), None)
                if ack.result != dialect.MAV_RESULT_ACCEPTED:
                    raise CommandRejectedError(
                        f"system {sysid} rejected command {command} with result {ack.result}", int(ack.result)
                    )
                return ack
            self.stats.command_timeouts += 1
            raise CommandTimeoutError(
                f"system {sysid}: no COMMAND_ACK for command {command} after {retries + 1} tries"
            )

    async def request_streams(self, sysid: int, rate_hz: float, *, timeout_s: float, retries: int) -> None:
        """SET_MESSAGE_INTERVAL for the telemetry we use and a REQUEST_MESSAGE of HOME_POSITION."""
        interval_us = 1e6 / rate_hz
        for msg_id in STREAMED_MESSAGE_IDS:
            await self.command_long(
                sysid,
                dialect.MAV_CMD_SET_MESSAGE_INTERVAL,
                (msg_id, interval_us),
                timeout_s=timeout_s,
                retries=retries,
            )
        await self.command_long(
            sysid,
            dialect.MAV_CMD_REQUEST_MESSAGE,
            (dialect.MAVLINK_MSG_ID_HOME_POSITION,),
            timeout_s=timeout_s,
            retries=retries,
        )

    def close(self) -> None:
        self.closed = True
        for fut in self._acks.values():
            if not fut.done():
                fut.cancel()
        for t in self.endpoints:
            t.close()


def parse_endpoints(listen: Iterable[str], connect: Iterable[str]) -> tuple[list[Address], list[Address]]:
    """The bind addresses: each listen address, then one ephemeral loopback port per connect address."""
    binds = [parse_address(a) for a in listen]
    peers = [parse_address(a) for a in connect]
    return binds, peers
