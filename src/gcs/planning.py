"""The planner worker: builds and steps a planner (min-max MPC/MHE or the standoff baseline) off the
event loop, in a thread or a separate process, so telemetry and setpoint streaming never wait on a
solve.

Planners are built per shape (:attr:`PlannerSpec.build_key`: kind, number of aircraft, horizons,
options) and cached in the worker; a spec for N-1 aircraft (after a loss) builds a second planner. The
per-flight numbers (altitudes, airspeeds, weights, bounds) are runtime values of the compiled planner:
a spec that differs only in them re-parameterises the cached planner (``reparameterise``, keeping its
window) instead of building one. All calls on one worker are serialised (one executor thread / one
process); :meth:`PlannerWorker.build` compiles off the worker (a separate process or thread), so a
compile never holds up the steps of planners already built.

A worker process dies with the daemon whatever kills the daemon (SIGKILL included): on Linux the kernel
sends it SIGKILL when the daemon's main thread dies (``prctl(PR_SET_PDEATHSIG)``), and a watchdog
thread in the worker exits it when its parent pid changes (other systems, and the race where the
daemon died before the prctl). multiprocessing's resource tracker then sees its pipe close and exits.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from gcs.errors import PlannerWorkerError
from planner import Measurement, Planner, PlanResult, SolverOptions, TrackingParams
from planner.blas import use_single_thread_blas

__all__ = ["PlannerFactory", "PlannerSpec", "PlannerWorker", "make_planner"]


@dataclass(frozen=True, slots=True)
class PlannerSpec:
    """What to build: ``kind`` is ``minmax`` or ``standoff``."""

    kind: str
    params: TrackingParams
    options: SolverOptions

    @property
    def build_key(self) -> tuple[object, ...]:
        """What a build depends on: specs with the same key share one planner (and one compiled
        problem), whatever their per-flight values."""
        p = self.params
        return (self.kind, p.n_aircraft, p.past_horizon, p.future_horizon, self.options)


PlannerFactory = Callable[[PlannerSpec], Planner]


def make_planner(spec: PlannerSpec) -> Planner:
    """The default factory: planner.mpcmhe.MpcMhe or planner.baselines.StandoffPlanner."""
    if spec.kind == "minmax":
        from planner.mpcmhe import MpcMhe

        planner: Planner = MpcMhe(spec.params, spec.options)
        return planner
    if spec.kind == "standoff":
        from planner.baselines import StandoffPlanner

        baseline: Planner = StandoffPlanner(spec.params)
        return baseline
    raise PlannerWorkerError(f"unknown planner kind {spec.kind!r}")


# -- worker-side state (one per thread worker instance or per process) ------------------------------
class _Cache:
    """One planner per build key; a spec with other values re-parameterises it (planners with a
    ``reparameterise(params)`` method, e.g. MpcMhe) or replaces it (others, which are cheap to build)."""

    def __init__(self, factory: PlannerFactory) -> None:
        self.factory = factory
        self.planners: dict[tuple[object, ...], tuple[PlannerSpec, Planner]] = {}
        # (a thread worker's builder thread fills the cache too: PlannerWorker.build)
        self._lock = threading.Lock()

    def get(self, spec: PlannerSpec) -> Planner:
        key = spec.build_key
        with self._lock:
            entry = self.planners.get(key)
        if entry is not None and entry[0] == spec:
            return entry[1]
        if entry is not None:
            reparameterise = getattr(entry[1], "reparameterise", None)
            if callable(reparameterise):
                reparameterise(spec.params)
                with self._lock:
                    self.planners[key] = (spec, entry[1])
                return entry[1]
        planner = self.factory(spec)
        with self._lock:
            self.planners[key] = (spec, planner)
        return planner


def _build_only(factory: PlannerFactory, spec: PlannerSpec) -> None:
    """Build a planner and drop it (a builder process): its compiled code stays in the disk cache."""
    factory(spec)


_PROCESS_CACHE: _Cache | None = None

#: PR_SET_PDEATHSIG of <linux/prctl.h>.
_PR_SET_PDEATHSIG = 1
#: how often the worker's watchdog looks at its parent pid [s].
PARENT_POLL_S = 0.5


def die_with_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """Make this process exit when ``parent_pid`` is no longer its parent (see the module doc)."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass  # no prctl: the watchdog alone
    if os.getppid() != parent_pid:  # the parent died before the prctl took effect
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _process_init(factory: PlannerFactory, parent_pid: int | None = None) -> None:
    global _PROCESS_CACHE
    if parent_pid is not None:
        die_with_parent(parent_pid)
    use_single_thread_blas()
    _PROCESS_CACHE = _Cache(factory)


_Payload = Measurement | Sequence[Measurement] | None


def _process_call(op: str, spec: PlannerSpec, measurement: _Payload) -> Any:
    assert _PROCESS_CACHE is not None  # set by the initializer
    return _call(_PROCESS_CACHE, op, spec, measurement)


