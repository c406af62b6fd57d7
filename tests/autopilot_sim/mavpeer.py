"""A small asyncio GCS peer built directly on pymavlink (independent of the emulator's codec), for
the emulator's UDP tests, and helpers to run an emulator on ephemeral ports."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot_sim.world import EmulatorConfig, NetworkConfig


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def ephemeral(config: EmulatorConfig, gcs_port: int | None) -> EmulatorConfig:
    """``config`` with every emulator socket ephemeral and telemetry sent to ``gcs_port``."""
    gcs = None if gcs_port is None else ("127.0.0.1", gcs_port)
    return replace(config, network=NetworkConfig("127.0.0.1", 0, 0, gcs))


@dataclass
class Received:
    wall_s: float
    source: tuple[str, int]
    msg: Any


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, peer: MavPeer) -> None:
        self.peer = peer

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.peer._on_datagram(data, (str(addr[0]), int(addr[1])))


class MavPeer:
    """GCS (sysid 255, compid 190) on a UDP socket; keeps every decoded message."""

    def __init__(self, signing_key: bytes | None = None) -> None:
        self.received: list[Received] = []
        self._parsers: dict[tuple[str, int], mav.MAVLink] = {}
        self._signing_key = signing_key
        self._out = self._new_mav()
        self._transport: asyncio.DatagramTransport | None = None
        self._event = asyncio.Event()
        self.addresses: dict[int, tuple[str, int]] = {}

    def _new_mav(self) -> mav.MAVLink:
        m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        m.robust_parsing = True
        if self._signing_key is not None:
            m.signing.secret_key = self._signing_key
            m.signing.sign_outgoing = True
            m.signing.link_id = 1
            m.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        return m

    async def open(self, port: int = 0) -> int:
        loop = asyncio.get_running_loop()
        t, _ = await loop.create_datagram_endpoint(lambda: _Proto(self), local_addr=("127.0.0.1", port))
        self._transport = t
        bound: int = t.get_extra_info("sockname")[1]
        return bound

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        p = self._parsers.get(addr)
        if p is None:
            p = self._parsers[addr] = self._new_mav()
        for m in p.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            self.addresses.setdefault(m.get_srcSystem(), addr)
            self.received.append(Received(time.monotonic(), addr, m))
        self._event.set()

    def send(self, msg: Any, address: tuple[str, int]) -> None:
        assert self._transport is not None
        self._transport.sendto(msg.pack(self._out), address)

    def send_raw(self, data: bytes, address: tuple[str, int]) -> None:
        assert self._transport is not None
        self._transport.sendto(data, address)

    def messages(
        self, mtype: str | None = None, sysid: int | None = None, compid: int | None = None
    ) -> list[Any]:
        return [
            r.msg
            for r in self.received
            if (mtype is None or r.msg.get_type() == mtype)
            and (sysid is None or r.msg.get_srcSystem() == sysid)
            and (compid is None or r.msg.get_srcComponent() == compid)
        ]

    async def wait_for(self, predicate: Callable[[MavPeer], bool], timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate(self):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._event.wait(), timeout=min(remaining, 0.05))
        return True
