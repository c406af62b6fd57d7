"""MAVLink 2 message signing as the specification intends (mavlink.io, "Message Signing").

A signed packet ends with a 13-byte block: ``link_id`` (1), ``timestamp`` (6, little endian, 10 us
units since 2015-01-01 UTC) and ``signature`` (6): the first 48 bits of
``sha256(secret_key + header + payload + CRC + link_id + timestamp)``.

Replay protection is per *stream*, a stream being ``(sysid, compid, link_id)``, whatever the address
the packet came from: a packet whose timestamp is not newer than the newest seen on its stream is
refused, and a packet opening a new stream is refused when its timestamp is more than one minute
behind our own timestamp (the larger of our clock and the newest timestamp accepted).

Two deliberate differences from pymavlink 2.4's ``check_signature``, whose state is one per parser
(so, in a daemon keeping a parser per source address, per address):

- the signature is checked *before* the stream's timestamp is advanced: pymavlink advances it first,
  so one forged packet carrying a future timestamp would block the genuine stream;
- the stream table is shared by every source address (one :class:`SigningVerifier` per codec), so a
  copy of a genuine packet relayed from elsewhere is a replay, and it is bounded (least recently used
  streams are forgotten beyond :data:`MAX_STREAMS`; only validly signed packets create streams).
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

__all__ = [
    "MAX_STREAMS",
    "NEW_STREAM_WINDOW",
    "SignatureVerdict",
    "SigningStats",
    "SigningVerifier",
    "StreamKey",
    "signing_key_from_passphrase",
    "signing_timestamp_now",
]

# MAVLink signing timestamps count 10 us units since 2015-01-01T00:00:00Z.
_SIGNING_EPOCH_UNIX_S = 1420070400.0
_MAGIC_V2 = 0xFD
_IFLAG_SIGNED = 0x01
_SIGNATURE_BLOCK_LEN = 13
_HEADER_LEN_V2 = 10

#: a new stream may start at most this far behind our timestamp: one minute, in 10 us units.
NEW_STREAM_WINDOW = 6_000_000
#: streams remembered (least recently used forgotten first).
MAX_STREAMS = 4096

#: (sysid, compid, link_id) of a signed stream.
StreamKey = tuple[int, int, int]


def signing_timestamp_now() -> int:
    """The current MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((time.time() - _SIGNING_EPOCH_UNIX_S) * 1e5)


def signing_key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key MAVProxy derives from a passphrase (SHA-256 of its UTF-8 bytes)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


class SignatureVerdict(enum.Enum):
    """What :meth:`SigningVerifier.verify` concluded about one packet."""

    #: signed with our key, newer than everything seen on its stream.
    VALID = "valid"
    #: no signature (MAVLink 1, or MAVLink 2 without the signed flag).
    UNSIGNED = "unsigned"
    #: signed, but not with our key (or altered).
    BAD_SIGNATURE = "bad_signature"
    #: correctly signed, but not newer than the newest packet seen on its stream.
    REPLAYED = "replayed"
    #: correctly signed, opens a new stream, but more than a minute behind our timestamp.
    STALE_NEW_STREAM = "stale_new_stream"


@dataclass(slots=True)
class SigningStats:
    """Verdicts counted by a verifier (monotonic)."""

    valid: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    stale_new_stream: int = 0
    streams_forgotten: int = 0


class SigningVerifier:
    """Checks incoming signed packets against one secret key with one stream table.

    Args:
        secret_key: the 32-byte shared secret.
        clock: our current signing timestamp (injected: the module stays free of clocks in tests).
        max_streams: streams remembered at most.
    """

    def __init__(
        self,
        secret_key: bytes,
        *,
        clock: Callable[[], int] = signing_timestamp_now,
        max_streams: int = MAX_STREAMS,
    ) -> None:
        if len(secret_key) != 32:
            raise ValueError(f"signing secret_key must be 32 bytes, got {len(secret_key)}")
        self._key = secret_key
        self._clock = clock
        self._max_streams = max_streams
        self._streams: OrderedDict[StreamKey, int] = OrderedDict()
        #: the newest timestamp accepted from anyone (our timestamp is at least this).
        self.newest_accepted = 0
        self.stats = SigningStats()

    @property
    def stream_count(self) -> int:
        return len(self._streams)

    def stream_timestamp(self, key: StreamKey) -> int | None:
        """The newest timestamp accepted on a stream (None: not known)."""
        return self._streams.get(key)

    def verify(self, packet: bytes | bytearray) -> tuple[SignatureVerdict, int | None]:
        """The verdict on one whole packet (as framed, CRC already checked) and its link id."""
        verdict, link_id = self._verdict(packet)
        counter = verdict.value
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        return verdict, link_id

    def _verdict(self, packet: bytes | bytearray) -> tuple[SignatureVerdict, int | None]:
        if (
            len(packet) < _HEADER_LEN_V2 + 2 + _SIGNATURE_BLOCK_LEN
            or packet[0] != _MAGIC_V2
            or not packet[2] & _IFLAG_SIGNED
        ):
            return SignatureVerdict.UNSIGNED, None
        signed_part = bytes(packet[:-6])
        expected = hashlib.sha256(self._key + signed_part).digest()[:6]
        if not hmac.compare_digest(expected, bytes(packet[-6:])):
            return SignatureVerdict.BAD_SIGNATURE, None
        link_id = packet[-13]
        timestamp = int.from_bytes(packet[-12:-6], "little")
        key = (packet[5], packet[6], link_id)
        last = self._streams.get(key)
        if last is not None:
            if timestamp <= last:
                return SignatureVerdict.REPLAYED, link_id
            self._streams.move_to_end(key)
        else:
            ours = max(self._clock(), self.newest_accepted)
            if timestamp + NEW_STREAM_WINDOW < ours:
                return SignatureVerdict.STALE_NEW_STREAM, link_id
            if len(self._streams) >= self._max_streams:
                self._streams.popitem(last=False)
                self.stats.streams_forgotten += 1
        self._streams[key] = timestamp
        self.newest_accepted = max(self.newest_accepted, timestamp)
        return SignatureVerdict.VALID, link_id
