"""The planner worker process runs its BLAS single-threaded, even when the daemon is used as a library
with none of the thread variables set (the default on this 2-core machine would be 2 threads)."""

from __future__ import annotations

import numpy as np
import pytest
from gcs_testkit import env_probe_factory

from gcs.planning import PlannerSpec, PlannerWorker
from planner import Measurement, SolverOptions, TrackingParams
from planner.blas import SINGLE_THREAD_ENV


async def test_process_worker_runs_with_single_threaded_blas(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in SINGLE_THREAD_ENV:
        monkeypatch.delenv(var, raising=False)  # as when the daemon is used as a library
    worker = PlannerWorker(env_probe_factory, "process")  # type: ignore[arg-type]
    try:
        spec = PlannerSpec("minmax", TrackingParams.for_aircraft(2), SolverOptions())
        m = Measurement(np.zeros((2, 4)), np.zeros(2), np.zeros(2))
        result = await worker.step(spec, m)
    finally:
        worker.close()
    assert result.iterations == 1
