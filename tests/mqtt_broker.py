"""A real MQTT broker on loopback for the tests: Debian's mosquitto when on PATH, else an embedded amqtt
broker."""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import socket
import subprocess
from collections.abc import AsyncIterator


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _wait_listening(port: int) -> None:
    for _ in range(100):  # bounded: 100 attempts
        try:
            _, writer = await asyncio.open_connection("127.0.0.1", port)
        except OSError:
            await asyncio.sleep(0.05)
            continue
        writer.close()
        return
    raise RuntimeError("broker did not start")


@contextlib.asynccontextmanager
async def running_broker(port: int | None = None) -> AsyncIterator[int]:
    """A broker listening on 127.0.0.1:``port`` (a free one by default); yields the port."""
    port = free_port() if port is None else port
    exe = shutil.which("mosquitto") or shutil.which("mosquitto", path="/usr/sbin")
    if exe:
        proc = await asyncio.create_subprocess_exec(
            exe, "-p", str(port), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        try:
            await _wait_listening(port)
            yield port
        finally:
            proc.terminate()
            await asyncio.wait_for(proc.wait(), 5)
    else:
        from amqtt.broker import Broker

        broker = Broker(
            {
                "listeners": {"default": {"type": "tcp", "bind": f"127.0.0.1:{port}"}},
                "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}},
            }
        )
        await broker.start()
        try:
            yield port
        finally:
            await broker.shutdown()
