"""Exceptions of the MAVLink I/O floor.

    MavlinkIoError
     +-- TransportClosedError (ConnectionError)   the transport was closed while in use
     +-- AddressError (ValueError)                a malformed or unusable endpoint address

Malformed input never raises: the codec counts it and drops it.
"""

from __future__ import annotations

__all__ = ["AddressError", "MavlinkIoError", "TransportClosedError"]


class MavlinkIoError(Exception):
    """Base class of every error raised by mavlink_io."""


class TransportClosedError(MavlinkIoError, ConnectionError):
    """The transport was closed; nothing more can be sent or received."""


class AddressError(MavlinkIoError, ValueError):
    """An endpoint address could not be parsed or bound."""
