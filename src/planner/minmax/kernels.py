"""The solver's per-iteration scalar loops as small C kernels, with numpy twins.

The kernels (step-length ratios, curved-constraint roots, strict feasibility, the diagonal part of
the condensed matrix and the fused elementwise updates of an iteration) are the C source
``kernels.c``, shipped with the package, compiled once by :mod:`planner.minmax.build_cache` and
called through ctypes on persistent buffers passed by cached address. Without a C compiler (or with
$PLANNER_C_KERNELS=0) :class:`Kernels` computes the same values with numpy, operation by operation,
so a solve's iterates do not depend on which runs (tests/planner/test_minmax.py checks this bitwise).
"""

from __future__ import annotations

import ctypes
import math
import os
from importlib import resources

import numpy as np
from numpy.typing import NDArray

from planner.errors import InvalidParameterError
from planner.minmax.build_cache import COMPILE_LOCK, shared_library

__all__ = ["Kernels", "kernel_source", "load_kernels"]

FloatArray = NDArray[np.float64]

_KERNEL_FLAGS = ("-O2", "-ffp-contract=off", "-fno-fast-math")
_KERNELS: ctypes.CDLL | None = None
_KERNELS_TRIED = False


def kernel_source() -> bytes:
    """The C source of the kernels, ``kernels.c`` shipped beside this module as package data."""
    return resources.files("planner.minmax").joinpath("kernels.c").read_bytes()


def load_kernels() -> ctypes.CDLL | None:
    """Compile (once, cached on disk by a hash of the source like the CasADi functions) and load the C
    kernels; None if there is no C compiler, compilation fails or $PLANNER_C_KERNELS is "0"."""
    global _KERNELS, _KERNELS_TRIED
    with COMPILE_LOCK:
        if _KERNELS_TRIED:
            return _KERNELS
        _KERNELS_TRIED = True
        if os.environ.get("PLANNER_C_KERNELS", "1") == "0":
            return None
        lib_path = shared_library(kernel_source(), "minmax_kernels", _KERNEL_FLAGS, timeout_s=120.0)
        if lib_path is None:
            return None
        try:
            lib = ctypes.CDLL(str(lib_path))
        except OSError:
            return None
        ptr, c_int, c_double, c_long = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_long
        lib.mm_ratios.argtypes = [c_int, ptr, ptr, ptr, ptr, ptr]
        lib.mm_ratios.restype = None
        lib.mm_curved.argtypes = [c_int, ptr, ptr, ptr]
        lib.mm_curved.restype = c_double
        lib.mm_condense_diag.argtypes = [c_int, ptr, ptr, c_long, c_long, ptr, ptr, c_int, ptr, ptr]
        lib.mm_condense_diag.restype = None
        lib.mm_positive.argtypes = [c_int, ptr]
        lib.mm_positive.restype = c_int
        lib.mm_top.argtypes = [c_int, ptr, ptr, ptr, ptr, ptr, ptr, c_int, ptr, c_long, ptr, ptr]
        lib.mm_top.restype = None
        lib.mm_affine.argtypes = [c_int, ptr, ptr, ptr, ptr, ptr, ptr]
        lib.mm_affine.restype = None
        lib.mm_axpy2.argtypes = [c_int, c_double, ptr, ptr, ptr, ptr, ptr, ptr]
        lib.mm_axpy2.restype = None
        lib.mm_dlam.argtypes = [c_int, c_double, ptr, ptr, ptr, ptr, ptr, ptr]
        lib.mm_dlam.restype = None
        lib.mm_soc.argtypes = [c_int, ptr, ptr, ptr, ptr, ptr, ptr]
        lib.mm_soc.restype = c_int
        lib.mm_lam_update.argtypes = [c_int, c_double, ptr, ptr, ptr]
        lib.mm_lam_update.restype = None
        _KERNELS = lib
        return lib


