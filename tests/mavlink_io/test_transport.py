"""Transport contract tests, run against both the real UDP socket and the in-memory twin."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Awaitable, Callable

import pytest

from mavlink_io import (
    AddressError,
    DatagramTransport,
    MemoryNetwork,
    TransportClosedError,
    UdpTransport,
    parse_address,
)

Opener = Callable[[], Awaitable[DatagramTransport]]


@pytest.fixture(params=["udp", "memory"])
async def opener(request: pytest.FixtureRequest) -> AsyncIterator[Opener]:
    network = MemoryNetwork()
    opened: list[DatagramTransport] = []

    async def open_one() -> DatagramTransport:
        t: DatagramTransport
        if request.param == "udp":
            t = await UdpTransport.open(("127.0.0.1", 0))
        else:
            t = network.open(("127.0.0.1", 0))
        opened.append(t)
        return t

    yield open_one
    for t in opened:
        t.close()


async def test_round_trip_and_source_address(opener: Opener) -> None:
    a, b = await opener(), await opener()
    a.send_to(b"hello", b.local_address)
    got = await asyncio.wait_for(b.receive(), 2.0)
    assert got.data == b"hello"
    assert got.source == a.local_address
    b.send_to(b"back", got.source)
    assert (await asyncio.wait_for(a.receive(), 2.0)).data == b"back"


async def test_a_datagram_carries_when_it_arrived(opener: Opener) -> None:
    a, b = await opener(), await opener()
    before = time.monotonic()
    a.send_to(b"x", b.local_address)
    got = await asyncio.wait_for(b.receive(), 2.0)
    assert before - 0.002 <= got.received_s <= time.monotonic()


async def test_udp_stamps_the_kernels_arrival_not_the_late_read() -> None:
    """A receiver busy for 0.2 s (the event loop blocked) reads the datagram late; its stamp is
    still the kernel's, taken when it reached the socket during the send."""
    a, b = await UdpTransport.open(("127.0.0.1", 0)), await UdpTransport.open(("127.0.0.1", 0))
    try:
        assert b.receive_stamps
        sent = []
        for i in range(3):
            sent.append(time.monotonic())
            a.send_to(bytes([i]), b.local_address)
            time.sleep(0.1)  # noqa: ASYNC251  (blocks the loop on purpose: nothing is read meanwhile)
        got = [await asyncio.wait_for(b.receive(), 2.0) for _ in range(3)]
        read = time.monotonic()
        assert [g.data for g in got] == [b"\x00", b"\x01", b"\x02"]
        for g, t in zip(got, sent, strict=True):
            assert t - 0.002 <= g.received_s < t + 0.05
        assert read - got[0].received_s >= 0.29
    finally:
        a.close()
        b.close()


async def test_receive_raises_after_close(opener: Opener) -> None:
    a = await opener()
    waiter = asyncio.ensure_future(a.receive())
    await asyncio.sleep(0)
    a.close()
    with pytest.raises(TransportClosedError):
        await asyncio.wait_for(waiter, 2.0)
    with pytest.raises(TransportClosedError):
        a.send_to(b"x", ("127.0.0.1", 9))


async def test_full_queue_drops_oldest() -> None:
    network = MemoryNetwork()
    a = network.open()
    b = network.open(queue_datagrams=3)
    for i in range(5):
        a.send_to(bytes([i]), b.local_address)
    got = [(await b.receive()).data for _ in range(3)]
    assert got == [b"\x02", b"\x03", b"\x04"]
    assert b.stats.dropped_queue_full == 2


async def test_memory_loss_rate_matches_configuration() -> None:
    network = MemoryNetwork(loss_probability=0.2, seed=1)
    a, b = network.open(), network.open(queue_datagrams=10000)
    for _ in range(5000):
        a.send_to(b"x", b.local_address)
    assert b.stats.datagrams_in == pytest.approx(4000, abs=150)


async def test_udp_send_to_nobody_does_not_raise() -> None:
    a = await UdpTransport.open(("127.0.0.1", 0))
    try:
        for _ in range(3):
            a.send_to(b"x", ("127.0.0.1", 9))  # discard port: nobody listens
        await asyncio.sleep(0.05)
    finally:
        a.close()


async def test_bind_conflict_is_a_clear_error() -> None:
    a = await UdpTransport.open(("127.0.0.1", 0))
    try:
        with pytest.raises(AddressError, match="cannot bind"):
            await UdpTransport.open(a.local_address)
    finally:
        a.close()


@pytest.mark.parametrize("text", ["nohost", ":14550", "host:port", "host:70000"])
def test_parse_address_rejects(text: str) -> None:
    with pytest.raises(AddressError):
        parse_address(text)


def test_parse_address_accepts() -> None:
    assert parse_address("127.0.0.1:14550") == ("127.0.0.1", 14550)
