"""MQTT through a real broker (:mod:`mqtt_broker`)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Any

import aiomqtt
import pytest
from gcs_testkit import geodetic
from test_daemon_memory import Harness

from mqtt_broker import running_broker


@pytest.fixture
async def broker_port() -> AsyncIterator[int]:
    async with running_broker() as port:
        yield port


async def test_detections_in_and_telemetry_out(broker_port: int) -> None:
    overrides: dict[str, dict[str, Any]] = {
        "mqtt": {"enabled": True, "port": broker_port, "topic_prefix": "test"},
        "safety": {"max_detection_age_s": 3.0},
    }
    async with Harness(overrides=overrides) as h:
        for a in h.aircraft.values():
            a.camera = False  # detections only through MQTT
        bridge = h.daemon.mqtt
        assert bridge is not None
        await asyncio.wait_for(bridge.connected.wait(), 10)
        async with aiomqtt.Client("127.0.0.1", broker_port) as client:
            await client.subscribe("test/#")
            lat, lon, _ = geodetic(30.0, -20.0, 0.0)
            bad = [
                b"not json",
                b'{"aircraft": 1}',
                json.dumps({"aircraft": 1, "time_boot_ms": 0, "lat": "x", "lon": 0}).encode(),
            ]
            for payload in bad:
                bridge.handled.clear()
                await client.publish("test/detections", payload)
                await asyncio.wait_for(bridge.handled.wait(), 5)
            assert bridge.stats.rejected == 3
            await h.tick(target=None)
            for sysid in (1, 2):
                bridge.handled.clear()
                await client.publish(
                    "test/detections",
                    json.dumps(
                        {"v": 1, "aircraft": sysid, "time_boot_ms": 0, "lat": lat, "lon": lon, "alt": 250.0}
                    ),
                )
                await asyncio.wait_for(bridge.handled.wait(), 5)
            rec = await h.tick(target=None)
            assert {d["source"] for d in rec["detections"]} == {"mqtt"}
            assert len(rec["detections"]) == 2
            assert rec["fused_target_en_m"] == pytest.approx([30.0, -20.0], abs=0.05)
            seen: dict[str, Any] = {}
            async with asyncio.timeout(10):
                async for message in client.messages:
                    topic = message.topic.value.split("/", 1)[1]
                    if topic in ("state", "plan", "wind", "metrics", "status"):
                        seen[topic] = json.loads(message.payload)  # type: ignore[arg-type]
                    if len(seen) == 5 and seen["state"]["k"] == rec["k"]:
                        break
            assert all(v["v"] == 1 for v in seen.values())
            assert seen["state"]["fused_target_en_m"] == pytest.approx([30.0, -20.0], abs=0.05)
            assert seen["status"]["status"] == "online"