class Kernels:
    """The solver's scalar loops: the C kernels of ``kernels.c`` when they could be built,
    else numpy code computing the same values (``use_c`` tells which). Arrays must be float64."""

    def __init__(self, size: int, use_c: bool = True) -> None:
        self._lib = load_kernels() if use_c else None
        self._out2 = np.zeros(2)
        self._out2_p = self._out2.ctypes.data
        self._out3 = np.zeros(3)
        self._out3_p = self._out3.ctypes.data
        # getting an array's address through numpy's ctypes interface costs more than copying a
        # vector of this size (docs/SOLVER.md): registered (persistent, contiguous) arrays are passed
        # by their cached address, others are copied into these slots first
        self._slots = [np.zeros(max(size, 1)) for _ in range(4)]
        self._slot_ptrs = [b.ctypes.data for b in self._slots]
        self._known: dict[int, int] = {}
        self._keep: list[NDArray[np.generic]] = []

    @property
    def use_c(self) -> bool:
        return self._lib is not None

    def register(self, *arrays: NDArray[np.generic]) -> None:
        """Pass these (contiguous, kept alive here) arrays by their address from now on."""
        for a in arrays:
            if a.flags.c_contiguous or a.flags.f_contiguous:
                self._known[id(a)] = a.ctypes.data
                self._keep.append(a)

    def _ptr(self, a: FloatArray, slot: int) -> int:
        known = self._known.get(id(a))
        if known is not None:
            return known
        if slot < 0:
            raise InvalidParameterError("kernel outputs must be registered buffers")
        buf = self._slots[slot]
        if a.ndim != 1 or a.size > buf.size:
            raise InvalidParameterError("kernel arguments must be vectors no longer than the slots")
        buf[: a.size] = a
        return self._slot_ptrs[slot]

    def _address(self, a: NDArray[np.generic]) -> int:
        """Address of a contiguous array (cached if registered; only the set of entries is read)."""
        known = self._known.get(id(a))
        if known is not None:
            return known
        if not (a.flags.c_contiguous or a.flags.f_contiguous) or a.dtype != np.float64:
            raise InvalidParameterError("kernel matrices must be contiguous float64")
        return int(a.ctypes.data)

    def ratios(self, f: FloatArray, jdv: FloatArray | None, lam: FloatArray,
               dlam: FloatArray | None) -> tuple[float, float]:
        """(boundary of f + alpha jdv >= 0, boundary of lam + alpha dlam >= 0); inf for a None part."""
        lib = self._lib
        if lib is None:
            return (_ratio(f, jdv) if jdv is not None else math.inf,
                    _ratio(lam, dlam) if dlam is not None else math.inf)
        lib.mm_ratios(f.size, self._ptr(f, 0), None if jdv is None else self._ptr(jdv, 1), self._ptr(lam, 2),
                      None if dlam is None else self._ptr(dlam, 3), self._out2_p)
        out = self._out2
        return float(out[0]), float(out[1])

    def curved(self, f: FloatArray, jdv: FloatArray, f1: FloatArray) -> float:
        """Smallest positive root of the curved rows' quadratic model (the solver's curved-step rule):
        -1 if ``f1`` is not finite, -2 if no row is curved, inf if no root is positive."""
        lib = self._lib
        if lib is None:
            return _curved_root_np(f, jdv, f1)
        return float(lib.mm_curved(f.size, self._ptr(f, 0), self._ptr(jdv, 1), self._ptr(f1, 2)))

    def positive(self, f: FloatArray) -> bool:
        """True if every entry is > 0 and finite."""
        lib = self._lib
        if lib is None:
            return bool((f > 0.0).all() and np.isfinite(f).all())
        return bool(lib.mm_positive(f.size, self._ptr(f, 0)))

    def top(self, lam: FloatArray, f: FloatArray, sign: FloatArray, grad_l: FloatArray, hess_buf: FloatArray,
            dscale: FloatArray, sd: FloatArray, inv_f: FloatArray) -> tuple[float, float, bool]:
        """dscale = lam / F, sd = sign dscale, inv_f = 1 / F (in place); returns (max |grad_l|,
        max lam F, whether every entry of ``hess_buf`` is finite). Needs m > 0 and n > 0."""
        lib = self._lib
        if lib is None:
            np.divide(lam, f, out=dscale)
            np.multiply(sign, dscale, out=sd)
            np.divide(1.0, f, out=inv_f)
            return (float(np.abs(grad_l).max()), float((lam * f).max()), bool(np.isfinite(hess_buf).all()))
        lib.mm_top(f.size, self._ptr(lam, 0), self._ptr(f, 1), self._ptr(sign, 2), self._ptr(dscale, -1),
                   self._ptr(sd, -1), self._ptr(inv_f, -1), grad_l.size, self._ptr(grad_l, 3), hess_buf.size,
                   self._address(hess_buf), self._out3_p)
        out = self._out3
        return float(out[0]), float(out[1]), bool(out[2] != 0.0)

    def affine(self, lam: FloatArray, f: FloatArray, dscale: FloatArray, jdv0: FloatArray,
               dlam_aff: FloatArray) -> tuple[float, float]:
        """dlam_aff = -lam - dscale jdv0 (in place); returns the ratios of (F, jdv0) and (lam, dlam_aff)."""
        lib = self._lib
        if lib is None:
            np.copyto(dlam_aff, -lam - dscale * jdv0)
            return _ratio(f, jdv0), _ratio(lam, dlam_aff)
        lib.mm_affine(f.size, self._ptr(lam, 0), self._ptr(f, 1), self._ptr(dscale, 2), self._ptr(jdv0, 3),
                      self._ptr(dlam_aff, -1), self._out2_p)
        out = self._out2
        return float(out[0]), float(out[1])

    def axpy2(self, a: float, x1: FloatArray, dx1: FloatArray, o1: FloatArray, x2: FloatArray,
              dx2: FloatArray, o2: FloatArray) -> None:
        """o1 = x1 + a dx1, o2 = x2 + a dx2 (in place)."""
        lib = self._lib
        if lib is None:
            np.copyto(o1, x1 + a * dx1)
            np.copyto(o2, x2 + a * dx2)
            return
        lib.mm_axpy2(x1.size, a, self._ptr(x1, 0), self._ptr(dx1, 1), self._ptr(o1, -1), self._ptr(x2, 2),
                     self._ptr(dx2, 3), self._ptr(o2, -1))

    def dlam(self, mu: float, inv_f: FloatArray, lam: FloatArray, dscale: FloatArray, jdv: FloatArray,
             q: FloatArray | None, out: FloatArray) -> FloatArray:
        """out = mu inv_f - lam - dscale (jdv [+ q]) (in place); returns out."""
        lib = self._lib
        if lib is None:
            np.copyto(out, mu * inv_f - lam - dscale * (jdv if q is None else jdv + q))
            return out
        lib.mm_dlam(lam.size, mu, self._ptr(inv_f, 0), self._ptr(lam, 1), self._ptr(dscale, 2),
                    self._ptr(jdv, 3), None if q is None else self._ptr(q, -1), self._ptr(out, -1))
        return out

    def soc(self, f1: FloatArray, f: FloatArray, jdv: FloatArray, sd: FloatArray, q: FloatArray,
            sdq: FloatArray) -> int:
        """q = F(v + dv) - F - J dv where < -0.1 F else 0, sdq = sd q (in place); -1 if F(v + dv) is not
        finite, 1 if some q != 0, else 0."""
        lib = self._lib
        if lib is None:
            if not np.isfinite(f1).all():
                return -1
            qq = f1 - f - jdv
            np.copyto(q, np.where(qq < -0.1 * f, qq, 0.0))
            np.multiply(sd, q, out=sdq)
            return 1 if q.any() else 0
        return int(lib.mm_soc(f.size, self._ptr(f1, 0), self._ptr(f, 1), self._ptr(jdv, 2), self._ptr(sd, 3),
                              self._ptr(q, -1), self._ptr(sdq, -1)))

    def lam_update(self, a: float, lam: FloatArray, dlam: FloatArray, out: FloatArray) -> FloatArray:
        """out = max(lam + a dlam, 1e-300) (``out`` not ``lam``); returns out."""
        lib = self._lib
        if lib is None:
            np.copyto(out, np.maximum(lam + a * dlam, 1e-300))
            return out
        lib.mm_lam_update(lam.size, a, self._ptr(lam, 0), self._ptr(dlam, 1), self._ptr(out, -1))
        return out

    def condense_diag(self, rows: NDArray[np.intp], cols: NDArray[np.intp], jac: FloatArray, sd: FloatArray,
                      w_mat: FloatArray, work: FloatArray) -> None:
        """W[c, c] -= sum over the single-entry rows r (column c) of J[r, c]^2 sd[r], in place."""
        n = w_mat.shape[0]
        lib = self._lib
        known = self._known
        if lib is None or id(w_mat) not in known or id(rows) not in known or id(cols) not in known:
            vals = jac[rows, cols]
            diag = np.bincount(cols, weights=(vals * sd[rows]) * vals, minlength=n)
            w_mat.flat[:: n + 1] -= diag
            return
        jp = known.get(id(jac))
        if jp is None:
            jp = jac.ctypes.data
        rs, cs = jac.strides
        lib.mm_condense_diag(rows.size, known[id(rows)], known[id(cols)], rs // 8, cs // 8, jp,
                             self._ptr(sd, 0), n, known[id(w_mat)], self._ptr(work, 1))


