"""A real MAVProxy (the PyPI package, a dev dependency) as a router between the emulator and the
daemon, on loopback with free ports, bounded in time.

``mavproxy.py --master=udpin:127.0.0.1:P1 --out=udp:127.0.0.1:P2 --daemon --non-interactive``: the
emulator's aircraft send to P1 (MAVProxy answers every address it heard there), MAVProxy forwards
everything to the daemon listening on P2 from one ephemeral port, so the daemon sees all the systems
behind one address. MAVProxy keeps its default modules and stream-rate setting (REQUEST_DATA_STREAM,
all streams at 4 Hz, to every vehicle it detected, every 15 s of wall time), as a user would run it.
It runs in a scratch folder (its mav.tlog and state) with HOME there (no user start-up scripts).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import shutil
import socket
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import IO

from autopilot_sim.sitl.process import spawn_tied_to_parent, stop_process
from mavlink_io import Address

LOOPBACK = "127.0.0.1"


def mavproxy_script() -> str | None:
    """The mavproxy.py of this environment (beside the interpreter, else on PATH), or None."""
    beside = Path(sys.executable).parent / "mavproxy.py"
    if beside.exists():
        return str(beside)
    return shutil.which("mavproxy.py")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _bound(port: int) -> bool:
    """Has someone bound ``127.0.0.1:port`` (UDP)? (MAVProxy sets SO_REUSEADDR; a plain bind fails.)"""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
    return False


def _scratch(workdir: Path) -> Path:
    workdir.mkdir(parents=True, exist_ok=True)
    return workdir / "mavproxy.out"


def _append(path: Path) -> IO[bytes]:
    return open(path, "ab")


@contextlib.asynccontextmanager
async def mavproxy(out: Address, workdir: Path, *, start_timeout_s: float = 60.0) -> AsyncIterator[Address]:
    """Run MAVProxy forwarding to ``out``; yields its master (udpin) address for the vehicles.

    Raises RuntimeError (with MAVProxy's output) if it is not installed or does not start in time.
    """
    script = mavproxy_script()
    if script is None:
        raise RuntimeError("mavproxy.py is not installed (pip install MAVProxy)")
    output = _scratch(workdir)
    env = {**os.environ, "HOME": str(workdir)}
    for _attempt in range(3):  # the free port may be taken between our probe and MAVProxy's bind
        port = _free_udp_port()
        argv = [sys.executable, script, f"--master=udpin:{LOOPBACK}:{port}", f"--out=udp:{out[0]}:{out[1]}",
                "--daemon", "--non-interactive"]
        with _append(output) as sink:
            # tied to this process: a test run that is killed takes its MAVProxy with it (an orphan
            # keeps answering its old peers' ports, and lowered the streams of an emulator that later
            # bound one of them)
            proc = spawn_tied_to_parent(argv, workdir, sink, env)
        try:
            loop = asyncio.get_running_loop()
            deadline = loop.time() + start_timeout_s
            # another process binding a port sets off no event here: poll, bounded
            while proc.poll() is None and not _bound(port) and loop.time() < deadline:  # noqa: ASYNC110
                await asyncio.sleep(0.1)
            if proc.poll() is None and _bound(port):
                yield (LOOPBACK, port)
                return
        finally:
            await asyncio.to_thread(stop_process, proc, 10.0)
    raise RuntimeError(f"MAVProxy did not start: {output.read_text(errors='replace')[-2000:]}")
