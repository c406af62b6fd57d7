"""The bottom floor shared by the emulator and the daemon: a sans-I/O MAVLink 2 codec on pymavlink's
``ardupilotmega`` dialect and datagram transports (asyncio UDP and an in-memory twin).

It knows nothing of vehicles, modes or missions.
"""

from mavlink_io.codec import (
    CodecStats,
    MavlinkCodec,
    MavlinkMessage,
    SigningConfig,
    dialect,
)
from mavlink_io.errors import AddressError, MavlinkIoError, TransportClosedError
from mavlink_io.signing import (
    SignatureVerdict,
    SigningStats,
    SigningVerifier,
    signing_key_from_passphrase,
    signing_timestamp_now,
)
from mavlink_io.transport import (
    Address,
    Datagram,
    DatagramTransport,
    MemoryNetwork,
    MemoryTransport,
    TransportStats,
    UdpTransport,
    parse_address,
)

__all__ = [
    "Address",
    "AddressError",
    "CodecStats",
    "Datagram",
    "DatagramTransport",
    "MavlinkCodec",
    "MavlinkIoError",
    "MavlinkMessage",
    "MemoryNetwork",
    "MemoryTransport",
    "SignatureVerdict",
    "SigningConfig",
    "SigningStats",
    "SigningVerifier",
    "TransportClosedError",
    "TransportStats",
    "UdpTransport",
    "dialect",
    "parse_address",
    "signing_key_from_passphrase",
    "signing_timestamp_now",
]
