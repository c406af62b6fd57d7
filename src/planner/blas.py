"""Single-threaded BLAS for the solver's processes: the one place that sets it.

The solver's matrices are about 70 x 70; on a small machine a threaded BLAS makes them many times
slower (its threads cost more to wake than the product takes), and its reduction order depends on the
thread count, which changes round-off and so a chaotic closed loop. Each program's entry point (the
daemon, its planner worker, ``planner-bench``, ``experiments``, the test suite) calls
:func:`use_single_thread_blas` once at start-up.
"""

from __future__ import annotations

import os

from threadpoolctl import threadpool_limits

__all__ = ["SINGLE_THREAD_ENV", "use_single_thread_blas"]

#: Thread-count variables of the BLAS and OpenMP libraries numpy and scipy may load; child processes
#: inherit them, so their libraries start single-threaded.
SINGLE_THREAD_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}


def use_single_thread_blas() -> None:
    """Limit this process's BLAS and OpenMP pools to one thread, at run time (numpy may already be
    loaded), and put the same limits in the environment for its children. An operator's own
    ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` win."""
    for var, value in SINGLE_THREAD_ENV.items():
        os.environ.setdefault(var, value)
    threadpool_limits(limits=_threads("OPENBLAS_NUM_THREADS"), user_api="blas")
    threadpool_limits(limits=_threads("OMP_NUM_THREADS"), user_api="openmp")


def _threads(var: str) -> int:
    try:
        return max(1, int(os.environ[var]))
    except ValueError:
        return 1