def _curved_root_np(big_f: FloatArray, jdv: FloatArray, f1: FloatArray) -> float:
    """numpy twin of the C kernel mm_curved (same operations, same order)."""
    if not np.isfinite(f1).all():
        return -1.0
    b = big_f + jdv - f1
    curved = b > 1e-14 * (1.0 + np.abs(big_f))
    if not curved.any():
        return -2.0
    # positive root of bb t^2 - a t - ff = 0, written to avoid cancellation (a handful of curved rows)
    t_min = math.inf
    for a, bb, ff in zip(jdv[curved].tolist(), b[curved].tolist(), big_f[curved].tolist(), strict=True):
        disc = a * a + 4.0 * bb * ff
        if not disc >= 0.0 or disc == math.inf:
            continue
        disc = math.sqrt(disc)
        den = 2.0 * bb if a > 0.0 else disc - a
        if den == 0.0:
            continue
        root = (a + disc) / den if a > 0.0 else 2.0 * ff / den
        if 0.0 < root < t_min:
            t_min = root
    return t_min


def _ratio(x: FloatArray, dx: FloatArray) -> float:
    """min over dx_i < 0 of -x_i / dx_i (inf if no dx_i < 0): the boundary of x + alpha dx >= 0."""
    neg = dx < 0.0
    if not neg.any():
        return math.inf
    return float((-x[neg] / dx[neg]).min())
