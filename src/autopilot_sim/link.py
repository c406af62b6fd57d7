"""One UDP endpoint of the emulator: its transport, its codec and where its datagrams go (the GCS
given in the configuration, and every peer that wrote to it)."""

from __future__ import annotations

from mavlink_io import (
    Address,
    DatagramTransport,
    MavlinkCodec,
    MavlinkMessage,
)

__all__ = ["MAX_PEERS", "EmulatorLink"]

#: peers remembered per endpoint (the oldest is forgotten first)
MAX_PEERS = 16


class EmulatorLink:
    """One UDP endpoint of the emulator: transport + codec + where to send."""

    def __init__(
        self, name: str, transport: DatagramTransport, codec: MavlinkCodec, gcs: Address | None
    ) -> None:
        self.name = name
        self.transport = transport
        self.codec = codec
        self._gcs = gcs
        self._peers: dict[int, Address] = {}
        self._destinations: list[Address] = [] if gcs is None else [gcs]

    def note_peer(self, sysid: int, address: Address) -> None:
        if self._peers.get(sysid) == address:
            return
        if sysid not in self._peers and len(self._peers) >= MAX_PEERS:
            self._peers.pop(next(iter(self._peers)))
        self._peers[sysid] = address
        dests = [] if self._gcs is None else [self._gcs]
        for a in self._peers.values():
            if a not in dests:
                dests.append(a)
        self._destinations = dests

    @property
    def has_destinations(self) -> bool:
        return bool(self._destinations)

    def pack(self, component: int, message: MavlinkMessage) -> bytes:
        """``message`` serialised as sent by ``component`` of this endpoint's system."""
        return self.codec.pack(message, source_component=component)

    def send_packed(self, data: bytes) -> None:
        """Send one packed message (one datagram, as ArduPlane sends them) to every destination."""
        for d in self._destinations:
            self.transport.send_to(data, d)


