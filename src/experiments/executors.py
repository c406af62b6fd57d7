"""Where the runs of a sweep execute: a local process pool (default) or a Dask cluster.

A sweep is a list of :class:`RunTask` (one case, one seed, one team size, one planner). Each task is
self-contained: :func:`run_task` starts its own daemon and emulator on the loopback of the machine it
runs on (own free ports, own output folder), waits for them, computes the run's metrics from the logs
and returns a :class:`TaskResult` (metrics, the converged solve times, the worker's host and folder,
and, for a remote worker, the run's logs gzipped). It never raises for a failed run: the failure comes
back as a result with its case, seed and log folder.

Executors (:class:`LocalExecutor`, :class:`DaskExecutor`) only decide where ``run_task`` runs; they
yield results as they complete and keep a :class:`Progress` (done / running / failed, ETA) up to date.

- ``LocalExecutor(jobs)``: a ``concurrent.futures.ProcessPoolExecutor`` of ``jobs`` processes.
- ``DaskExecutor("tcp://HOST:8786")``: each task is a ``distributed`` future (``pure=False``, so the
  same key is never deduplicated). A worker that dies mid-run (killed, lost, out of memory) makes the
  scheduler run its task again on another worker (the scheduler's ``allowed-failures``, 3 by
  default); the new attempt first stops whatever the dead attempt left running in the same folder
  (:func:`stop_leftovers`). A task that still fails (``KilledWorker`` or any other error) becomes a
  failed result naming its case, seed and folder; nothing is dropped.

Outputs of remote runs: the worker writes under ``worker_root`` (default: its temp dir) and sends the
logs back; the client writes them under its own output folder at the same relative path.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import gzip
import math
import os
import signal
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from experiments.errors import ExperimentError
from experiments.logs import RunLog, read_run_log, read_truth_log
from experiments.metrics import NOT_PLANNED, SteadyWindow, align
from experiments.runner import Programs, describe_failure, run_case
from experiments.scenarios import CaseSpec, RunOptions

__all__ = [
    "EXECUTORS",
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "Progress",
    "RunTask",
    "TaskResult",
    "converged_solve_times",
    "fused_term_mean",
    "make_executor",
    "result_from_json",
    "result_to_json",
    "run_task",
    "stop_leftovers",
    "task_fingerprint",
]

EXECUTORS: tuple[str, ...] = ("local", "dask")

#: Files of a run folder sent back by a remote worker (gzipped).
RETURNED_LOGS: tuple[str, ...] = (
    "truth.jsonl", "run.jsonl", "gcs.toml", "commands.txt",
    "gcs.stderr.txt", "gcs.stdout.txt", "autopilot-sim.stderr.txt", "autopilot-sim.stdout.txt",
)


@dataclass(frozen=True, slots=True)
class RunTask:
    """One run of a sweep; picklable, so it can travel to a worker.

    Attributes:
        key: unique name, also the run's folder relative to the output root (e.g.
            ``runs/n3/minmax/const_vel-6-seed4``).
        case, seed: the case and its Monte Carlo seed.
        options: everything else (planner, team size, altitudes, durations); ``options.seeds`` is
            ignored here (the task's seed is the one run).
        programs: argv prefixes of emulator and daemon (None: the installed console scripts of the
            machine the task runs on).
    """

    key: str
    case: CaseSpec
    seed: int
    options: RunOptions
    programs: Programs | None = None

    @property
    def label(self) -> str:
        return (f"{self.options.planner} N={self.options.n_aircraft} {self.case.name} seed {self.seed}")


@dataclass(frozen=True, slots=True)
class TaskResult:
    """What a task returns (also for a failure, with ``error`` set).

    Attributes:
        host: the machine the run executed on; folder: its run folder there.
        tracking, compute, notes: as :class:`experiments.report.CaseOutcome` (None on failure).
        solve_times_s: solve time of every converged planning step in the steady-state window [s].
        logs: file name -> gzipped content (remote runs only; empty when the folder is local).
        attempts: how many times the task was started (> 1 after a worker died).
    """

    key: str
    case: CaseSpec
    seed: int
    n_aircraft: int
    planner: str
    host: str
    folder: str
    error: str | None = None
    tracking: dict[str, float] | None = None
    compute: dict[str, float] | None = None
    notes: dict[str, float] = field(default_factory=dict)
    solve_times_s: tuple[float, ...] = ()
    wall_time_s: float = math.nan
    logs: dict[str, bytes] = field(default_factory=dict)
    attempts: int = 1

    @property
    def ok(self) -> bool:
        return self.error is None and self.tracking is not None

    def failure_line(self) -> str:
        return (f"FAILED {self.planner} N={self.n_aircraft} {self.case.name} seed {self.seed}: "
                f"{self.error} (logs: {self.host}:{self.folder})")


def task_fingerprint(task: RunTask) -> str:
    """What a stored result must have been run with to stand for ``task`` (case, seed, options)."""
    return repr((task.case, task.seed, task.options))


def result_to_json(result: TaskResult, task: RunTask) -> dict[str, Any]:
    """A finished result as JSON (without its logs), tagged with the task's fingerprint."""
    def clean(m: Mapping[str, float] | None) -> dict[str, float | None] | None:
        return None if m is None else {k: (float(v) if math.isfinite(v) else None) for k, v in m.items()}

    return {
        "fingerprint": task_fingerprint(task), "key": result.key,
        "case": [result.case.scenario, result.case.wind_speed_mps], "seed": result.seed,
        "n_aircraft": result.n_aircraft, "planner": result.planner, "host": result.host,
        "folder": result.folder, "error": result.error, "tracking": clean(result.tracking),
        "compute": clean(result.compute), "notes": clean(result.notes),
        "solve_times_s": list(result.solve_times_s), "wall_time_s": result.wall_time_s,
        "attempts": result.attempts,
    }


def result_from_json(data: Mapping[str, Any]) -> TaskResult:
    def restore(m: Mapping[str, float | None] | None) -> dict[str, float] | None:
        return None if m is None else {k: (math.nan if v is None else float(v)) for k, v in m.items()}

    return TaskResult(
        key=data["key"], case=CaseSpec(data["case"][0], float(data["case"][1])), seed=int(data["seed"]),
        n_aircraft=int(data["n_aircraft"]), planner=data["planner"], host=data["host"],
        folder=data["folder"], error=data["error"], tracking=restore(data["tracking"]),
        compute=restore(data["compute"]), notes=restore(data["notes"]) or {},
        solve_times_s=tuple(float(t) for t in data["solve_times_s"]),
        wall_time_s=float(data["wall_time_s"]), attempts=int(data["attempts"]),
    )


def converged_solve_times(run: RunLog, window: SteadyWindow) -> tuple[float, ...]:
    """Solve times [s] of the planned steps in ``window`` that converged within T_s (Table 2's rule)."""
    ticks = run.ticks
    inside = window.contains(ticks.t_s)
    out = []
    for keep, status, t in zip(inside, ticks.status, ticks.solve_time_s, strict=True):
        if keep and status not in NOT_PLANNED and status == "converged" and math.isfinite(t) \
                and t < window.sample_period_s:
            out.append(float(t))
    return tuple(out)


def fused_term_mean(r_m: npt.ArrayLike) -> float:
    """Mean over the samples of (sum_j r_j^-2)^-1 [m^2]: eq. (9)'s coordination term without beta1,
    the scalar fused covariance of the team (it falls as aircraft are added, while beta2 sum_j r_j^2
    grows, so avg g alone does not compare teams of different sizes)."""
    r2 = np.square(np.asarray(r_m, dtype=np.float64))
    return float(np.mean(1.0 / np.sum(1.0 / r2, axis=-1)))


def stop_leftovers(folder: Path) -> int:
    """SIGKILL the process groups of programs still running with ``folder`` on their command line
    (left by an attempt whose worker died; Linux /proc only, elsewhere nothing). Returns how many."""
    proc = Path("/proc")
    if not proc.is_dir():
        return 0
    needle = str(folder).rstrip("/").encode() + b"/"  # files inside it (seed2/ is not seed20/)
    me = os.getpid()
    killed = 0
    for entry in proc.iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if needle in cmdline:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(int(entry.name), signal.SIGKILL)  # our children lead their own group
                killed += 1
    return killed


def _attempt_count(folder: Path) -> int:
    marker = folder / "attempts.txt"
    try:
        n = int(marker.read_text(encoding="utf-8").strip()) + 1
    except (OSError, ValueError):
        n = 1
    folder.mkdir(parents=True, exist_ok=True)
    marker.write_text(str(n), encoding="utf-8")
    return n


def run_task(task: RunTask, root: str | None = None, return_logs: bool = False) -> TaskResult:
    """Run one task here (any process, any machine) and return its result; never raises for a run
    that fails (the error is in the result).

    Args:
        root: output root on this machine (None: ``<tempdir>/coop-uav-sweeps``).
        return_logs: send the run's logs back in the result (for runs on another machine).
    """
    from experiments.reproduce import analyse_run

    base = Path(root) if root is not None else Path(tempfile.gettempdir()) / "coop-uav-sweeps"
    folder = base / task.key
    host = socket.gethostname()
    attempts = _attempt_count(folder)
    if attempts > 1:
        stop_leftovers(folder)
    options = task.options
    common: dict[str, Any] = dict(key=task.key, case=task.case, seed=task.seed,
                                  n_aircraft=options.n_aircraft, planner=options.planner,
                                  host=host, folder=str(folder), attempts=attempts)
    start = time.monotonic()
    try:
        record = asyncio.run(run_case(task.case, task.seed, options, folder, task.programs))
        outcome = analyse_run(record, options, None, draw=False)
        window = SteadyWindow(options.warmup_s, options.steady_s)
        run = read_run_log(record.paths.run_log)
        solve = converged_solve_times(run, window)
        aligned = align(read_truth_log(record.paths.truth_log), run, window)
        notes = dict(outcome.notes)
        notes["avg_fused_term_m2"] = fused_term_mean(aligned.grid_r_m)
    except (ExperimentError, ValueError, OSError) as exc:
        return TaskResult(**common, error=describe_failure(exc), wall_time_s=time.monotonic() - start,
                          logs=_gzip_logs(folder) if return_logs else {})
    if outcome.tracking is None or outcome.compute is None:  # analyse_run always sets both
        return TaskResult(**common, error="analysis gave no metrics", wall_time_s=record.wall_time_s)
    return TaskResult(
        **common, tracking=outcome.tracking.as_dict(), compute=outcome.compute.as_dict(),
        notes=notes, solve_times_s=solve, wall_time_s=record.wall_time_s,
        logs=_gzip_logs(folder) if return_logs else {},
    )


def _gzip_logs(folder: Path) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    for name in RETURNED_LOGS:
        path = folder / name
        if path.is_file():
            out[name] = gzip.compress(path.read_bytes(), compresslevel=5)
    return out


def write_returned_logs(result: TaskResult, out_dir: Path) -> Path:
    """Write a remote result's logs under ``out_dir / result.key``; returns that folder."""
    folder = out_dir / result.key
    if result.logs:
        folder.mkdir(parents=True, exist_ok=True)
        for name, blob in result.logs.items():
            (folder / name).write_bytes(gzip.decompress(blob))
    return folder


# -- progress ----------------------------------------------------------------------------------------
@dataclass
class Progress:
    """Counts of a sweep and its ETA (wall clock, from the mean wall time of the runs done so far)."""

    total: int
    slots: int
    done: int = 0
    failed: int = 0
    started_at: float = field(default_factory=time.monotonic)

    @property
    def finished(self) -> int:
        return self.done + self.failed

    @property
    def running(self) -> int:
        return min(self.slots, self.total - self.finished)

    def eta_s(self, now: float | None = None) -> float:
        """Remaining wall time [s]: elapsed per finished run x remaining runs (NaN before the first)."""
        if self.finished == 0:
            return math.nan
        elapsed = (time.monotonic() if now is None else now) - self.started_at
        return elapsed / self.finished * (self.total - self.finished)

    def line(self, now: float | None = None) -> str:
        eta = self.eta_s(now)
        eta_text = "?" if not math.isfinite(eta) else _duration(eta)
        return (f"{self.done}/{self.total} done, {self.running} running, {self.failed} failed, "
                f"ETA {eta_text}")


def _duration(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Executor:
    """Runs tasks somewhere; :meth:`run` yields each result as it completes."""

    slots: int = 1

    def run(self, tasks: Sequence[RunTask], progress: Progress) -> Iterator[TaskResult]:
        raise NotImplementedError

    def prepare(self, warm: Callable[[], object]) -> None:
        """Run ``warm`` (compile the planners into the cache) wherever the tasks will run."""
        warm()

    def close(self) -> None:
        """Release the executor's resources."""


def _failed(task: RunTask, error: str, folder: str, host: str = "?") -> TaskResult:
    return TaskResult(key=task.key, case=task.case, seed=task.seed, n_aircraft=task.options.n_aircraft,
                      planner=task.options.planner, host=host, folder=folder, error=error)


def _count(progress: Progress, result: TaskResult) -> TaskResult:
    if result.ok:
        progress.done += 1
    else:
        progress.failed += 1
    return result


class LocalExecutor(Executor):
    """``jobs`` runs at a time in a local process pool, outputs directly under ``out_dir``."""

    def __init__(self, jobs: int, out_dir: Path) -> None:
        if jobs < 1:
            raise ValueError("jobs must be >= 1")
        self.slots = jobs
        self.out_dir = out_dir

    def run(self, tasks: Sequence[RunTask], progress: Progress) -> Iterator[TaskResult]:
        with concurrent.futures.ProcessPoolExecutor(max_workers=self.slots) as pool:
            futures = {pool.submit(run_task, t, str(self.out_dir), False): t for t in tasks}
            try:
                for fut in concurrent.futures.as_completed(futures):
                    task = futures[fut]
                    try:
                        result = fut.result()
                    except Exception as exc:  # the pool process died or could not unpickle
                        result = _failed(task, f"{type(exc).__name__}: {exc}", str(self.out_dir / task.key),
                                         socket.gethostname())
                    yield _count(progress, result)
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise


class DaskExecutor(Executor):
    """Each task a future on the Dask cluster at ``scheduler`` (or on ``client`` if given)."""

    def __init__(self, scheduler: str | None = None, out_dir: Path | None = None,
                 worker_root: str | None = None, client: Any = None) -> None:
        try:
            import distributed
        except ImportError as exc:  # pragma: no cover - the dev extra has it
            raise ExperimentError("--executor dask needs the 'dask[distributed]' package") from exc
        self._distributed = distributed
        self._own_client = client is None
        if client is None:
            if scheduler is None:
                raise ExperimentError("--executor dask needs --scheduler tcp://HOST:8786")
            try:
                client = distributed.Client(scheduler, timeout="30s")  # type: ignore[no-untyped-call]
            except OSError as exc:
                raise ExperimentError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from exc
        self.client = client
        self.out_dir = out_dir
        self.worker_root = worker_root
        threads = sum(client.nthreads().values())
        self.slots = max(1, int(threads))

    def prepare(self, warm: Callable[[], object]) -> None:
        # each machine keeps its own compile cache: warm it on every worker (workers of one machine
        # share the cache; a second build there only loads it)
        self.client.run(warm)

    def run(self, tasks: Sequence[RunTask], progress: Progress) -> Iterator[TaskResult]:
        distributed = self._distributed
        futures = {}
        for t in tasks:
            fut = self.client.submit(run_task, t, self.worker_root, True, key=f"run-{t.key}", pure=False)
            futures[fut] = t
        try:
            for fut in distributed.as_completed(list(futures)):
                task = futures[fut]
                try:
                    result = fut.result()
                except Exception as exc:  # KilledWorker after repeated deaths, or a task error
                    folder = self.worker_root or "<worker temp dir>/coop-uav-sweeps"
                    result = _failed(task, f"{type(exc).__name__}: {exc}", f"{folder}/{task.key}")
                if self.out_dir is not None and result.logs:
                    write_returned_logs(result, self.out_dir)
                yield _count(progress, result)
        finally:
            for fut in futures:
                fut.release()

    def close(self) -> None:
        if self._own_client:
            self.client.close()


def make_executor(kind: str, jobs: int, out_dir: Path, scheduler: str | None = None,
                  worker_root: str | None = None) -> Executor:
    if kind == "local":
        return LocalExecutor(jobs, out_dir)
    if kind == "dask":
        return DaskExecutor(scheduler, out_dir, worker_root)
    raise ExperimentError(f"unknown executor {kind!r}; choose from {', '.join(EXECUTORS)}")


def print_progress(result: TaskResult, progress: Progress) -> None:
    """The default progress display: one line per finished run on stderr."""
    what = "ok" if result.ok else "FAILED"
    print(f"[{progress.line()}] {what}: {result.planner} N={result.n_aircraft} {result.case.name} "
          f"seed {result.seed} ({result.wall_time_s:.0f} s wall)", file=sys.stderr, flush=True)
    if not result.ok:
        print(f"  {result.failure_line()}", file=sys.stderr, flush=True)
