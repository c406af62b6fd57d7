"""Calls of CasADi Functions through their buffer interface (numpy in, numpy out)."""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from planner.errors import SolverBuildError

__all__ = ["Evaluator"]

FloatArray = NDArray[np.float64]


class Evaluator:
    """Calls a CasADi Function through its buffer interface: numpy in, numpy out, no DM conversion.

    (Much cheaper than ``fn(*args)`` plus ``.full()`` for the ~70-variable problems here.) Outputs
    are preallocated, column-major as CasADi writes them, and overwritten by the next call.
    """

    def __init__(self, fn: ca.Function) -> None:
        self._buf, self._eval = fn.buffer()
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._outs: list[FloatArray] = []
        self._views: list[FloatArray] = []
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[call-arg,arg-type]
        for j in range(fn.n_out()):
            rows, cols = fn.size_out(j)
            if fn.nnz_out(j) != rows * cols:
                raise SolverBuildError("evaluator outputs must be dense")
            out = np.zeros((cols, rows))  # C-order (cols, rows) == column-major (rows, cols)
            self._buf.set_res(j, memoryview(out))  # type: ignore[call-arg,arg-type]
            self._outs.append(out)
            self._views.append(out.T if cols > 1 else out.reshape(-1))

    @property
    def outputs(self) -> list[FloatArray]:
        """The persistent output arrays, as returned by each call (contiguous, overwritten by the next)."""
        return self._views

    def __call__(self, *args: FloatArray) -> list[FloatArray]:
        for dst, src in zip(self._args, args, strict=True):
            dst[:] = src
        self._eval()
        return self._views
