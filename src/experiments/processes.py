"""Child processes of an experiment (the emulator and the daemon), started with asyncio and always
cleaned up.

Each child runs in its own process group (``start_new_session``) so that stopping it also stops any
worker it forked; stderr and stdout go to files in the case folder. :func:`running` is an async
context manager: whatever happens inside it (an error, a timeout, Ctrl-C cancelling the task), the
child is asked to stop with SIGINT (the daemon turns it into a clean shutdown), then SIGKILLed after a
grace period.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shlex
import shutil
import signal
import sys
from collections.abc import AsyncIterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from experiments.errors import ProcessExitError, ProcessStartError, ProcessTimeoutError
from planner.blas import SINGLE_THREAD_ENV

__all__ = ["ManagedProcess", "ProgramSpec", "argv_to_text", "child_environment", "resolve_program", "running"]

#: Environment of every child: single-threaded BLAS (docs/DESIGN.md section 3), unbuffered logs.
_CHILD_ENV = {**SINGLE_THREAD_ENV, "PYTHONUNBUFFERED": "1"}


def child_environment(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env.update(_CHILD_ENV)
    if extra:
        env.update(extra)
    return env


def resolve_program(console_script: str, module: str) -> list[str]:
    """argv prefix that runs ``console_script`` as a user would.

    The script installed next to this interpreter (the venv's bin) comes first, then PATH; failing
    both, ``python -c`` calls the entry point ``module:main`` with the same interpreter.
    """
    bin_dir = str(Path(sys.executable).parent)
    found = shutil.which(console_script, path=os.pathsep.join([bin_dir, os.environ.get("PATH", "")]))
    if found:
        return [found]
    return [sys.executable, "-c", f"import sys; from {module} import main; sys.exit(main())"]


@dataclass(frozen=True, slots=True)
class ProgramSpec:
    """How to run one child: a short name for messages, argv, and where its output goes."""

    name: str
    argv: tuple[str, ...]
    stderr_path: Path
    stdout_path: Path
    env: Mapping[str, str] = field(default_factory=dict)
    cwd: Path | None = None


class ManagedProcess:
    """A started child; use through :func:`running`."""

    def __init__(self, spec: ProgramSpec, process: asyncio.subprocess.Process) -> None:
        self.spec = spec
        self._process = process

    @property
    def pid(self) -> int:
        return self._process.pid

    @property
    def returncode(self) -> int | None:
        return self._process.returncode

    async def wait(self, timeout_s: float | None = None) -> int:
        """Wait for the child to exit; ProcessTimeoutError after ``timeout_s`` (the child keeps running)."""
        try:
            async with asyncio.timeout(timeout_s):
                return await self._process.wait()
        except TimeoutError:
            spec = self.spec
            raise ProcessTimeoutError(
                f"{spec.name} still running after {timeout_s} s", spec.name, spec.stderr_path
            ) from None

    def check_exit(self, expect_running: bool = False) -> None:
        """Raise ProcessExitError if the child exited with an error (or at all, if it should be running)."""
        rc = self._process.returncode
        if rc is None:
            return
        if rc != 0 or expect_running:
            raise ProcessExitError(
                f"{self.spec.name} exited with status {rc}{_tail(self.spec.stderr_path)}",
                self.spec.name,
                self.spec.stderr_path,
            )

    def _signal_group(self, sig: signal.Signals) -> None:
        # our child leads its own process group (start_new_session): signal the group it leads, so
        # workers it forked go too (the leader may be gone while they are not)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self._process.pid, sig)

    def _signal_leader(self, sig: signal.Signals) -> None:
        if self._process.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self._process.send_signal(sig)

    async def stop(self, grace_s: float = 10.0) -> int | None:
        """SIGINT to the child (it shuts down its own workers), wait up to ``grace_s``, then SIGKILL
        whatever is left of its process group; returns the exit status."""
        if self._process.returncode is None:
            self._signal_leader(signal.SIGINT)
            try:
                async with asyncio.timeout(grace_s):
                    await self._process.wait()
            except TimeoutError:
                pass
            except asyncio.CancelledError:
                self.kill()
                raise
        self.kill()
        return self._process.returncode

    def kill(self) -> None:
        """SIGKILL the child's process group now (synchronous, safe to call from any cleanup path)."""
        self._signal_group(signal.SIGKILL)


def _tail(path: Path) -> str:
    """': <last stderr line>' for one-line messages (the whole file is in the run folder)."""
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return ""
    return f": {lines[-1].strip()}" if lines else ""


@contextlib.asynccontextmanager
async def running(spec: ProgramSpec, grace_s: float = 10.0) -> AsyncIterator[ManagedProcess]:
    """Start ``spec``; on leaving (normally, by error or cancellation) stop it and reap it."""
    spec.stderr_path.parent.mkdir(parents=True, exist_ok=True)
    # local files opened once per child: not worth a thread
    with open(spec.stderr_path, "wb") as err, open(spec.stdout_path, "wb") as out:  # noqa: ASYNC230
        try:
            process = await asyncio.create_subprocess_exec(
                *spec.argv,
                stdin=asyncio.subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                env=child_environment(spec.env),
                cwd=spec.cwd,
                start_new_session=True,
            )
        except OSError as exc:
            raise ProcessStartError(
                f"cannot start {spec.name} ({' '.join(spec.argv[:2])}): {exc}", spec.name, spec.stderr_path
            ) from exc
        managed = ManagedProcess(spec, process)
        try:
            yield managed
        finally:
            try:
                await managed.stop(grace_s)
            finally:
                managed.kill()
                # reap without blocking forever even if the group ignored SIGKILL (it cannot)
                with contextlib.suppress(TimeoutError, asyncio.CancelledError):
                    async with asyncio.timeout(5.0):
                        await process.wait()


def argv_to_text(argv: Sequence[str]) -> str:
    """A shell-like rendering of argv for logs and reports."""
    return " ".join(shlex.quote(a) for a in argv)
