"""Optional MQTT bridge (aiomqtt): detections and operator commands in; state, plan, wind, metrics,
events and daemon status out, under ``<prefix>`` (default ``gcs``). The topics and their payloads
(schema version :data:`MQTT_SCHEMA_VERSION`, the ``"v"`` of every message) are documented in
docs/MQTT.md; the code that builds them sits with their fields: the per-tick topics in
:mod:`gcs.tick_record` (:data:`gcs.tick_record.TICK_TOPIC_FIELDS`), the status here
(:func:`status_payload`), the detections parsed in :mod:`gcs.detections`.

The connection is retried forever every ``reconnect_s``; outbound messages wait in a bounded queue that
drops the oldest, so a dead broker never slows the daemon. Bad payloads are counted and ignored.
"""

from __future__ import annotations

import asyncio
import json
import logging
import ssl
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import aiomqtt

from gcs.config import MqttConfig
from gcs.detections import Detection, detection_from_mqtt
from gcs.recorder import jsonable
from gcs.safety import Authority

__all__ = ["MQTT_SCHEMA_VERSION", "STATUS_FIELDS", "MqttBridge", "MqttStats", "status_payload"]

MQTT_SCHEMA_VERSION = 1
#: the fields of the retained ``status`` topic's payload while the daemon runs (the MQTT bridge adds
#: ``"v"``; its last will and its last message are ``{"v", "status": "offline"}``).
STATUS_FIELDS = ("status", "phase", "authority", "connected")
log = logging.getLogger("gcs.mqtt")


def status_payload(
    phase: str, authority: Mapping[int, Authority], connected: Mapping[int, bool]
) -> dict[str, object]:
    """The ``status`` payload of a running daemon: its engagement phase, and per aircraft (keyed by
    its sysid as a string) the authority over it and whether its link is up."""
    values = (
        "online",
        phase,
        {str(s): a.value for s, a in authority.items()},
        {str(s): c for s, c in connected.items()},
    )
    return dict(zip(STATUS_FIELDS, values, strict=True))


@dataclass(slots=True)
class MqttStats:
    connected: bool = False
    connections: int = 0
    received: int = 0
    rejected: int = 0
    published: int = 0
    dropped: int = 0


class MqttBridge:
    """Owns the MQTT connection; run :meth:`run` as a task.

    Args:
        config: broker and topics.
        on_detection: called with every valid detection.
        on_command: called with an operator command string.
    """

    def __init__(
        self,
        config: MqttConfig,
        on_detection: Callable[[Detection], None],
        on_command: Callable[[str], None],
        queue_size: int = 256,
    ) -> None:
        self.config = config
        self._on_detection = on_detection
        self._on_command = on_command
        self._queue: asyncio.Queue[tuple[str, bytes, bool]] = asyncio.Queue(queue_size)
        self.stats = MqttStats()
        self.connected = asyncio.Event()
        #: set after every inbound message has been handled (tests and tools await it).
        self.handled = asyncio.Event()

    def topic(self, name: str) -> str:
        return f"{self.config.topic_prefix}/{name}"

    def publish(self, name: str, payload: dict[str, Any], retain: bool = False) -> None:
        """Queue a JSON message (never blocks; drops the oldest when full)."""
        data = json.dumps(jsonable({"v": MQTT_SCHEMA_VERSION, **payload}), allow_nan=False).encode()
        if self._queue.full():
            self._queue.get_nowait()
            self.stats.dropped += 1
        self._queue.put_nowait((self.topic(name), data, retain))

    def _client(self) -> aiomqtt.Client:
        c = self.config
        tls: aiomqtt.TLSParameters | None = None
        if c.tls:
            tls = aiomqtt.TLSParameters(
                ca_certs=c.ca_file or None,
                certfile=c.cert_file or None,
                keyfile=c.key_file or None,
                cert_reqs=ssl.CERT_REQUIRED,
            )
        will = aiomqtt.Will(
            self.topic("status"),
            json.dumps({"v": MQTT_SCHEMA_VERSION, "status": "offline"}),
            qos=1,
            retain=True,
        )
        return aiomqtt.Client(
            c.host,
            c.port,
            username=c.username or None,
            password=c.password or None,
            identifier=c.client_id or None,
            will=will,
            tls_params=tls,
            keepalive=c.keepalive_s,
        )

    def handle(self, topic: str, payload: bytes) -> None:
        """Dispatch one inbound message (public for tests); never raises on content."""
        self.stats.received += 1
        if topic == self.topic("detections"):
            det = detection_from_mqtt(payload)
            if isinstance(det, str):
                self.stats.rejected += 1
                log.warning("MQTT detection rejected: %s", det)
                return
            self._on_detection(det)
        elif topic == self.topic("command"):
            try:
                data = json.loads(payload)
                command = data["command"]
                if not isinstance(command, str):
                    raise TypeError(command)
            except (ValueError, KeyError, TypeError, UnicodeDecodeError):
                self.stats.rejected += 1
                log.warning('MQTT command rejected: not {"command": str}')
                return
            self._on_command(command)

    async def _reader(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            payload = message.payload
            data = payload if isinstance(payload, bytes | bytearray) else str(payload).encode()
            self.handle(message.topic.value, bytes(data))
            self.handled.set()

    async def _writer(self, client: aiomqtt.Client) -> None:
        while True:
            topic, data, retain = await self._queue.get()
            await client.publish(topic, data, qos=0, retain=retain)
            self.stats.published += 1

    async def run(self) -> None:
        """Connect, subscribe, pump both directions; reconnect after failures, forever."""
        while True:
            try:
                async with self._client() as client:
                    self.stats.connections += 1
                    self.stats.connected = True
                    await client.subscribe(self.topic("detections"), qos=0)
                    await client.subscribe(self.topic("command"), qos=1)
                    self.connected.set()
                    log.info("MQTT connected to %s:%d", self.config.host, self.config.port)
                    async with asyncio.TaskGroup() as tg:
                        tg.create_task(self._reader(client), name="mqtt-reader")
                        tg.create_task(self._writer(client), name="mqtt-writer")
            except* aiomqtt.MqttError as group:
                log.warning("MQTT connection failed or lost: %s", group.exceptions[0])
            finally:
                self.stats.connected = False
                self.connected.clear()
            await asyncio.sleep(self.config.reconnect_s)
