"""Running one case: the daemon and the emulator as separate processes over loopback UDP.

The shell around the pure core. For each run (case, seed, planner):

1. write the daemon's TOML config, listening on port 0 of 127.0.0.1 (the kernel picks a free one, so
   runs can go in parallel);
2. start ``gcs run`` and read the port it bound from the ``daemon started`` line it logs;
3. start ``autopilot-sim`` (lockstep, fixed seed, truth log) pointed at that port;
4. follow the truth log's clock for progress; fail early if either program dies;
5. when the emulator has finished its simulated duration, stop the daemon (SIGINT) and return.

Every wait is bounded by the case's wall-clock timeout; the processes are always stopped on the way
out, including on Ctrl-C (cancellation), by :func:`experiments.processes.running`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from experiments.commands import CasePaths, daemon_argv, daemon_config, emulator_argv, to_toml
from experiments.errors import ExperimentError, ProcessExitError, ProcessTimeoutError
from experiments.processes import ProgramSpec, argv_to_text, resolve_program, running
from experiments.scenarios import CaseSpec, RunOptions

__all__ = [
    "Programs",
    "RunRecord",
    "TruthClock",
    "run_case",
    "wait_for_daemon_port",
    "write_commands",
]

ProgressCallback = Callable[[float], None]

#: Poll period of the truth log and of the children's state [s] (wall clock).
POLL_S = 0.25


@dataclass(frozen=True, slots=True)
class Programs:
    """argv prefixes of the two programs (console scripts by default; tests substitute fakes)."""

    emulator: tuple[str, ...]
    daemon: tuple[str, ...]

    @classmethod
    def installed(cls) -> Programs:
        return cls(
            emulator=tuple(resolve_program("autopilot-sim", "autopilot_sim.cli")),
            daemon=tuple(resolve_program("gcs", "gcs.cli")),
        )


@dataclass(frozen=True, slots=True)
class RunRecord:
    """What one run left behind."""

    case: CaseSpec
    seed: int
    planner: str
    paths: CasePaths
    wall_time_s: float
    sim_time_s: float
    emulator_argv: tuple[str, ...]
    daemon_argv: tuple[str, ...]
    #: the steady-state window starts this much later on the truth/run-log clock [s] (SITL: the
    #: reference time of the hand-over; the emulator's world clock starts with the case: 0)
    window_offset_s: float = 0.0


#: the daemon's start-up line on its stderr (gcs.daemon's INFO event, plain or JSON log format):
#: ``daemon started {'listen': ['127.0.0.1:43513']}``
_DAEMON_STARTED = re.compile(rb"daemon started\b[^\n]*?'(?:\d{1,3}\.){3}\d{1,3}:(\d{1,5})'")


def _reported_port(stderr_path: Path) -> int | None:
    """The port of the first address in the daemon's ``daemon started`` line; None before it."""
    try:
        m = _DAEMON_STARTED.search(stderr_path.read_bytes())
    except FileNotFoundError:
        return None
    return None if m is None else int(m.group(1))


async def wait_for_daemon_port(stderr_path: Path, timeout_s: float, alive: Callable[[], None]) -> int:
    """The UDP port the daemon bound, from the ``daemon started`` event it logs (INFO) on its stderr,
    ``stderr_path``; ``alive()`` raises if the daemon died.

    The daemon listens on port 0: the kernel picks the port as it binds. A port picked here and bound
    by the daemon a second later could be taken in between by any process binding port 0 (an
    emulator, a test, a parallel run), and probing whether it is bound yet would take it too.
    (Its run log holds the event too, but only once the run's first meta line is written.)
    """
    deadline = time.monotonic() + timeout_s
    while (port := _reported_port(stderr_path)) is None:
        alive()
        if time.monotonic() > deadline:
            raise ProcessTimeoutError(
                f"the daemon reported no bound UDP port within {timeout_s:.0f} s", "gcs", stderr_path
            )
        await asyncio.sleep(0.1)
    return port


def write_commands(folder: Path, daemon: list[str], peer_name: str, peer: list[str], port: int) -> None:
    """``commands.txt``: both command lines of a run, and the port the daemon bound."""
    (folder / "commands.txt").write_text(
        f"# daemon (its config listens on port 0; it bound 127.0.0.1:{port})\n{argv_to_text(daemon)}\n"
        f"# {peer_name}\n{argv_to_text(peer)}\n",
        encoding="utf-8",
    )


