"""MAVLink links of the daemon: UDP endpoints (listening and/or connecting), sysid routing, the GCS
HEARTBEAT, stream requests and COMMAND_LONG / COMMAND_ACK matching.

Several aircraft may share one port: packets teach the route ``sysid -> (endpoint, address)`` (the
first packet, then only an autopilot HEARTBEAT may move it) and every targeted send goes only to that
route (pymavlink's udpin would answer the last peer heard).
Systems other than the configured aircraft and target are counted and ignored. Commands: one in
flight per vehicle, matched to COMMAND_ACK by a future, retried with ``confirmation`` incremented.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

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
    route_changes_refused: int = 0
    unknown_systems: set[int] = field(default_factory=set)


PacketHook = Callable[[str, bytes], None]


class MavlinkLink:
    """The daemon's MAVLink side over one or more datagram endpoints.

    Args:
        endpoints: bound transports (UDP or memory); the first is the default for ``connect`` peers.
        codec: the GCS identity (255/190), with signing when configured.
        known_systems: system ids accepted (aircraft and target); others are ignored.
        on_message: called for every accepted message (after routing).
        connect_peers: (endpoint index, address) pairs to send to before anything is heard from them.
        on_packet: recorder hook, called with ("in" | "out", raw packet bytes).
    """

    def __init__(
        self,
        endpoints: list[DatagramTransport],
        codec: MavlinkCodec,
        known_systems: Iterable[int],
        on_message: Callable[[MavlinkMessage], None],
        *,
        connect_peers: Iterable[tuple[int, Address]] = (),
        on_packet: PacketHook | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.endpoints = endpoints
        self.codec = codec
        self.known_systems = frozenset(known_systems)
        self._on_message = on_message
        self._connect_peers = list(connect_peers)
        self._on_packet = on_packet
        self._clock = clock
        self.routes: dict[int, Route] = {}
        self.stats = LinkStats()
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
            self.handle_datagram(endpoint, datagram.data, datagram.source)

    def handle_datagram(self, endpoint: int, data: bytes, source: Address) -> None:
        """Decode one datagram (never raises on its content) and dispatch its messages."""
        for msg in self.codec.parse(data, peer=(endpoint, source)):
            sysid = msg.get_srcSystem()
            if sysid not in self.known_systems:
                self.stats.unknown_system_messages += 1
                if sysid not in self.stats.unknown_systems:
                    self.stats.unknown_systems.add(sysid)
                    log.warning("ignoring messages from unknown system %d at %s:%d", sysid, *source)
                continue
            if self._on_packet is not None:
                self._on_packet("in", bytes(msg.get_msgbuf()))
            self._learn_route(sysid, Route(endpoint, source), msg)
            if msg.get_type() == "COMMAND_ACK":
                self._resolve_ack(sysid, msg)
            try:
                self._on_message(msg)
            except Exception:  # a bug in a handler must not kill the receiver on hostile input
                log.exception("error handling %s from system %d", msg.get_type(), sysid)

    def _learn_route(self, sysid: int, route: Route, msg: MavlinkMessage) -> None:
        """The first packet of a system sets its route; moving it needs an autopilot HEARTBEAT from
        the new address, so a stray or malformed datagram claiming a known sysid (without signing we
        cannot tell) does not redirect that aircraft's setpoints for the next second."""
        old = self.routes.get(sysid)
        if old == route:
            return
        if old is None or (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1):
            self.routes[sysid] = route
            if old is not None:
                log.warning("system %d moved from %s:%d to %s:%d", sysid, *old.address, *route.address)
            return
        self.stats.route_changes_refused += 1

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
        route = self.routes.get(sysid)
        if route is not None:
            self._send_bytes(data, route.endpoint, route.address)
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
        targets = {(r.endpoint, r.address) for r in self.routes.values()} | set(self._connect_peers)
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
        lock = self._locks.setdefault(sysid, asyncio.Lock())
        async with lock:  # one command in flight per vehicle
            loop = asyncio.get_running_loop()
            for confirmation in range(retries + 1):
                fut: asyncio.Future[MavlinkMessage] = loop.create_future()
                self._acks[(sysid, command)] = fut
                msg = dialect.MAVLink_command_long_message(sysid, component, command, confirmation, *p)
                self.stats.commands_sent += 1
                if confirmation:
                    self.stats.command_retries += 1
                self.send(msg, sysid)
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

    async def command_int(
        self, msg: MavlinkMessage, *, timeout_s: float = 0.5, retries: int = 0
    ) -> MavlinkMessage:
        """Send a COMMAND_INT (``msg``, addressed) and await its COMMAND_ACK; the same message is sent
        again on a timeout (COMMAND_INT has no confirmation field). Raises like :meth:`command_long`."""
        sysid, command = int(msg.target_system), int(msg.command)
        lock = self._locks.setdefault(sysid, asyncio.Lock())
        async with lock:  # one command in flight per vehicle
            loop = asyncio.get_running_loop()
            for attempt in range(retries + 1):
                fut: asyncio.Future[MavlinkMessage] = loop.create_future()
                self._acks[(sysid, command)] = fut
                self.stats.commands_sent += 1
                if attempt:
                    self.stats.command_retries += 1
                self.send(msg, sysid)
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
