"""The planner worker: builds and steps a planner (min-max MPC/MHE or the standoff baseline) off the
event loop, in a thread or a separate process, so telemetry and setpoint streaming never wait on a
solve.

Planners are built per :class:`PlannerSpec` (kind + TrackingParams + SolverOptions) and cached in the
worker; a spec for N-1 aircraft (after a loss) builds a second planner. All calls on one worker are
serialised (one executor thread / one process).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import multiprocessing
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
    def __init__(self, factory: PlannerFactory) -> None:
        self.factory = factory
        self.planners: dict[PlannerSpec, Planner] = {}

    def get(self, spec: PlannerSpec) -> Planner:
        planner = self.planners.get(spec)
        if planner is None:
            planner = self.factory(spec)
            self.planners[spec] = planner
        return planner


_PROCESS_CACHE: _Cache | None = None

def _process_init(factory: PlannerFactory) -> None:
    global _PROCESS_CACHE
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

    def _new_executor(self) -> concurrent.futures.Executor:
        if self.mode == "thread":
            return concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="gcs-planner")
        # the worker limits its BLAS threads in its initializer (use_single_thread_blas)
        return concurrent.futures.ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_process_init,
            initargs=(self._factory,),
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

    async def prepare(self, spec: PlannerSpec) -> None:
        """Build (compile) the planner of ``spec`` if not yet cached."""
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
        self._executor.shutdown(wait=False, cancel_futures=True)
