"""Dense linear algebra of the solver: LAPACK Cholesky factors and triangular solves."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

__all__ = ["chol", "chol_inplace", "trsolve"]

FloatArray = NDArray[np.float64]


def chol(a: FloatArray) -> FloatArray | None:
    """Lower Cholesky factor of a symmetric matrix, or None if it is not (numerically) positive definite."""
    c, info = lapack.dpotrf(a, lower=1, clean=1, overwrite_a=0)
    if info != 0:
        return None
    return c  # type: ignore[no-any-return]


def chol_inplace(a: FloatArray) -> FloatArray | None:
    """Like :func:`chol` but factors a Fortran-ordered buffer in place (no copy) and leaves the strict
    upper triangle as it was (only :func:`trsolve`, which reads the lower triangle, uses the factor)."""
    c, info = lapack.dpotrf(a, lower=1, clean=0, overwrite_a=1)
    if info != 0:
        return None
    return c  # type: ignore[no-any-return]


def trsolve(lower: FloatArray, b: FloatArray, trans: int = 0) -> FloatArray:
    x, info = lapack.dtrtrs(lower, b, lower=1, trans=trans)
    if info != 0:
        raise np.linalg.LinAlgError("singular triangular factor")
    return x  # type: ignore[no-any-return]
