"""Datagram transports: real UDP on asyncio, and an in-memory twin for unit tests.

Both implement :class:`DatagramTransport`: ``send_to`` never blocks, ``receive`` awaits the next
datagram. Inbound datagrams wait in a bounded queue; when it is full the oldest is dropped and counted,
so a slow consumer sees fresh data rather than stale backlog.

The UDP socket's kernel receive buffer is sized for bursts (``SO_RCVBUF``; Linux caps the request at
``net.core.rmem_max`` and the granted size is in the statistics), and datagrams the kernel dropped
because that buffer was full are counted from ``/proc/net/udp`` (the ``drops`` column of the socket's
inode) by :meth:`UdpTransport.poll_kernel_stats`: call it periodically (it reads one small file).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import socket
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from mavlink_io.errors import AddressError, TransportClosedError

__all__ = [
    "Address",
    "Datagram",
    "DatagramTransport",
    "MemoryNetwork",
    "MemoryTransport",
    "TransportStats",
    "UdpTransport",
    "parse_address",
]

#: (host, port) of a datagram endpoint.
Address = tuple[str, int]

DEFAULT_QUEUE_DATAGRAMS = 4096
#: SO_RCVBUF asked for by default: ~4 s of a 20 000 datagram/s burst of 50-byte messages.
DEFAULT_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


def parse_address(text: str) -> Address:
    """Parse ``"host:port"`` (IPv4 or hostname) into an address, with a clear error."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise AddressError(f"address {text!r} is not of the form host:port")
    try:
        port = int(port_text)
    except ValueError:
        raise AddressError(f"address {text!r} has a non-numeric port") from None
    if not 0 <= port <= 65535:
        raise AddressError(f"address {text!r} has a port outside 0..65535")
    return host, port


@dataclass(frozen=True, slots=True)
class Datagram:
    """One received datagram and where it came from."""

    data: bytes
    source: Address


@dataclass(slots=True)
class TransportStats:
    datagrams_in: int = 0
    datagrams_out: int = 0
    dropped_queue_full: int = 0
    send_errors: int = 0
    #: datagrams the kernel dropped because the socket's receive buffer was full (UDP on Linux).
    kernel_drops: int = 0
    #: the socket receive buffer the kernel granted [bytes] (0: not a kernel socket).
    receive_buffer_bytes: int = 0


class DatagramTransport(Protocol):
    """What the MAVLink endpoints need from a datagram socket."""

    stats: TransportStats

    @property
    def local_address(self) -> Address: ...

    def send_to(self, data: bytes, destination: Address) -> None: ...

    async def receive(self) -> Datagram: ...

    def poll_kernel_stats(self) -> None:
        """Refresh counters kept by the operating system (``stats.kernel_drops``)."""

    def close(self) -> None: ...


class _Inbox:
    """Bounded drop-oldest queue of datagrams with an awaitable get."""

    def __init__(self, capacity: int, stats: TransportStats) -> None:
        self._items: deque[Datagram] = deque()
        self._capacity = capacity
        self._stats = stats
        self._waiter: asyncio.Future[None] | None = None
        self.closed = False

    def put(self, item: Datagram) -> None:
        if self.closed:
            return
        if len(self._items) >= self._capacity:
            self._items.popleft()
            self._stats.dropped_queue_full += 1
        self._items.append(item)
        self._stats.datagrams_in += 1
        self._wake()

    def close(self) -> None:
        self.closed = True
        self._wake()

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def get(self) -> Datagram:
        while not self._items:
            if self.closed:
                raise TransportClosedError("transport closed")
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        return self._items.popleft()


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, inbox: _Inbox, stats: TransportStats) -> None:
        self._inbox = inbox
        self._stats = stats

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        self._inbox.put(Datagram(bytes(data), (str(addr[0]), int(addr[1]))))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable and the like: the peer is not there (yet); keep going.
        self._stats.send_errors += 1

    def connection_lost(self, exc: Exception | None) -> None:
        self._inbox.close()


