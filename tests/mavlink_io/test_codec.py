"""The codec against pymavlink's own parser and packer (an independent peer), and hostile input."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_io import MavlinkCodec, SigningConfig, dialect, signing_key_from_passphrase

KEY = signing_key_from_passphrase("test passphrase")


def reference_peer(system: int, component: int) -> dialect.MAVLink:
    """A plain pymavlink MAVLink object: the independent implementation we talk to."""
    mav = dialect.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.robust_parsing = True
    return mav


def heartbeat() -> dialect.MAVLink_heartbeat_message:
    return dialect.MAVLink_heartbeat_message(
        dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_ACTIVE, 3
    )


def test_packed_bytes_parse_in_pymavlink_with_identity_and_sequence() -> None:
    codec = MavlinkCodec(255, 190)
    peer = reference_peer(1, 1)
    seqs = []
    for _ in range(3):
        msgs = peer.parse_buffer(codec.pack(heartbeat()))
        assert msgs is not None
        assert len(msgs) == 1
        msg = msgs[0]
        assert msg.get_type() == "HEARTBEAT"
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == (255, 190)
        seqs.append(msg.get_seq())
    assert seqs == [0, 1, 2]


def test_other_component_id_is_stamped() -> None:
    codec = MavlinkCodec(2, 1)
    msg = dialect.MAVLink_camera_tracking_geo_status_message(
        2, 351234567, -1201234567, 3.5, 4.0, 5.0, *([math.nan] * 4), 60.0, math.nan, math.nan, 0
    )
    parsed = reference_peer(255, 190).parse_buffer(codec.pack(msg, source_component=100))
    assert parsed is not None
    assert parsed[0].get_srcComponent() == 100
    assert parsed[0].lat == 351234567
    assert math.isnan(parsed[0].vel_n)


@given(
    roll=st.floats(-3.0, 3.0), time_boot_ms=st.integers(0, 2**32 - 1), junk=st.binary(min_size=0, max_size=40)
)
@settings(max_examples=60, deadline=None)
def test_parse_recovers_messages_around_garbage(roll: float, time_boot_ms: int, junk: bytes) -> None:
    peer = reference_peer(1, 1)
    att = dialect.MAVLink_attitude_message(time_boot_ms, roll, 0.1, -0.2, 0.0, 0.0, 0.0)
    packet = att.pack(peer)
    codec = MavlinkCodec(255, 190)
    # garbage that cannot start a packet, then a good packet
    cleaned = bytes(b for b in junk if b not in (0xFD, 0xFE))
    msgs = codec.parse(cleaned + packet, peer=("127.0.0.1", 1))
    assert [m.get_type() for m in msgs] == ["ATTITUDE"]
    assert msgs[0].time_boot_ms == time_boot_ms
    assert msgs[0].roll == pytest.approx(roll, rel=1e-6, abs=1e-6)
    assert codec.stats.bad_data == (1 if cleaned else 0)


@given(data=st.binary(min_size=0, max_size=300))
@settings(max_examples=200, deadline=None)
def test_parse_never_raises_on_arbitrary_bytes(data: bytes) -> None:
    codec = MavlinkCodec(255, 190)
    codec.parse(data, peer="fuzz")
    codec.parse(data + data, peer="fuzz")
    assert codec.stats.datagrams_in == 2


def test_bad_crc_and_truncation_are_counted_and_dropped() -> None:
    peer = reference_peer(1, 1)
    good = heartbeat().pack(peer)
    corrupt = bytearray(good)
    corrupt[12] ^= 0xFF  # payload byte: CRC now fails
    codec = MavlinkCodec(255, 190)
    assert codec.parse(bytes(corrupt)) == []
    assert codec.stats.bad_data == 1
    assert codec.parse(good[:-3]) == []
    assert codec.stats.truncated == 1
    # the truncated remainder does not poison the next datagram
    assert [m.get_type() for m in codec.parse(heartbeat().pack(peer))] == ["HEARTBEAT"]


def test_parser_state_is_per_peer() -> None:
    a, b = reference_peer(1, 1), reference_peer(2, 1)
    codec = MavlinkCodec(255, 190)
    pa, pb = heartbeat().pack(a), heartbeat().pack(b)
    # half a packet from peer A then a whole one from B: B's must still decode
    assert codec.parse(pa[:5], peer="A") == []
    assert [m.get_srcSystem() for m in codec.parse(pb, peer="B")] == [2]


def test_signed_messages_verify_in_pymavlink_and_unsigned_are_rejected_when_required() -> None:
    signer = MavlinkCodec(255, 190, signing=SigningConfig(KEY, link_id=3))
    vehicle = MavlinkCodec(1, 1, signing=SigningConfig(KEY, accept_unsigned=False))
    signed = signer.pack(heartbeat())
    # pymavlink with the same key accepts it and sees a signature
    ref = reference_peer(1, 1)
    ref.signing.secret_key = KEY
    msgs = ref.parse_buffer(signed)
    assert msgs is not None
    assert msgs[0].get_type() == "HEARTBEAT"
    assert ref.signing.goodsig_count == 1
    assert [m.get_type() for m in vehicle.parse(signed, peer="gcs")] == ["HEARTBEAT"]
    # an unsigned injector is refused and counted
    unsigned = MavlinkCodec(255, 190).pack(heartbeat())
    assert vehicle.parse(unsigned, peer="injector") == []
    assert vehicle.stats.signature_rejected == 1
    # a wrong key is refused too
    wrong = MavlinkCodec(255, 190, signing=SigningConfig(signing_key_from_passphrase("other")))
    assert vehicle.parse(wrong.pack(heartbeat()), peer="wrong") == []
    assert vehicle.stats.signature_rejected == 2


def test_unsigned_accepted_when_allowed() -> None:
    vehicle = MavlinkCodec(1, 1, signing=SigningConfig(KEY, accept_unsigned=True))
    msgs = vehicle.parse(MavlinkCodec(255, 190).pack(heartbeat()), peer="gcs")
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert vehicle.stats.unsigned_accepted == 1


def test_signing_config_validates() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        SigningConfig(b"short")
    with pytest.raises(ValueError, match="link_id"):
        SigningConfig(KEY, link_id=300)
