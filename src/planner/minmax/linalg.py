"""Dense linear algebra of the solver: LAPACK Cholesky factors and triangular solves, and the block
factorisation of the condensed matrix that tests the saddle inertia (:class:`SaddleFactoriser`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

__all__ = ["Factors", "SaddleFactoriser", "chol", "chol_inplace", "trsolve"]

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


#: the factors of W: (L_z of -W_zz + eps_z I, L_z^-1 W_zu, L_s of the Schur complement), None where a
#: player has no variables
Factors = tuple[FloatArray | None, FloatArray | None, FloatArray | None]


class SaddleFactoriser:
    """Block Cholesky factorisation of a condensed min-max matrix W = [[W_uu, W_uz], [W_zu, W_zz]]
    (n_u + n_z square, u first) that also tests its inertia: the factors exist only when W_zz + eps_z I
    is negative definite and the Schur complement W_uu - W_uz (W_zz + eps_z I)^-1 W_zu + eps_u I
    positive definite, the inertia of a local min-max point. The buffers are preallocated (Fortran
    order, as LAPACK wants them); a factor is valid until the next factorisation."""

    def __init__(self, n_u: int, n_z: int) -> None:
        self.n_u = n_u
        self.n_z = n_z
        self._lz_buf = np.zeros((n_z, n_z), order="F")
        self._zz_buf = np.zeros((n_z, n_z), order="F")
        self._ls_buf = np.zeros((n_u, n_u), order="F")
        self._lz_memo: tuple[float, FloatArray | None] | None = None

    def new_matrix(self) -> None:
        """Forget the memoised factor of -W_zz: the next calls see another W."""
        self._lz_memo = None

    def zz_wrong(self, w_mat: FloatArray, tol: float) -> bool:
        """True if W_zz + tol I is not negative definite (the max player's inertia is wrong)."""
        nu = self.n_u
        a = self._zz_buf
        np.negative(w_mat[nu:, nu:], out=a)
        a.flat[:: self.n_z + 1] += tol
        return chol_inplace(a) is None

    def neg_wzz_factor(self, w_mat: FloatArray, eps_z: float) -> FloatArray | None:
        """Cholesky factor of -W_zz + eps_z I in a preallocated buffer, or None if not positive definite.

        The last answer is memoised per eps_z (:meth:`new_matrix` clears it whenever W changes), so
        the inertia test, the factorisation and its retries with another eps_u share one Cholesky."""
        memo = self._lz_memo
        if memo is not None and memo[0] == eps_z:
            return memo[1]
        a = self._lz_buf
        nu = self.n_u
        np.negative(w_mat[nu:, nu:], out=a)
        if eps_z:
            a.flat[:: self.n_z + 1] += eps_z
        lz = chol_inplace(a)
        self._lz_memo = (eps_z, lz)
        return lz

    def factor(
        self, w_mat: FloatArray, eps_u: float, eps_z: float
    ) -> tuple[Factors, None] | tuple[None, str]:
        """Cholesky of -W_zz + eps_z I and of the Schur complement; (None, 'z'|'u') names the failure."""
        nu = self.n_u
        lz = None
        x = None
        if self.n_z:
            lz = self.neg_wzz_factor(w_mat, eps_z)
            if lz is None:
                return None, "z"
        if nu:
            schur = self._ls_buf
            np.copyto(schur, w_mat[:nu, :nu])
            if eps_u:
                schur.flat[:: nu + 1] += eps_u
            if self.n_z:
                assert lz is not None
                x = trsolve(lz, w_mat[nu:, :nu])
                schur += x.T @ x
            ls = chol_inplace(schur)
            if ls is None:
                return None, "u"
            return (lz, x, ls), None
        return (lz, None, None), None

    def factor_modified_u(
        self, w_mat: FloatArray, eps_z: float
    ) -> tuple[Factors, float] | None:
        """Factors with the Schur complement's eigenvalues made positive (flipped, floored at the most
        negative one's magnitude): a modified Newton step for the min player instead of an eps_u shift.

        Returns (factors, size of the modification) or None if W_zz + eps_z I is not negative definite.
        """
        nu = self.n_u
        lz = None
        x = None
        schur = w_mat[:nu, :nu].copy()
        if self.n_z:
            lz = self.neg_wzz_factor(w_mat, eps_z)
            if lz is None:
                return None
            x = trsolve(lz, w_mat[nu:, :nu])
            schur += x.T @ x
        ev, q = np.linalg.eigh(0.5 * (schur + schur.T))
        if ev[0] > 0.0:
            mag = ev
            shift = 0.0
        else:
            floor = max(-float(ev[0]), 1e-8 * (1.0 + float(np.max(np.abs(ev)))))
            mag = np.maximum(np.abs(ev), floor)
            shift = 2.0 * floor
        ls = chol((q * mag) @ q.T)
        if ls is None:
            return None
        return (lz, x, ls), shift

    def backsolve(self, factors: Factors, rhs: FloatArray) -> FloatArray:
        """Solve W dv = rhs with the factors of :meth:`factor` (block elimination of z)."""
        nu = self.n_u
        lz, x, ls = factors
        r_u = rhs[:nu]
        r_z = rhs[nu:]
        out = np.empty_like(rhs)
        if self.n_z and lz is not None:
            t = trsolve(lz, r_z)
            if nu and ls is not None and x is not None:
                ru2 = r_u + x.T @ t
                du = trsolve(ls, trsolve(ls, ru2), trans=1)
                out[:nu] = du
                out[nu:] = -trsolve(lz, t - x @ du, trans=1)
            else:
                out[nu:] = -trsolve(lz, t, trans=1)
        elif ls is not None:
            out[:nu] = trsolve(ls, trsolve(ls, r_u), trans=1)
        return out