class UdpTransport:
    """An asyncio UDP socket bound to a local address; sends to any destination.

    Create with :meth:`open`. ``bind=("127.0.0.1", 0)`` picks a free port.
    """

    def __init__(self, transport: asyncio.DatagramTransport, inbox: _Inbox, stats: TransportStats) -> None:
        self._transport = transport
        self._inbox = inbox
        self.stats = stats
        self._inode: int | None = None

    @classmethod
    async def open(
        cls,
        bind: Address,
        *,
        queue_datagrams: int = DEFAULT_QUEUE_DATAGRAMS,
        receive_buffer_bytes: int = DEFAULT_RECEIVE_BUFFER_BYTES,
    ) -> UdpTransport:
        """Bind a UDP socket; ``receive_buffer_bytes`` 0 keeps the system's default SO_RCVBUF."""
        stats = TransportStats()
        inbox = _Inbox(queue_datagrams, stats)
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(inbox, stats), local_addr=bind, reuse_port=False
            )
        except OSError as exc:
            raise AddressError(f"cannot bind UDP {bind[0]}:{bind[1]}: {exc.strerror or exc}") from exc
        sock = transport.get_extra_info("socket")
        if sock is not None:
            if receive_buffer_bytes > 0:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
            # Linux reports twice the usable size (the bookkeeping overhead it reserves)
            stats.receive_buffer_bytes = int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
        udp = cls(transport, inbox, stats)
        udp._inode = os.fstat(sock.fileno()).st_ino if sock is not None else None
        return udp

    @property
    def local_address(self) -> Address:
        host, port = self._transport.get_extra_info("sockname")[:2]
        return str(host), int(port)

    def send_to(self, data: bytes, destination: Address) -> None:
        if self._transport.is_closing():
            raise TransportClosedError("UDP transport closed")
        try:
            self._transport.sendto(data, destination)
            self.stats.datagrams_out += 1
        except OSError:
            self.stats.send_errors += 1

    async def receive(self) -> Datagram:
        return await self._inbox.get()

    def poll_kernel_stats(self) -> None:
        """``stats.kernel_drops`` from /proc/net/udp{,6} (left unchanged where that is unavailable)."""
        drops = kernel_udp_drops(self._inode) if self._inode is not None else None
        if drops is not None:
            self.stats.kernel_drops = drops

    def close(self) -> None:
        self._transport.close()
        self._inbox.close()


def kernel_udp_drops(inode: int) -> int | None:
    """The kernel's ``drops`` counter of the UDP socket with this inode (Linux), None if not found."""
    wanted = str(inode)
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(table, encoding="ascii") as f:
                next(f, None)
                for line in f:
                    fields = line.split()
                    if len(fields) >= 13 and fields[9] == wanted:
                        return int(fields[-1])
        except (OSError, ValueError):
            continue
    return None


class MemoryNetwork:
    """A loss-configurable in-memory datagram network for unit tests (the UDP twin).

    Args:
        loss_probability: probability that any datagram is silently lost.
        seed: seed of the loss process.
    """

    def __init__(self, loss_probability: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= loss_probability <= 1.0:
            raise ValueError("loss_probability must be in [0, 1]")
        self.loss_probability = loss_probability
        self._rng = random.Random(seed)
        self._nodes: dict[Address, MemoryTransport] = {}
        self._next_port = 40000

    def open(
        self, bind: Address | None = None, *, queue_datagrams: int = DEFAULT_QUEUE_DATAGRAMS
    ) -> MemoryTransport:
        if bind is None or bind[1] == 0:
            host = "127.0.0.1" if bind is None else bind[0]
            while (host, self._next_port) in self._nodes:
                self._next_port += 1
            bind = (host, self._next_port)
        if bind in self._nodes:
            raise AddressError(f"address {bind[0]}:{bind[1]} already in use")
        node = MemoryTransport(self, bind, queue_datagrams)
        self._nodes[bind] = node
        return node

    def _deliver(self, data: bytes, source: Address, destination: Address) -> None:
        if self.loss_probability and self._rng.random() < self.loss_probability:
            return
        node = self._nodes.get(destination)
        if node is not None:
            node._inbox.put(Datagram(bytes(data), source))

    def _remove(self, address: Address) -> None:
        self._nodes.pop(address, None)


class MemoryTransport:
    """An endpoint on a :class:`MemoryNetwork`; same contract as :class:`UdpTransport`."""

    def __init__(self, network: MemoryNetwork, address: Address, queue_datagrams: int) -> None:
        self._network = network
        self._address = address
        self.stats = TransportStats()
        self._inbox = _Inbox(queue_datagrams, self.stats)

    @property
    def local_address(self) -> Address:
        return self._address

    def send_to(self, data: bytes, destination: Address) -> None:
        if self._inbox.closed:
            raise TransportClosedError("memory transport closed")
        self.stats.datagrams_out += 1
        self._network._deliver(data, self._address, destination)

    async def receive(self) -> Datagram:
        return await self._inbox.get()

    def poll_kernel_stats(self) -> None:
        """Nothing to refresh: the in-memory network has no kernel."""

    def close(self) -> None:
        with contextlib.suppress(KeyError):
            self._network._remove(self._address)
        self._inbox.close()
