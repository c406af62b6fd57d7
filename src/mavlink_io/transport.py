"""Datagram transports: real UDP on asyncio, and an in-memory twin for unit tests.

Both implement :class:`DatagramTransport`: ``send_to`` never blocks, ``receive`` awaits the next
datagram. Inbound datagrams wait in a bounded queue; when it is full the oldest is dropped and counted,
so a slow consumer sees fresh data rather than stale backlog.

Every datagram carries the time it reached the socket (``Datagram.received_s``, on
``time.monotonic``'s clock): the kernel's receive time stamp where the system gives one
(``SO_TIMESTAMPNS`` on Linux), else the time it was read. A receiver
that is busy, or descheduled on a loaded machine, reads datagrams late and in bursts; the kernel's
stamp still says when each one came, which is what placing a detection on its aircraft's clock and
pairing the aircraft's clocks need (gcs.vehicle.arrival_time_ms, gcs.clock_sync).

The UDP socket's kernel receive buffer is sized for bursts (``SO_RCVBUF``; Linux caps the request at
``net.core.rmem_max`` and the granted size is in the statistics), and datagrams the kernel dropped
because that buffer was full are counted from ``/proc/net/udp`` (the ``drops`` column of the socket's
inode) by :meth:`UdpTransport.poll_kernel_stats`: call it periodically (it reads one small file).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import platform
import random
import socket
import struct
import sys
import time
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
    """One received datagram, where it came from, and when it reached the socket (``received_s``,
    time.monotonic's clock: the kernel's stamp where there is one, else when it was read)."""

    data: bytes
    source: Address
    received_s: float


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


#: datagrams read per wake-up of the socket (then the event loop runs other work before the rest).
_READS_PER_WAKE = 64
#: datagrams waiting for room in the kernel's send buffer; beyond this they are dropped and counted.
_SEND_BACKLOG = 1024
#: the largest UDP payload.
_MAX_DATAGRAM = 65_535
#: Linux's SO_TIMESTAMPNS and SO_TIMESTAMP (their control messages have the same numbers), which
#: Python's socket module does not name, on the architectures that use the generic values (not
#: alpha, mips, parisc, sparc); each stamps with a struct timespec / timeval of two C longs.
_LINUX_STAMP_OPTIONS = ((35, 1e-9), (29, 1e-6))
_GENERIC_SOCKET_ABI = (
    "x86_64", "i386", "i486", "i586", "i686", "aarch64", "arm", "riscv", "ppc", "s390", "loongarch"
)


#: a kernel stamp older than this when read is not believed (the real-time clock was stepped) [s].
_MAX_STAMP_AGE_S = 60.0


#: the two clocks are compared only from readings this close together on the monotonic clock [s].
_CLOCK_PAIR_S = 2e-4


def _real_minus_monotonic(previous: float | None) -> float:
    """``time.time() - time.monotonic()`` now, from a real-time reading bracketed by two monotonic
    ones at most 0.2 ms apart: a process descheduled between two readings (a loaded machine) would
    otherwise shift every stamp of a wake-up by as long as it was away. ``previous`` when no
    bracket is that tight in three tries."""
    for _ in range(3):
        before = time.monotonic()
        real = time.time()
        after = time.monotonic()
        if after - before <= _CLOCK_PAIR_S:
            return real - 0.5 * (before + after)
    return real - 0.5 * (before + after) if previous is None else previous


def _enable_receive_stamps(sock: socket.socket) -> tuple[int, str, float, int] | None:
    """Ask the kernel to stamp every datagram it receives on ``sock``; (control message type, its
    struct format, seconds per unit of the fraction, its size), or None where that is not known to
    work (then datagrams carry the time they were read)."""
    if not sys.platform.startswith("linux") or not platform.machine().startswith(_GENERIC_SOCKET_ABI):
        return None
    for option, unit in _LINUX_STAMP_OPTIONS:
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, 1)
        except OSError:
            continue
        return option, "@ll", unit, struct.calcsize("@ll")
    return None


def _kernel_stamp_s(
    ancillary: list[tuple[int, int, bytes]], stamps: tuple[int, str, float, int]
) -> float | None:
    """The kernel's receive stamp among a datagram's control messages [s, real-time clock], or None."""
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == stamps[0] and len(payload) >= stamps[3]:
            whole, fraction = struct.unpack_from(stamps[1], payload)
            return float(whole + fraction * stamps[2])
    return None


#: one socket with receive stamps kept open for the life of the process (see _arrival_stamps_on)
_keeper: socket.socket | None = None
_keeper_ready = False
#: how long opening the first socket waits for the kernel to stamp arrivals [s]
_STAMP_WAIT_S = 1.0


async def _arrival_stamps_on() -> bool:
    """Make the kernel stamp datagrams when they arrive, not when they are read.

    Linux turns its receive time stamping on some time after the first socket asks for it (a
    deferred job, late on a loaded machine) and off when the last such socket closes; until then a
    datagram is stamped when it is read. One socket asking for stamps is therefore kept open for the
    life of the process, and the first call waits, at most 1 s, until a datagram it sends itself on
    loopback comes back stamped at its arrival. False when that never happens (then datagrams carry
    the time they were read, as on systems without stamps)."""
    global _keeper, _keeper_ready
    if _keeper_ready:
        return True
    if _keeper is None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.bind(("127.0.0.1", 0))
        if _enable_receive_stamps(sock) is None:
            sock.close()
            return False
        _keeper = sock
    stamps = _enable_receive_stamps(_keeper)
    assert stamps is not None
    deadline = time.monotonic() + _STAMP_WAIT_S
    while time.monotonic() < deadline:
        sent = time.time()
        try:
            _keeper.sendto(b"stamp probe", _keeper.getsockname())
        except OSError:
            return False
        await asyncio.sleep(0.005)
        with contextlib.suppress(BlockingIOError, InterruptedError):
            while True:  # every probe sent so far; the last one tells
                _, ancillary, _, _ = _keeper.recvmsg(64, socket.CMSG_SPACE(stamps[3]))
                stamp = _kernel_stamp_s(ancillary, stamps)
                if stamp is not None and stamp < sent + 0.004 <= time.time():
                    _keeper_ready = True
        if _keeper_ready:
            return True
    return False


class UdpTransport:
    """A UDP socket bound to a local address, read and written on the running event loop; sends to
    any destination.

    Create with :meth:`open`. ``bind=("127.0.0.1", 0)`` picks a free port. Each wake-up of the
    socket reads up to 64 datagrams with their kernel receive stamps (``recvmsg``); a send that finds
    the kernel's send buffer full waits in a bounded backlog (1024 datagrams, then dropped and
    counted in ``stats.send_errors``), as do errors the network reports (ICMP unreachable).
    """

    def __init__(
        self, sock: socket.socket, inbox: _Inbox, stats: TransportStats, loop: asyncio.AbstractEventLoop
    ) -> None:
        self._sock = sock
        self._inbox = inbox
        self.stats = stats
        self._loop = loop
        self._closed = False
        self._backlog: deque[tuple[bytes, Address]] = deque()
        self._stamps = _enable_receive_stamps(sock)
        self._real_minus_mono: float | None = None
        self._ancillary = socket.CMSG_SPACE(self._stamps[3]) if self._stamps else 0
        self._inode = os.fstat(sock.fileno()).st_ino
        loop.add_reader(sock.fileno(), self._read_ready)

    @classmethod
    async def open(
        cls,
        bind: Address,
        *,
        queue_datagrams: int = DEFAULT_QUEUE_DATAGRAMS,
        receive_buffer_bytes: int = DEFAULT_RECEIVE_BUFFER_BYTES,
    ) -> UdpTransport:
        """Bind a UDP socket; ``receive_buffer_bytes`` 0 keeps the system's default SO_RCVBUF."""
        loop = asyncio.get_running_loop()
        host, port = bind
        try:
            infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE)
        except OSError as exc:
            raise AddressError(f"cannot bind UDP {host}:{port}: {exc.strerror or exc}") from exc
        family, _, proto, _, address = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM, proto)
        try:
            sock.setblocking(False)
            sock.bind(address)
        except OSError as exc:
            sock.close()
            raise AddressError(f"cannot bind UDP {host}:{port}: {exc.strerror or exc}") from exc
        stats = TransportStats()
        if receive_buffer_bytes > 0:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
        # Linux reports twice the usable size (the bookkeeping overhead it reserves)
        stats.receive_buffer_bytes = int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
        udp = cls(sock, _Inbox(queue_datagrams, stats), stats, loop)
        if udp._stamps is not None:
            await _arrival_stamps_on()
        return udp

    @property
    def local_address(self) -> Address:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def receive_stamps(self) -> bool:
        """Whether the kernel stamps the datagrams' arrival (else they carry the time they were read)."""
        return self._stamps is not None

    def send_to(self, data: bytes, destination: Address) -> None:
        if self._closed:
            raise TransportClosedError("UDP transport closed")
        if self._backlog:
            self._queue(data, destination)
            return
        try:
            self._sock.sendto(data, destination)
            self.stats.datagrams_out += 1
        except (BlockingIOError, InterruptedError):
            self._queue(data, destination)
            self._loop.add_writer(self._sock.fileno(), self._write_ready)
        except OSError:
            self.stats.send_errors += 1

    def _queue(self, data: bytes, destination: Address) -> None:
        if len(self._backlog) >= _SEND_BACKLOG:
            self.stats.send_errors += 1
            return
        self._backlog.append((bytes(data), destination))

    def _write_ready(self) -> None:
        while self._backlog:
            data, destination = self._backlog[0]
            try:
                self._sock.sendto(data, destination)
                self.stats.datagrams_out += 1
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.stats.send_errors += 1
            self._backlog.popleft()
        self._loop.remove_writer(self._sock.fileno())

    def _read_ready(self) -> None:
        stamps = self._stamps
        mono_now = time.monotonic()
        real_now = 0.0
        if stamps is not None:
            # the kernel stamps on the system's real-time clock: moved onto the monotonic one
            self._real_minus_mono = _real_minus_monotonic(self._real_minus_mono)
            real_now = mono_now + self._real_minus_mono
        for _ in range(_READS_PER_WAKE):
            try:
                data, ancillary, _flags, addr = self._sock.recvmsg(_MAX_DATAGRAM, self._ancillary)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                # an error the network reported for an earlier send (ICMP port unreachable: the
                # peer is not there yet): counted, and the socket goes on
                self.stats.send_errors += 1
                continue
            received = mono_now
            stamp = None if stamps is None else _kernel_stamp_s(ancillary, stamps)
            if stamp is not None and -_CLOCK_PAIR_S <= real_now - stamp <= _MAX_STAMP_AGE_S:
                received = mono_now - max(real_now - stamp, 0.0)  # (else the clock was stepped)
            self._inbox.put(Datagram(data, (str(addr[0]), int(addr[1])), received))

    async def receive(self) -> Datagram:
        return await self._inbox.get()

    def poll_kernel_stats(self) -> None:
        """``stats.kernel_drops`` from /proc/net/udp{,6} (left unchanged where that is unavailable)."""
        drops = kernel_udp_drops(self._inode)
        if drops is not None:
            self.stats.kernel_drops = drops

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._loop.remove_reader(self._sock.fileno())
            self._loop.remove_writer(self._sock.fileno())
            self._backlog.clear()
            self._sock.close()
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
            node._inbox.put(Datagram(bytes(data), source, time.monotonic()))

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
