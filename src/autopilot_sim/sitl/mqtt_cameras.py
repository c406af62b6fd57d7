"""The payload's cameras publishing over MQTT, as a companion computer on a broker would.

The alternative to CAMERA_TRACKING_GEO_STATUS: each detection is one JSON message on
``<prefix>/detections`` in the daemon's inbound schema (docs/MQTT.md):
``{"v": 1, "aircraft": sysid, "time_boot_ms": int, "lat": deg, "lon": deg, "alt": m AMSL}``, where
``time_boot_ms`` is the aircraft's own boot clock when the picture was taken (the camera is on the
aircraft). Publishing never blocks the payload: messages wait in a bounded queue (the oldest is dropped
when it is full, and counted) while the client connects, and the connection is re-made after a broker
restart.
"""

from __future__ import annotations

import asyncio
import json
import logging
from dataclasses import dataclass

import aiomqtt

from autopilot_sim._validate import require

__all__ = ["DETECTION_SCHEMA_VERSION", "MqttBroker", "MqttCameras"]

_log = logging.getLogger("autopilot_sim.sitl.mqtt_cameras")

#: The ``"v"`` of the daemon's detection schema these messages follow.
DETECTION_SCHEMA_VERSION = 1


@dataclass(frozen=True, slots=True)
class MqttBroker:
    """Where the detections go.

    Attributes:
        host, port: the broker.
        topic_prefix: the daemon's ``mqtt.topic_prefix`` (messages go to ``<prefix>/detections``).
        reconnect_s: wait between connection attempts [s].
        timeout_s: bound on connecting and on each exchange with the broker [s] (a connection accepted
            by a broker that is shutting down is given up after it).
        queue_size: detections held while disconnected (the oldest dropped beyond it).
    """

    host: str = "127.0.0.1"
    port: int = 1883
    topic_prefix: str = "gcs"
    reconnect_s: float = 1.0
    timeout_s: float = 2.0
    queue_size: int = 256

    def __post_init__(self) -> None:
        require(1 <= self.port <= 65535, "MQTT broker port must be in 1..65535")
        require(
            bool(self.topic_prefix) and not any(c in self.topic_prefix for c in "#+"),
            "MQTT topic prefix must be non-empty without wildcards",
        )
        require(self.reconnect_s > 0.0 and self.timeout_s > 0.0 and self.queue_size >= 1,
                "MQTT reconnect, timeout and queue must be > 0")


class MqttCameras:
    """Publishes detections to a broker from one background task (:meth:`run`)."""

    def __init__(self, broker: MqttBroker) -> None:
        self.broker = broker
        self.topic = f"{broker.topic_prefix}/detections"
        self._queue: asyncio.Queue[bytes] = asyncio.Queue(broker.queue_size)
        self.published = 0
        self.dropped = 0
        self.connected = asyncio.Event()
        self.disconnected = asyncio.Event()
        self.disconnected.set()
        self._closed = False

    def publish(self, sysid: int, time_boot_ms: int, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """Queue one detection of aircraft ``sysid`` taken at its ``time_boot_ms`` (never blocks)."""
        data = json.dumps(
            {"v": DETECTION_SCHEMA_VERSION, "aircraft": sysid, "time_boot_ms": int(time_boot_ms),
             "lat": lat_deg, "lon": lon_deg, "alt": alt_m},
            allow_nan=False,
        ).encode()  # fmt: skip
        if self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(data)

    def close(self) -> None:
        """Make :meth:`run` return at its next step (also when a cancel was lost in the client)."""
        self._closed = True

    async def run(self) -> None:
        """Connect and publish until :meth:`close` (or cancellation); reconnect after the broker goes
        away, noticed at once rather than at the next detection, so none is handed to a dead
        connection."""
        b = self.broker
        while not self._closed:
            try:
                async with aiomqtt.Client(b.host, b.port, timeout=b.timeout_s) as client:
                    self.connected.set()
                    self.disconnected.clear()
                    _log.info("camera detections to MQTT %s:%d %s", b.host, b.port, self.topic)
                    await self._publish_until_disconnected(client)
            except aiomqtt.MqttError as exc:
                _log.warning("MQTT broker %s:%d: %s", b.host, b.port, exc)
            finally:
                self.connected.clear()
                self.disconnected.set()
            if not self._closed:
                await asyncio.sleep(b.reconnect_s)

    async def _publish_until_disconnected(self, client: aiomqtt.Client) -> None:
        lost = asyncio.ensure_future(_until_disconnected(client))
        try:
            while not self._closed:
                head = asyncio.ensure_future(self._queue.get())
                await asyncio.wait((head, lost), return_when=asyncio.FIRST_COMPLETED)
                if not head.done():
                    head.cancel()
                    lost.result()  # raises the MqttError of the lost connection
                    return
                await client.publish(self.topic, head.result(), qos=0)
                self.published += 1
        finally:
            lost.cancel()


async def _until_disconnected(client: aiomqtt.Client) -> None:
    """Returns never; raises MqttError when the connection is lost (nothing is subscribed)."""
    async for _ in client.messages:
        pass
