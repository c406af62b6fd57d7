"""Sans-I/O MAVLink 2 codec on pymavlink's ``ardupilotmega`` dialect.

A :class:`MavlinkCodec` turns datagrams into messages and messages into bytes; it never touches a
socket or a clock (the signing timestamp source is injected). Garbage, bad CRCs, unknown message ids,
bad signatures, replays and rejected unsigned packets are counted in :class:`CodecStats` and dropped:
``parse`` never raises on input.

No state is kept per source address: a datagram is self-contained (bytes of a packet left incomplete
at its end are discarded), so one parser serves every peer, and the only state that outlives a
datagram, signing's replay protection, belongs to the ``(sysid, compid, link_id)`` stream whatever
address it comes from (:mod:`mavlink_io.signing`). Memory does not grow with the number of senders.
Accepted signed messages carry ``get_signed() == True`` and their ``get_link_id()``.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as dialect

from mavlink_io.signing import (
    SignatureVerdict,
    SigningVerifier,
    signing_key_from_passphrase,
    signing_timestamp_now,
)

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

@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 message signing.

    Attributes:
        secret_key: 32-byte shared secret.
        link_id: link id written into outgoing signatures (0-255).
        sign_outgoing: sign every packed message.
        accept_unsigned: accept incoming unsigned packets; False enforces signing. Signed packets that
            fail verification (wrong key, replayed, stale new stream) are refused either way.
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
    """Counters of one codec; all monotonically increasing.

    ``signature_rejected`` is the sum of the signing refusals: ``unsigned_rejected`` (no signature
    while signing is required), ``bad_signature`` (wrong key or altered), ``replayed`` (not newer
    than its stream's newest, from any address) and ``stale_new_stream`` (a new stream more than a
    minute behind our timestamp).
    """

    datagrams_in: int = 0
    bytes_in: int = 0
    messages_in: int = 0
    bad_data: int = 0
    truncated: int = 0
    signature_rejected: int = 0
    unsigned_accepted: int = 0
    signed_accepted: int = 0
    unsigned_rejected: int = 0
    bad_signature: int = 0
    replayed: int = 0
    stale_new_stream: int = 0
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
    """MAVLink 2 parser (shared by all peers) and packer (one outgoing sequence) for one identity.

    Args:
        source_system: system id of this side (e.g. 255 for a GCS, 1.. for a vehicle).
        source_component: component id of this side (e.g. 190 for a GCS, 1 for an autopilot).
        signing: optional signing configuration for both directions.
        on_rejected: called with the peer key whenever a packet is dropped (for logging).
        signing_clock: our signing timestamp source (default: the wall clock): outgoing timestamps
            never fall behind it, and incoming new streams are judged against it.
    """

    def __init__(
        self,
        source_system: int,
        source_component: int,
        *,
        signing: SigningConfig | None = None,
        on_rejected: Callable[[Hashable, str], None] | None = None,
        signing_clock: Callable[[], int] = signing_timestamp_now,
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
        self._signing_clock = signing_clock
        self.verifier = (
            SigningVerifier(signing.secret_key, clock=signing_clock) if signing is not None else None
        )
        # no signing key on the parser: signatures are checked by self.verifier (see module doc)
        self._parser = dialect.MAVLink(self._sink, srcSystem=source_system, srcComponent=source_component)
        self._parser.robust_parsing = True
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
        if self.signing is not None:
            # the spec's timestamp follows the clock: pymavlink only adds 1 per packet, so a long run
            # would fall behind and a freshly started peer would refuse it as a stale new stream
            mav.signing.timestamp = max(mav.signing.timestamp, self._signing_clock())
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
        rather than joined with the next datagram. ``peer`` only names the sender in ``on_rejected``.
        """
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        mav = self._parser
        try:
            decoded = mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises a few non-MAVError errors on hostile input
            decoded = []
            self._drop(peer, f"parser error: {exc!r}")
        messages: list[MavlinkMessage] = []
        for msg in decoded:
            if msg.get_type() == "BAD_DATA":
                self._drop(peer, str(getattr(msg, "reason", "bad data")))
            elif self._signature_accepted(msg, peer):
                messages.append(msg)
        if mav.buf_len() > 0:
            self.stats.truncated += 1
            self._drop(peer, "truncated packet at end of datagram")
        self._reset_parser(mav)
        self.stats.messages_in += len(messages)
        return messages

    def _signature_accepted(self, msg: MavlinkMessage, peer: Hashable) -> bool:
        if self.verifier is None or self.signing is None:
            return True
        verdict, link_id = self.verifier.verify(msg.get_msgbuf())
        if verdict is SignatureVerdict.VALID:
            msg._signed = True
            msg._link_id = link_id
            self.stats.signed_accepted += 1
            return True
        if verdict is SignatureVerdict.UNSIGNED:
            if self.signing.accept_unsigned:
                self.stats.unsigned_accepted += 1
                return True
            self.stats.unsigned_rejected += 1
        elif verdict is SignatureVerdict.BAD_SIGNATURE:
            self.stats.bad_signature += 1
        elif verdict is SignatureVerdict.REPLAYED:
            self.stats.replayed += 1
        else:
            self.stats.stale_new_stream += 1
        self.stats.signature_rejected += 1
        if self._on_rejected is not None:
            self._on_rejected(peer, f"{msg.get_type()} from {msg.get_srcSystem()}/{msg.get_srcComponent()}: "
                                    f"signing: {verdict.value}")
        return False

    @staticmethod
    def _reset_parser(mav: Any) -> None:
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = dialect.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def _drop(self, peer: Hashable, reason: str) -> None:
        self.stats.bad_data += 1
        if self._on_rejected is not None:
            self._on_rejected(peer, reason)
