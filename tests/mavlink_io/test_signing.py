"""MAVLink 2 signing as the specification intends: replay state per (sysid, compid, link id) stream,
whatever address a packet comes from; the signature checked before a stream moves; counters."""

from __future__ import annotations

import tracemalloc

from mavlink_io import MavlinkCodec, SignatureVerdict, SigningConfig, SigningVerifier, dialect
from mavlink_io.signing import NEW_STREAM_WINDOW, signing_key_from_passphrase

KEY = signing_key_from_passphrase("test passphrase")
NOW = 400_000_000_000  # a fixed signing timestamp (10 us units)


def heartbeat(mode: int = 15) -> dialect.MAVLink_heartbeat_message:
    return dialect.MAVLink_heartbeat_message(1, 3, 129, mode, 4, 3)


def aircraft(link_id: int = 0, start: int = NOW, key: bytes = KEY) -> MavlinkCodec:
    return MavlinkCodec(
        1, 1, signing=SigningConfig(key, link_id=link_id, initial_timestamp=start), signing_clock=lambda: 0
    )


def gcs(accept_unsigned: bool = False) -> MavlinkCodec:
    return MavlinkCodec(
        255, 190, signing=SigningConfig(KEY, accept_unsigned=accept_unsigned), signing_clock=lambda: NOW
    )


def test_a_replay_from_another_address_is_refused_and_counted() -> None:
    plane, daemon = aircraft(), gcs()
    packet = plane.pack(heartbeat())
    assert len(daemon.parse(packet, peer=("127.0.0.1", 14551))) == 1
    # the same bytes from another address: a replay on the same stream, refused
    assert daemon.parse(packet, peer=("127.0.0.1", 40000)) == []
    assert daemon.stats.replayed == 1
    assert daemon.stats.signature_rejected == 1
    # an older genuine packet (captured earlier, delivered late) is refused too
    old = aircraft(start=NOW - 10).pack(heartbeat(12))
    assert daemon.parse(old, peer=("127.0.0.1", 40001)) == []
    assert daemon.stats.replayed == 2
    # the aircraft's next packet still passes
    msgs = daemon.parse(plane.pack(heartbeat()), peer=("127.0.0.1", 14551))
    assert [m.get_signed() for m in msgs] == [True]
    assert daemon.stats.signed_accepted == 2


def test_a_forged_future_timestamp_does_not_block_the_stream() -> None:
    """pymavlink advances the stream before checking the signature; we must not."""
    plane, daemon = aircraft(), gcs()
    assert daemon.parse(plane.pack(heartbeat()), peer="a")
    forged = bytearray(aircraft(start=NOW + 10**9, key=signing_key_from_passphrase("x")).pack(heartbeat()))
    assert daemon.parse(bytes(forged), peer="b") == []
    assert daemon.stats.bad_signature == 1
    assert daemon.parse(plane.pack(heartbeat()), peer="a")


def test_streams_are_per_sysid_compid_and_link_id() -> None:
    daemon = gcs()
    a, b = aircraft(link_id=0), aircraft(link_id=1)
    camera = a.pack(heartbeat(), source_component=100)
    assert daemon.parse(a.pack(heartbeat()), "radio")
    assert daemon.parse(camera, "camera")  # another component: its own stream
    # a second link of the same aircraft with an older clock is its own stream, accepted
    b_older = aircraft(link_id=1, start=NOW - 5_000).pack(heartbeat())
    assert daemon.parse(b_older, "lte")
    assert daemon.parse(b.pack(heartbeat()), "lte")
    assert daemon.verifier is not None
    assert daemon.verifier.stream_count == 3
    assert [m.get_link_id() for m in daemon.parse(a.pack(heartbeat()), "radio")] == [0]


def test_a_new_stream_more_than_a_minute_old_is_refused() -> None:
    daemon = gcs()
    stale = aircraft(start=NOW - NEW_STREAM_WINDOW - 1).pack(heartbeat())
    assert daemon.parse(stale, "x") == []
    assert daemon.stats.stale_new_stream == 1
    fresh_enough = aircraft(start=NOW - NEW_STREAM_WINDOW + 100).pack(heartbeat())
    assert daemon.parse(fresh_enough, "x")


def test_unsigned_and_wrong_key_refused_when_required_with_counters() -> None:
    daemon = gcs()
    assert daemon.parse(MavlinkCodec(1, 1).pack(heartbeat()), "x") == []
    assert daemon.parse(aircraft(key=bytes(32)).pack(heartbeat()), "x") == []
    s = daemon.stats
    assert (s.unsigned_rejected, s.bad_signature, s.signature_rejected) == (1, 1, 2)


def test_accept_unsigned_still_refuses_bad_and_replayed_signatures() -> None:
    daemon = gcs(accept_unsigned=True)
    plane = aircraft()
    packet = plane.pack(heartbeat())
    assert daemon.parse(packet, "a")
    assert daemon.parse(packet, "b") == []  # a replayed signed packet is not "unsigned"
    assert daemon.parse(aircraft(key=bytes(32)).pack(heartbeat()), "c") == []
    msgs = daemon.parse(MavlinkCodec(1, 1).pack(heartbeat()), "d")
    assert [m.get_signed() for m in msgs] == [False]
    s = daemon.stats
    assert (s.replayed, s.bad_signature, s.unsigned_accepted) == (1, 1, 1)


def test_verifier_stream_table_is_bounded() -> None:
    verifier = SigningVerifier(KEY, clock=lambda: NOW, max_streams=8)
    for sysid in range(1, 30):
        cfg = SigningConfig(KEY, initial_timestamp=NOW)
        signer = MavlinkCodec(sysid, 1, signing=cfg, signing_clock=lambda: 0)
        packet = signer.pack(heartbeat())
        assert verifier.verify(packet)[0] is SignatureVerdict.VALID
    assert verifier.stream_count == 8
    assert verifier.stats.streams_forgotten == 21


def test_a_thousand_senders_leave_no_state() -> None:
    """Before: one pymavlink parser per source address (~4 KB each), never released."""
    daemon = gcs(accept_unsigned=True)
    plane = MavlinkCodec(1, 1)
    packet = plane.pack(heartbeat())
    for port in range(200):  # warm up allocator and caches
        daemon.parse(packet, ("127.0.0.1", port))
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for port in range(1_000):
            daemon.parse(packet, ("127.0.0.1", 10_000 + port))
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert daemon.stats.messages_in == 1_200
    assert grown < 100_000, grown


def test_outgoing_timestamps_follow_the_clock() -> None:
    """pymavlink adds 1 (10 us) per packet: after a long run a restarted peer would see our stream as
    a new stream more than a minute old and refuse it."""
    now = [NOW]
    cfg = SigningConfig(KEY, initial_timestamp=NOW)
    signer = MavlinkCodec(1, 1, signing=cfg, signing_clock=lambda: now[0])
    signer.pack(heartbeat())
    now[0] += 10 * NEW_STREAM_WINDOW  # ten minutes later
    packet = signer.pack(heartbeat())
    assert int.from_bytes(packet[-12:-6], "little") == now[0]
    fresh_peer = MavlinkCodec(255, 190, signing=SigningConfig(KEY), signing_clock=lambda: now[0])
    assert fresh_peer.parse(packet, "x")