def _call(cache: _Cache, op: str, spec: PlannerSpec, measurement: _Payload) -> Any:
    planner = cache.get(spec)
    if op == "prepare":
        return None
    if op == "reset":
        planner.reset()
        return None
    if op == "prime":
        planner.reset()
        for m in measurement if isinstance(measurement, Sequence) else ():
            planner.step(m)  # fewer than L + 1 measurements: the MHE only stores them
        return None
    if not isinstance(measurement, Measurement):
        raise PlannerWorkerError("step needs a measurement")
    return planner.step(measurement)


class PlannerWorker:
    """Async front of a planner living in a worker thread (``mode="thread"``) or process.

    Args:
        factory: builds a planner from a spec (must be picklable for ``process``: a module-level
            function).
        mode: ``thread`` or ``process``.
    """

    def __init__(self, factory: PlannerFactory = make_planner, mode: str = "process") -> None:
        if mode not in ("thread", "process"):
            raise PlannerWorkerError(f"unknown worker mode {mode!r}")
        self.mode = mode
        self._factory = factory
        self._cache = _Cache(factory)
        self._executor: concurrent.futures.Executor = self._new_executor()
        self._builder: concurrent.futures.Executor | None = None

    def _new_executor(self) -> concurrent.futures.Executor:
        if self.mode == "thread":
            return concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="gcs-planner")
        # the worker limits its BLAS threads in its initializer (use_single_thread_blas)
        return concurrent.futures.ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_process_init,
            initargs=(self._factory, os.getpid()),
        )

    async def _run(self, op: str, spec: PlannerSpec, measurement: _Payload) -> Any:
        loop = asyncio.get_running_loop()
        try:
            if self.mode == "thread":
                return await loop.run_in_executor(self._executor, _call, self._cache, op, spec, measurement)
            return await loop.run_in_executor(self._executor, _process_call, op, spec, measurement)
        except concurrent.futures.BrokenExecutor as exc:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = self._new_executor()
            raise PlannerWorkerError(f"planner worker died: {exc}") from exc
        except PlannerWorkerError:
            raise
        except Exception as exc:
            raise PlannerWorkerError(f"planner raised {exc!r}") from exc

    async def build(self, spec: PlannerSpec) -> None:
        """Build (compile) the planner of ``spec`` off the worker: in a separate process (``process``
        mode; the compiled code lands in the disk cache, and :meth:`prepare` then loads it: about
        1 s for two aircraft, once per shape) or thread (``thread`` mode; straight into the worker's
        cache), so the worker keeps stepping the planners it has meanwhile."""
        loop = asyncio.get_running_loop()
        if self._builder is None:
            if self.mode == "thread":
                self._builder = concurrent.futures.ThreadPoolExecutor(
                    max_workers=1, thread_name_prefix="gcs-planner-build"
                )
            else:
                # the builder process dies with the daemon too (the worker's initializer)
                self._builder = concurrent.futures.ProcessPoolExecutor(
                    max_workers=1,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_process_init,
                    initargs=(self._factory, os.getpid()),
                )
        try:
            if self.mode == "thread":
                await loop.run_in_executor(self._builder, self._cache.get, spec)
            else:
                await loop.run_in_executor(self._builder, _build_only, self._factory, spec)
        except concurrent.futures.BrokenExecutor as exc:
            self.close_builder()
            raise PlannerWorkerError(f"planner builder died: {exc}") from exc
        except Exception as exc:
            raise PlannerWorkerError(f"planner build raised {exc!r}") from exc

    def close_builder(self) -> None:
        """Stop the builder (:meth:`build` starts a new one when needed). A builder process still
        compiling is terminated (the disk cache only ever receives complete libraries), so that a
        shutdown does not wait for its compile."""
        builder = self._builder
        self._builder = None
        if builder is None:
            return
        processes = list(getattr(builder, "_processes", {}).values())  # ProcessPoolExecutor only
        builder.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            if proc.is_alive():
                proc.terminate()

    async def prepare(self, spec: PlannerSpec) -> None:
        """Build (or load, after :meth:`build`) the planner of ``spec`` in the worker if not yet cached."""
        await self._run("prepare", spec, None)

    async def reset(self, spec: PlannerSpec) -> None:
        await self._run("reset", spec, None)

    async def prime(self, spec: PlannerSpec, history: Sequence[Measurement]) -> None:
        """Reset the planner of ``spec`` and feed it ``history`` (at most L measurements, oldest first:
        the estimation window of a new session, see gcs.window), in one call."""
        await self._run("prime", spec, list(history))

    async def step(self, spec: PlannerSpec, measurement: Measurement) -> PlanResult:
        result: PlanResult = await self._run("step", spec, measurement)
        return result

    def close(self) -> None:
        self.close_builder()
        self._executor.shutdown(wait=False, cancel_futures=True)