class TruthClock:
    """Follows the latest ``t_s`` in a growing truth log without re-reading it."""

    def __init__(self, path: Path) -> None:
        self._path = path
        self._offset = 0
        self._partial = b""
        self.t_s = 0.0
        self.meta: dict[str, object] | None = None

    def poll(self) -> float:
        """Read what was appended since the last call; returns the latest simulated time [s]."""
        try:
            with open(self._path, "rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except FileNotFoundError:
            return self.t_s
        self._offset += len(chunk)
        data = self._partial + chunk
        lines = data.split(b"\n")
        self._partial = lines[-1]
        for line in reversed(lines[:-1]):
            if not line.strip():
                continue
            with contextlib.suppress(ValueError):
                obj = json.loads(line)
                if self.meta is None and obj.get("kind") == "meta":
                    self.meta = obj
                if "t_s" in obj:
                    self.t_s = max(self.t_s, float(obj["t_s"]))
                    break
        if self.meta is None and lines and lines[0].strip():
            with contextlib.suppress(ValueError):
                first = json.loads(lines[0])
                if first.get("kind") == "meta":
                    self.meta = first
        return self.t_s


def _prepare(
    case: CaseSpec, seed: int, options: RunOptions, folder: Path, programs: Programs
) -> tuple[CasePaths, list[str]]:
    """Folder, daemon config file (listening on port 0) and its command line (synchronous file work)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = CasePaths(folder)
    for stale in (paths.truth_log, paths.run_log):
        stale.unlink(missing_ok=True)
    config = daemon_config(case, options, seed, paths, 0)
    paths.daemon_config.write_text(to_toml(config), encoding="utf-8")
    return paths, daemon_argv(list(programs.daemon), paths.daemon_config, options)


async def run_case(
    case: CaseSpec,
    seed: int,
    options: RunOptions,
    folder: Path,
    programs: Programs | None = None,
    progress: ProgressCallback | None = None,
    daemon_ready_timeout_s: float = 60.0,
) -> RunRecord:
    """Run one case to the end of its simulated duration; raises a ProcessError on failure."""
    if options.autopilot == "arduplane-sitl":
        from experiments.sitl_runner import run_case_sitl

        daemon_program = programs.daemon if programs else None
        return await run_case_sitl(case, seed, options, folder, daemon_program, progress)
    programs = programs or Programs.installed()
    paths, d_argv = _prepare(case, seed, options, folder, programs)
    start = time.monotonic()
    deadline = start + options.case_timeout_s
    clock = TruthClock(paths.truth_log)
    daemon_spec = ProgramSpec("gcs", tuple(d_argv), paths.stderr("gcs"), paths.stdout("gcs"))
    async with running(daemon_spec) as daemon:
        ready_timeout = min(daemon_ready_timeout_s, options.case_timeout_s)

        def alive() -> None:
            daemon.check_exit(expect_running=True)

        port = await wait_for_daemon_port(daemon_spec.stderr_path, ready_timeout, alive)
        e_argv = emulator_argv(list(programs.emulator), case, options, seed, paths, port)
        write_commands(folder, d_argv, "emulator", e_argv, port)
        emulator_spec = ProgramSpec(
            "autopilot-sim", tuple(e_argv), paths.stderr("autopilot-sim"), paths.stdout("autopilot-sim")
        )
        if options.wait_planner_ready_s > 0:
            # the daemon compiles its planner at start-up; an emulator started before that would fly
            # through the warm-up unanswered (aircraft not yet GUIDED do not hold the lockstep clock)
            await wait_for_marker(
                daemon_spec.stderr_path, PLANNER_READY_MARKERS,
                min(options.wait_planner_ready_s, ready_timeout), alive,
            )
        async with running(emulator_spec) as emulator:
            while True:
                with contextlib.suppress(ProcessTimeoutError):
                    await emulator.wait(POLL_S)
                t = clock.poll()
                if progress is not None:
                    progress(t)
                if emulator.returncode is not None:
                    break
                alive()
                if time.monotonic() > deadline:
                    raise ProcessTimeoutError(
                        f"{case.name} seed {seed}: not finished after {options.case_timeout_s:.0f} s wall "
                        f"(simulated {t:.0f} of {options.sim_duration_s:.0f} s)",
                        "autopilot-sim",
                        emulator_spec.stderr_path,
                    )
            emulator.check_exit()
        daemon.check_exit()
    t = clock.poll()
    if t < options.sim_duration_s - options.margin_s:
        raise ProcessExitError(
            f"{case.name} seed {seed}: the emulator stopped at t = {t:.1f} s, before the window ended",
            "autopilot-sim",
            emulator_spec.stderr_path,
        )
    return RunRecord(
        case=case,
        seed=seed,
        planner=options.planner,
        paths=paths,
        wall_time_s=time.monotonic() - start,
        sim_time_s=t,
        emulator_argv=tuple(e_argv),
        daemon_argv=tuple(d_argv),
    )


#: What the daemon prints on stderr (INFO) once its planner is built (gcs.daemon prebuild).
PLANNER_READY_MARKERS = ("planners built", "planner built", "planner ready", "planners ready")


def _file_contains(path: Path, markers: tuple[str, ...]) -> bool:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").lower()
    except FileNotFoundError:
        return False
    return any(m in text for m in markers)


async def wait_for_marker(
    path: Path, markers: tuple[str, ...], timeout_s: float, alive: Callable[[], None]
) -> bool:
    """Wait until the text file ``path`` contains one of ``markers``; False after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        alive()
        if _file_contains(path, markers):
            return True
        await asyncio.sleep(0.1)
    return False


def describe_failure(exc: BaseException) -> str:
    """One line for the report."""
    if isinstance(exc, ExperimentError):
        return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return f"{type(exc).__name__}: {exc}"
