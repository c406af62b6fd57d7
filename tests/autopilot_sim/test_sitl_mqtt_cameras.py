"""The SITL payload's MQTT cameras through a real broker, read back with the daemon's own parser."""

from __future__ import annotations

import asyncio
import contextlib

import aiomqtt
import pytest

from autopilot_sim.errors import AutopilotSimError
from autopilot_sim.sitl.mqtt_cameras import MqttBroker, MqttCameras
from gcs.detections import Detection, detection_from_mqtt
from mqtt_broker import free_port, running_broker

pytestmark = pytest.mark.timeout(60)


async def _receive(client: aiomqtt.Client, n: int) -> list[Detection]:
    out: list[Detection] = []
    async with asyncio.timeout(10):
        async for message in client.messages:
            det = detection_from_mqtt(message.payload)  # type: ignore[arg-type]
            assert not isinstance(det, str), det
            out.append(det)
            if len(out) == n:
                return out
    raise AssertionError("unreachable")


async def test_detections_reach_the_daemons_schema_and_survive_a_broker_restart() -> None:
    port = free_port()
    cameras = MqttCameras(MqttBroker(port=port, topic_prefix="uav", reconnect_s=0.05, queue_size=4))
    # no broker yet: the queue holds the newest 4 of 6, the oldest two are counted as dropped
    for i in range(6):
        cameras.publish(1 + i % 2, 1000 * i, 47.0 + 1e-5 * i, 8.0 - 1e-5 * i, 400.0 + i)
    assert cameras.dropped == 2
    task: asyncio.Task[None] | None = None
    try:
        async with running_broker(port), aiomqtt.Client("127.0.0.1", port) as client:
            await client.subscribe("uav/detections")
            # the cameras start once the subscriber is there (their queue is flushed on connecting)
            task = asyncio.get_running_loop().create_task(cameras.run())
            got = await _receive(client, 4)
        assert [d.time_boot_ms for d in got] == [2000, 3000, 4000, 5000]
        assert [d.sysid for d in got] == [1, 2, 1, 2]
        assert got[1].lat_deg == pytest.approx(47.00003, abs=1e-12)
        assert got[1].lon_deg == pytest.approx(7.99997, abs=1e-12)
        assert got[1].alt_m == 403.0
        assert {d.source for d in got} == {"mqtt"}
        # the broker went away with the block above: the cameras notice before any detection ...
        async with asyncio.timeout(10):
            await cameras.disconnected.wait()
        # ... and find a new one on the same port
        async with running_broker(port), aiomqtt.Client("127.0.0.1", port) as client:
            await client.subscribe("uav/detections")
            async with asyncio.timeout(10):
                await cameras.connected.wait()
            cameras.publish(2, 7000, 47.1, 8.1, 410.0)
            (late,) = await _receive(client, 1)
        assert (late.sysid, late.time_boot_ms) == (2, 7000)
        assert cameras.published == 5
    finally:
        cameras.close()
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def test_a_broker_with_a_bad_port_or_prefix_is_refused() -> None:
    with pytest.raises(AutopilotSimError, match="port"):
        MqttBroker(port=0)
    with pytest.raises(AutopilotSimError, match="prefix"):
        MqttBroker(topic_prefix="a/#")
