"""Real-socket kit for the trust tests (issue 10): the daemon on loopback UDP, scripted aircraft on their
own UDP sockets (optionally a camera component on a socket of its own), and an attacker: a separate
plain socket on 127.0.0.1.

Built on the in-memory harness (tests/gcs/test_daemon_memory.py) so ticks, events and the fake planner
behave the same; only the datagrams go through the kernel. Every wait is bounded.
"""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

from gcs_testkit import ScriptedAircraft
from test_daemon_memory import Harness

from gcs.daemon import Daemon
from mavlink_io import Address, MavlinkCodec, MavlinkMessage, MemoryNetwork, SigningConfig, UdpTransport

LOOPBACK = "127.0.0.1"


class UdpAircraft(ScriptedAircraft):
    """A ScriptedAircraft whose autopilot (and, with ``camera_socket``, camera) has a real UDP socket."""

    def __init__(self, *args: Any, camera_socket: bool = False, port: int = 0, **kwargs: Any) -> None:
        super().__init__(MemoryNetwork(), *args, **kwargs)
        self.camera_socket = camera_socket
        self.port = port
        #: drop the autopilot's own packets (e.g. to let only the camera be heard)
        self.autopilot_muted = False
        self.gcs: Address = (LOOPBACK, 0)
        self.camera_transport: UdpTransport | None = None
        #: packed messages in order (for replays): (component, bytes)
        self.sent: list[tuple[int, bytes]] = []

    async def open(self, gcs: Address) -> None:
        self.gcs = gcs
        self.transport = await UdpTransport.open((LOOPBACK, self.port))  # type: ignore[assignment]
        if self.camera_socket:
            self.camera_transport = await UdpTransport.open((LOOPBACK, 0))

    @property
    def address(self) -> Address:
        return self.transport.local_address

    def _send(self, msg: object, component: int = 1) -> None:
        data = self.codec.pack(msg, source_component=component)
        self.sent.append((component, data))
        if len(self.sent) > 2000:
            del self.sent[:1000]
        if component != 1 and self.camera_transport is not None:
            self.camera_transport.send_to(data, self.gcs)
        elif not self.autopilot_muted:
            self.transport.send_to(data, self.gcs)

    def close(self) -> None:
        super().close()
        if self.camera_transport is not None:
            self.camera_transport.close()


class UdpHarness(Harness):
    """Harness with the daemon and aircraft on loopback UDP."""

    def __init__(
        self,
        overrides: dict[str, dict[str, Any]] | None = None,
        signing: SigningConfig | None = None,
        camera_socket: bool = False,
        ports: dict[int, int] | None = None,
    ) -> None:
        merged: dict[str, dict[str, Any]] = {"link": {"listen": (f"{LOOPBACK}:0",)}}
        for section, values in (overrides or {}).items():
            merged.setdefault(section, {}).update(values)
        super().__init__(overrides=merged, signing=signing)
        factory = self.daemon.worker._factory
        self.daemon = Daemon(self.config, planner_factory=factory)  # default opener: real UDP
        ports = ports or {}
        self.aircraft = {
            1: UdpAircraft(1, east=-100.0, north=0.0, signing=signing, camera_socket=camera_socket,
                           port=ports.get(1, 0)),
            2: UdpAircraft(2, east=100.0, north=50.0, up=45.0, signing=signing, camera_socket=camera_socket,
                           port=ports.get(2, 0)),
        }
        self.ticks = self.daemon.subscribe_ticks()
        self.events = self.daemon.subscribe_events()

    @property
    def gcs(self) -> Address:
        return self.daemon.local_addresses[0]

    async def __aenter__(self) -> UdpHarness:
        self.task = asyncio.create_task(self.daemon.run(), name="daemon")
        async with asyncio.timeout(10):
            await self.daemon.ready.wait()
        for a in self.aircraft.values():
            await a.open(self.gcs)  # type: ignore[attr-defined]
            a.start()
        return self

    async def wait_for(self, predicate: Any, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError(f"condition not met within {timeout_s} s")
            await asyncio.sleep(0.01)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


class Attacker:
    """A plain non-blocking UDP socket on loopback that sends MAVLink as anyone it likes."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)

    @property
    def address(self) -> Address:
        host, port = self.sock.getsockname()
        return str(host), int(port)

    def send(self, data: bytes, to: Address) -> None:
        self.sock.sendto(data, to)

    def send_as(self, sysid: int, msg: MavlinkMessage, to: Address, compid: int = 1,
                signing: SigningConfig | None = None) -> None:
        self.send(MavlinkCodec(sysid, compid, signing=signing).pack(msg), to)

    def received(self) -> list[bytes]:
        out = []
        for _ in range(10_000):
            try:
                out.append(self.sock.recv(65536))
            except BlockingIOError:
                break
        return out

    def close(self) -> None:
        self.sock.close()
