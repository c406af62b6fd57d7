"""A small MAVLink client for one SITL serial port (the launcher's and the payload's side channels).

SITL's ``--serialN udpclient:HOST:PORT`` sends from an ephemeral port and takes replies there, so
the client learns the aircraft's address from its first datagram and answers only that address.
It keeps the latest message of each type from the autopilot (component 1), short histories of
HEARTBEAT, ATTITUDE and GLOBAL_POSITION_INT (for the tests, which judge the aircraft by its own
telemetry), the recent STATUSTEXTs (for error messages), and matches COMMAND_ACK to commands.
No heartbeat is ever sent: ArduPilot forwards broadcast messages between its ports, and the daemon
must see only its aircraft and their cameras.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from mavlink_io import Address, MavlinkCodec, MavlinkMessage, TransportClosedError, UdpTransport, dialect

__all__ = ["AttitudeSample", "HeartbeatSample", "PositionSample", "SitlLink"]

_HISTORY = 20_000


@dataclass(frozen=True, slots=True)
class HeartbeatSample:
    """One autopilot HEARTBEAT: wall arrival [s, monotonic], custom_mode, armed flag, the boot time of
    the latest telemetry before it [ms] (None before any)."""

    wall_s: float
    custom_mode: int
    armed: bool
    time_boot_ms: int | None


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """ATTITUDE: boot time [ms], roll, pitch, yaw [rad] (MAVLink convention)."""

    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class PositionSample:
    """GLOBAL_POSITION_INT: boot time [ms], lat/lon [deg], alt AMSL and relative to home [m], NED
    velocity [m/s]."""

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    v_north_mps: float
    v_east_mps: float
    v_down_mps: float


class SitlLink:
    """MAVLink over one UDP socket to one SITL serial port.

    Args:
        transport: the bound socket SITL sends to (``udpclient:`` its local address).
        target_sysid: the aircraft's MAV_SYSID.
        own_sysid, own_compid: our identity in commands (not 255: that is the daemon's).
        on_message: optional callback for every message from the aircraft (any component).
    """

    def __init__(
        self,
        transport: UdpTransport,
        target_sysid: int,
        own_sysid: int = 250,
        own_compid: int = 190,
        on_message: Callable[[MavlinkMessage, float], None] | None = None,
    ) -> None:
        self.transport = transport
        self.target_sysid = target_sysid
        self.codec = MavlinkCodec(own_sysid, own_compid)
        self._own = (own_sysid, own_compid)
        self._on_message = on_message
        self.peer: Address | None = None
        self.latest: dict[str, MavlinkMessage] = {}
        self.heartbeats: deque[HeartbeatSample] = deque(maxlen=_HISTORY)
        self.attitudes: deque[AttitudeSample] = deque(maxlen=_HISTORY)
        self.positions: deque[PositionSample] = deque(maxlen=_HISTORY)
        self.statustexts: deque[str] = deque(maxlen=8)
        self.time_boot_ms: int | None = None
        self.changed = asyncio.Event()
        self._acks: dict[int, asyncio.Future[int]] = {}
        self._lock = asyncio.Lock()

    @property
    def local_address(self) -> Address:
        return self.transport.local_address

    # -- receiving ---------------------------------------------------------------------------------
    async def receive_forever(self) -> None:
        """Receive until the socket closes."""
        while True:
            try:
                dgram = await self.transport.receive()
            except TransportClosedError:
                return
            now = dgram.received_s  # when it reached the socket (the kernel's stamp)
            for msg in self.codec.parse(dgram.data, dgram.source):
                if msg.get_srcSystem() != self.target_sysid:
                    continue
                if msg.get_srcComponent() == 1:
                    if self.peer != dgram.source:
                        self.peer = dgram.source
                    self._record(msg, now)
                if self._on_message is not None:
                    self._on_message(msg, now)
            self.changed.set()

    def _record(self, msg: MavlinkMessage, now: float) -> None:
        kind = msg.get_type()
        self.latest[kind] = msg
        if kind == "HEARTBEAT":
            if msg.type in (dialect.MAV_TYPE_GCS, dialect.MAV_TYPE_CAMERA):
                return
            armed = bool(msg.base_mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED)
            self.heartbeats.append(HeartbeatSample(now, int(msg.custom_mode), armed, self.time_boot_ms))
        elif kind == "ATTITUDE":
            self.time_boot_ms = int(msg.time_boot_ms)
            self.attitudes.append(
                AttitudeSample(int(msg.time_boot_ms), float(msg.roll), float(msg.pitch), float(msg.yaw))
            )
        elif kind == "GLOBAL_POSITION_INT":
            self.time_boot_ms = int(msg.time_boot_ms)
            self.positions.append(
                PositionSample(
                    int(msg.time_boot_ms),
                    msg.lat * 1e-7,
                    msg.lon * 1e-7,
                    msg.alt * 1e-3,
                    msg.relative_alt * 1e-3,
                    msg.vx * 1e-2,
                    msg.vy * 1e-2,
                    msg.vz * 1e-2,
                )
            )
        elif kind == "STATUSTEXT":
            self.statustexts.append(str(msg.text).rstrip("\x00"))
        elif kind == "COMMAND_ACK":
            if int(msg.target_system) not in (0, self._own[0]):
                return
            fut = self._acks.get(int(msg.command))
            if fut is not None and not fut.done() and msg.result != dialect.MAV_RESULT_IN_PROGRESS:
                fut.set_result(int(msg.result))

    # -- state -------------------------------------------------------------------------------------
    @property
    def heartbeat(self) -> HeartbeatSample | None:
        return self.heartbeats[-1] if self.heartbeats else None

    @property
    def position(self) -> PositionSample | None:
        return self.positions[-1] if self.positions else None

    @property
    def attitude(self) -> AttitudeSample | None:
        return self.attitudes[-1] if self.attitudes else None

    async def wait_until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (wall clock) until ``condition()`` holds after some message; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(min(remaining, 0.5)):
                    await self.changed.wait()
        return True

    # -- sending -----------------------------------------------------------------------------------
    def send(self, msg: MavlinkMessage) -> bool:
        """Send to the aircraft's address (False before it has been heard)."""
        if self.peer is None:
            return False
        self.transport.send_to(self.codec.pack(msg), self.peer)
        return True

    async def command(
        self, command: int, params: tuple[float, ...], timeout_s: float = 1.0, retries: int = 3
    ) -> int | None:
        """COMMAND_LONG with retries; the MAV_RESULT of its ACK, or None if none came."""
        p = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
        async with self._lock:
            for attempt in range(retries + 1):
                fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
                self._acks[command] = fut
                msg = dialect.MAVLink_command_long_message(self.target_sysid, 1, command, attempt, *p)
                if not self.send(msg):
                    await asyncio.sleep(timeout_s)
                    continue
                try:
                    async with asyncio.timeout(timeout_s):
                        return await fut
                except TimeoutError:
                    continue
                finally:
                    self._acks.pop(command, None)
        return None

    async def request_interval(self, message_id: int, rate_hz: float, timeout_s: float = 1.0) -> int | None:
        """SET_MESSAGE_INTERVAL on this port (ArduPilot keeps one interval per port)."""
        return await self.command(
            dialect.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / rate_hz), timeout_s=timeout_s
        )

    def close(self) -> None:
        self.transport.close()
