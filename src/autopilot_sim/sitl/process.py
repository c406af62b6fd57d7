"""Child processes that die with their parent: start ArduPlane SITL by pid, stop it by pid.

A SITL instance must not outlive the program that started it (a crashed test run or a killed
launcher would otherwise leave aircraft flying, holding ports and writing logs). Two guards:

* Linux ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` in the child between fork and exec: the kernel sends
  SIGTERM when the *thread* that forked it exits (so start SITL from a thread that lives as long as
  the caller: the main thread or the event-loop thread). A parent that died before the prctl is
  caught by comparing ``getppid()`` with the parent's pid, as the prctl man page recommends.
* ArduPilot's SITL HAL itself exits when its parent dies (it polls the parent pid).

Each child gets its own process group (``start_new_session``), so a Ctrl-C at the terminal reaches
the caller only, which then stops its children in order. Stopping is by pid: SIGTERM, a bounded
wait, then SIGKILL.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO

__all__ = ["spawn_tied_to_parent", "stop_process"]

_PR_SET_PDEATHSIG = 1


def _pdeathsig_preexec(parent_pid: int) -> Callable[[], None]:
    libc_name = ctypes.util.find_library("c") or "libc.so.6"

    def preexec() -> None:  # runs in the child between fork and exec: no locks, no logging
        libc = ctypes.CDLL(libc_name, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            os._exit(126)
        if os.getppid() != parent_pid:  # the parent died before the prctl took effect
            os._exit(125)

    return preexec


def spawn_tied_to_parent(
    argv: Sequence[str],
    cwd: Path,
    output: IO[bytes] | int = subprocess.DEVNULL,
    env: Mapping[str, str] | None = None,
) -> subprocess.Popen[bytes]:
    """Start ``argv`` in ``cwd`` in its own session; it gets SIGTERM when this thread exits (Linux).

    ``output`` receives its stdout and stderr; ``env`` is its environment (None: this process's).
    On other systems only the session is new (SITL's own parent watch remains).
    """
    preexec = _pdeathsig_preexec(os.getpid()) if sys.platform.startswith("linux") else None
    return subprocess.Popen(
        list(argv),
        cwd=cwd,
        env=None if env is None else dict(env),
        stdin=subprocess.DEVNULL,
        stdout=output,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        preexec_fn=preexec,  # PR_SET_PDEATHSIG must be set in the child
        close_fds=True,
    )


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> int:
    """SIGTERM ``proc`` (by its pid), wait up to ``timeout_s``, then SIGKILL; returns its exit status."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=timeout_s)
    return proc.returncode if proc.returncode is not None else proc.wait()
