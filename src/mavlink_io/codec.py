"""Sans-I/O MAVLink 2 codec on pymavlink's ``ardupilotmega`` dialect.

A :class:`MavlinkCodec` turns datagrams into messages and messages into bytes; it never touches a
socket or a clock (the signing timestamp source is injected). Parsing keeps one pymavlink parser state
per remote peer (sequence numbers, signing stream timestamps), so several vehicles behind one port do
not disturb each other. Garbage, bad CRCs, unknown message ids, bad signatures and rejected unsigned
packets are counted in :class:`CodecStats` and dropped: ``parse`` never raises on input.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as dialect

__all__ = [
    "CodecStats",
    "MavlinkCodec",
    "MavlinkMessage",
    "SigningConfig",
    "dialect",
    "signing_key_from_passphrase",
    "signing_timestamp_now",
]

#: A decoded pymavlink message (``dialect.MAVLink_message`` subclass).
MavlinkMessage = Any

# MAVLink signing timestamps count 10 us units since 2015-01-01T00:00:00Z.
_SIGNING_EPOCH_UNIX_S = 1420070400.0


def signing_timestamp_now() -> int:
    """The current MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((time.time() - _SIGNING_EPOCH_UNIX_S) * 1e5)


def signing_key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key MAVProxy derives from a passphrase (SHA-256 of its UTF-8 bytes)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 message signing.

    Attributes:
        secret_key: 32-byte shared secret.
        link_id: link id written into outgoing signatures (0-255).
        sign_outgoing: sign every packed message.
        accept_unsigned: accept incoming unsigned (or badly signed) packets; False enforces signing.
        initial_timestamp: first outgoing signing timestamp; defaults to the wall clock at creation.
            Must keep increasing across restarts, which the wall clock gives.
    """

    secret_key: bytes
    link_id: int = 0
    sign_outgoing: bool = True
    accept_unsigned: bool = False
    initial_timestamp: int | None = None

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ValueError(f"signing secret_key must be 32 bytes, got {len(self.secret_key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"signing link_id must be in 0..255, got {self.link_id}")


@dataclass(slots=True)
class CodecStats:
    """Counters of one codec; all monotonically increasing."""

    datagrams_in: int = 0
    bytes_in: int = 0
    messages_in: int = 0
    bad_data: int = 0
    truncated: int = 0
    signature_rejected: int = 0
    unsigned_accepted: int = 0
    messages_out: int = 0
    bytes_out: int = 0


class _ByteSink:
    """File-like object that pymavlink's ``send`` writes into."""

    __slots__ = ("chunks",)

    def __init__(self) -> None:
        self.chunks: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.chunks.append(bytes(data))


class MavlinkCodec:
    """MAVLink 2 parser (one state per peer) and packer (one outgoing sequence) for one identity.

    Args:
        source_system: system id of this side (e.g. 255 for a GCS, 1.. for a vehicle).
        source_component: component id of this side (e.g. 190 for a GCS, 1 for an autopilot).
        signing: optional signing configuration for both directions.
        on_rejected: called with the peer key whenever a packet is dropped (for logging).
    """

    def __init__(
        self,
        source_system: int,
        source_component: int,
        *,
        signing: SigningConfig | None = None,
        on_rejected: Callable[[Hashable, str], None] | None = None,
    ) -> None:
        if not 0 <= source_system <= 255 or not 0 <= source_component <= 255:
            raise ValueError("source_system and source_component must be in 0..255")
        self.source_system = source_system
        self.source_component = source_component
        self.signing = signing
        self.stats = CodecStats()
        self._on_rejected = on_rejected
        self._sink = _ByteSink()
        self._packers: dict[int, Any] = {}
        self._parsers: dict[Hashable, Any] = {}
        self._packer(source_component)

    # -- packing ---------------------------------------------------------------------------------
    def _new_mavlink(self, component: int) -> Any:
        mav = dialect.MAVLink(self._sink, srcSystem=self.source_system, srcComponent=component)
        mav.robust_parsing = True
        if self.signing is not None:
            cfg = self.signing
            mav.signing.secret_key = cfg.secret_key
            mav.signing.link_id = cfg.link_id
            mav.signing.sign_outgoing = cfg.sign_outgoing
            mav.signing.timestamp = (
                cfg.initial_timestamp if cfg.initial_timestamp is not None else signing_timestamp_now()
            )
            accept = cfg.accept_unsigned
            mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: accept
        return mav

    def _packer(self, component: int) -> Any:
        mav = self._packers.get(component)
        if mav is None:
            mav = self._new_mavlink(component)
            self._packers[component] = mav
        return mav

    def pack(self, message: MavlinkMessage, *, source_component: int | None = None) -> bytes:
        """Serialise ``message`` as MAVLink 2 from this identity (optionally another component id,
        e.g. a vehicle's camera component 100), signing it when configured."""
        component = self.source_component if source_component is None else source_component
        mav = self._packer(component)
        self._sink.chunks.clear()
        mav.send(message)
        data = b"".join(self._sink.chunks)
        self._sink.chunks.clear()
        self.stats.messages_out += 1
        self.stats.bytes_out += len(data)
        return data

    # -- parsing ---------------------------------------------------------------------------------
    def parse(self, data: bytes, peer: Hashable = None) -> list[MavlinkMessage]:
        """Decode every valid message in one datagram from ``peer``; drop and count the rest.

        A datagram is self-contained: bytes of a packet left incomplete at its end are discarded
        rather than joined with the next datagram.
        """
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        mav = self._parsers.get(peer)
        if mav is None:
            mav = self._new_mavlink(self.source_component)
            self._parsers[peer] = mav
        before_reject = mav.signing.reject_count
        before_unsigned = mav.signing.unsigned_count
        try:
            decoded = mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises a few non-MAVError errors on hostile input
            decoded = []
            self._drop(peer, f"parser error: {exc!r}")
        messages: list[MavlinkMessage] = []
        for msg in decoded:
            if msg.get_type() == "BAD_DATA":
                self._drop(peer, str(getattr(msg, "reason", "bad data")))
            else:
                messages.append(msg)
        if mav.buf_len() > 0:
            self.stats.truncated += 1
            self._reset_parser(mav)
            self._drop(peer, "truncated packet at end of datagram")
        self.stats.signature_rejected += mav.signing.reject_count - before_reject
        self.stats.unsigned_accepted += mav.signing.unsigned_count - before_unsigned
        self.stats.messages_in += len(messages)
        return messages

    def forget_peer(self, peer: Hashable) -> None:
        """Drop the parser state kept for ``peer``."""
        self._parsers.pop(peer, None)

    @staticmethod
    def _reset_parser(mav: Any) -> None:
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = dialect.HEADER_LEN_V1 + 2

    def _drop(self, peer: Hashable, reason: str) -> None:
        self.stats.bad_data += 1
        if self._on_rejected is not None:
            self._on_rejected(peer, reason)
