"""A primal-dual interior-point method for local saddle points of constrained min-max problems.

Problem (after Copp & Hespanha's method for MPC/MHE):

    min_u max_z f(u, z; p)   subject to  Fu(u; p) >= 0  (min player),  Fz(u, z; p) >= 0  (max player).

One Lagrangian for both players, ``L = f - lam_u . Fu + lam_z . Fz``; with v = (u, z), F = (Fu, Fz),
J = dF/dv and S = diag(-1 on Fu rows, +1 on Fz rows) the perturbed KKT conditions are

    grad f + J^T S lam = 0,   lam o F = mu 1,   F > 0, lam > 0,   mu -> 0.

Newton's step is taken in condensed form: d_lam = mu/F - lam - diag(lam/F) J dv and

    W dv = -grad f - J^T S (mu / F),   W = hess L - J^T S diag(lam/F) J + diag(eps_u I, -eps_z I).

Inertia control makes the iteration seek a *local saddle* rather than any stationary point: W_zz must
be negative definite (Cholesky of -W_zz) and the Schur complement W_uu - W_uz W_zz^-1 W_zu positive
definite (a second Cholesky); these factors also solve the system. A failed factorisation grows the
offending eps by ``eps_growth`` and refactors; after a success each eps shrinks. A point is reported
converged only when the gradient of L, the complementarity and both eps are small, i.e. the
(barrier-augmented) second-order conditions of a local min-max hold there without regularisation.

Wrong inertia is corrected by modified Newton steps rather than by shifts alone (defaults; an eps
shift gives a zero step at an exactly stationary point that is not a saddle, and the barrier path of
a problem whose maxima lie on the boundary, e.g. the MPC/MHE of eq. 11 with Table 1's lambda_d,
bifurcates away from the interior):

* max player (``curvature_steps``): when W_zz + eps_tolerance I is not negative definite, a z-only
  step (u fixed) on the barrier merit phi(z) = f + mu sum log Fz, with W_zz shifted by a multiple of
  its top eigenvalue (More-Sorensen style; or its wrong-signed eigenvalues flipped, Gill-Murray style)
  plus pure negative-curvature trials along the top eigenvector up to the linearised boundary (these
  still move at an exactly stationary point); the best trial that increases phi and keeps F > 0
  wins; the moved constraints' multipliers keep their products lam F;
* min player (``modify_schur``): when the Schur complement is not positive definite its eigenvalues
  are flipped and floored in the factorisation (the step is then a descent direction of the reduced
  problem); the size of the flip counts as eps_u in the convergence test.

The step is the fraction-to-boundary step on the linearised constraints (primal) and on the
multipliers (dual, its own length: ``separate_dual_step``), limited further for curved constraints
by the root of their quadratic model along the step (one evaluation at the full step) after up to
``second_order_corrections`` second-order corrections (without them a nearly active concave
constraint, such as the target's speed bound, jams the step along its tangent), then halved until the
true constraints are strictly positive. The barrier parameter follows either the monotone rule of the
notes ("monotone") or a Mehrotra-style predictor ("predictor", default): W does not depend on mu, so
the affine (mu = 0) direction and the mu direction come from one factorisation. ``deadline`` is
checked at every iteration, including inside the inertia-correction loop, so a solve ends at most
about one iteration after it.

Build once, solve many: :class:`MinMaxProblem` takes CasADi SX expressions, builds one CasADi Function
returning (f, grad f, F, J, hess L) and one returning F, optionally compiles them to C with the system
compiler (cached on disk by a hash of the generated source) and then solves from numpy warm starts.
The solver's scalar loops (step-length ratios, curved-constraint roots, strict feasibility, the
diagonal part of the condensed matrix) run as small C kernels built the same way (numpy twins with
identical results when there is no compiler), on persistent buffers passed by cached address.
"""

from __future__ import annotations

import ctypes
import enum
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from planner.errors import InvalidParameterError, SolverBuildError

__all__ = ["MinMaxProblem", "MinMaxResult", "MinMaxSettings", "MinMaxStatus", "compiled_cache_dir"]

FloatArray = NDArray[np.float64]
CompileMode = Literal["auto", "c", "none"]


class MinMaxStatus(enum.Enum):
    """How one solve ended."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    TIME_LIMIT = "time_limit"
    #: the inertia could not be corrected within the eps cap / number of tries.
    INERTIA_FAILURE = "inertia_failure"
    #: no step length kept the constraints strictly positive.
    LINE_SEARCH_FAILURE = "line_search_failure"
    #: the start point is not strictly feasible (some F <= 0).
    INFEASIBLE_START = "infeasible_start"
    #: an evaluation returned nan or inf.
    NON_FINITE = "non_finite"
    #: ``curvature_run_limit`` consecutive max-player curvature steps (W_zz still not negative definite).
    CURVATURE_STALL = "curvature_stall"


@dataclass(frozen=True, slots=True)
class MinMaxSettings:
    """Settings of one solve (defaults follow docs/SOLVER.md).

    Attributes:
        max_iterations: Newton iterations.
        gradient_tolerance: exit bound on ||grad_v L||_inf.
        complementarity_tolerance: exit bound on max_i lam_i F_i.
        eps_tolerance: both regularisations must be at most this at exit (inertia holds unregularised).
        mu_initial: barrier parameter at the start (lam0 = mu0 / F(v0) unless multipliers are given).
        mu_min: floor of the barrier parameter.
        mu_schedule: "predictor" (Mehrotra-style sigma = (gap_aff / gap)^3) or "monotone" (notes' rule).
        eps_initial: smallest non-zero eps tried when a factorisation fails.
        eps_max: cap of each eps; a failure at the cap ends the solve with INERTIA_FAILURE.
        eps_growth: factor applied to an eps after a failed factorisation.
        eps_shrink: factor applied to each eps after a successful factorisation.
        max_inertia_tries: factorisation attempts per iteration.
        fraction_to_boundary: tau of the fraction-to-boundary rule.
        max_backtracks: halvings of the step to restore strict feasibility.
        escape_gradient: when ||grad L||_inf is below this while an eps is still above
            ``eps_tolerance`` (the iterate is near a stationary point that is not a local saddle),
            step along the offending player's direction of wrong curvature (see ``_escape``).
        curvature_steps: when W_zz (barrier terms included) is not negative definite within
            ``eps_tolerance``, take a max-player step (u fixed) of a modified Newton method on the
            barrier merit f + mu sum log Fz instead of the eps-shifted joint step (see
            ``_curvature_step_z``); symmetric for the min player when the Schur complement is not
            positive definite.
        hold_mu_on_escape: do not decrease mu at iterations that needed a curvature step.
        separate_dual_step: multipliers take their own fraction-to-boundary length (not the primal one).
        modify_schur: when the Schur complement is not positive definite, flip its negative eigenvalues
            (modified Newton step for the min player) instead of growing eps_u.
        min_curvature_length: length (in u's units) of the negative-curvature component added to the
            step when the Schur complement is indefinite (0 = off).
        multiplier_safeguard: kappa > 1 keeps each lam within [mu / (kappa F), kappa mu / F] after a
            step (0 = off).
        escape_multipliers: after a max-player curvature step its multipliers are "product" (keep
            lam F), "barrier" (mu / F) or "keep" (unchanged), "bounded" (product, capped).
        curvature_step_max: longest negative-curvature trial (variables' units; the fraction-to-boundary
            length is used when shorter). 2: on evasive-6 (lambda_d = 55, 16 seeds) the trials from 10
            needed 3-4 halvings before phi increased; from 2 the step costs less at the same
            iterations per step (21.0 vs 21.5).
        curvature_backtracks: halvings of each curvature-step trial (8: a trial shorter than 1/256 of its
            first length is not worth the merit evaluations; 14 before, same iterations on the MPC/MHE).
        curvature_modification: how a curvature step makes W_zz negative definite. "shift" (default):
            -W_zz + s I with s = curvature_shift_factor * max(top eigenvalue, floor), which needs only
            W_zz's top eigenpair (LAPACK dsyevr, ~0.1 ms for the 50 x 50 MPC/MHE block) and one
            Cholesky factor; the top direction keeps curvature -(s - ev_top), the others are damped.
            "flip": the full eigendecomposition (~0.3 ms) with wrong-signed eigenvalues flipped and
            floored. On 301 replayed steps per case (lambda_d = 50) "shift" with 1.5 took 27.6 vs
            29.4 iterations per step on evasive-6 at 0.84 vs 0.90 ms CPU per iteration, and as many
            or fewer iterations in the other eight cases, with the same convergence.
        curvature_shift_factor: s / ev_top of the "shift" modification (> 1).
        curvature_run_limit: end the solve with CURVATURE_STALL when the max player's inertia is still
            wrong after this many consecutive curvature steps (0 = off; for warm starts that landed
            in a region without a local max of the max player, where further steps rarely recover).
        second_order_corrections: passes of the curved-constraint correction of the step (0 = off). 1:
            on 301 replayed MPC/MHE steps per case (lambda_d = 50) one pass took fewer iterations
            than two in 8 of 9 cases (evasive-6 27.6 -> 23.0 per step, p95 52 -> 39) and none gave
            the jamming of 0 (evasive-6 154 iterations per step, 73 % converged).
        deadline: absolute time.perf_counter() value after which the solve stops (TIME_LIMIT).
    """

    max_iterations: int = 140
    gradient_tolerance: float = 1e-4
    complementarity_tolerance: float = 1e-5
    eps_tolerance: float = 1e-6
    mu_initial: float = 1e-1
    mu_min: float = 1e-10
    mu_schedule: Literal["predictor", "monotone"] = "predictor"
    eps_initial: float = 1e-9
    eps_max: float = 1e2
    eps_growth: float = 10.0
    eps_shrink: float = 0.25
    max_inertia_tries: int = 30
    fraction_to_boundary: float = 0.99
    max_backtracks: int = 40
    escape_gradient: float = 0.0
    curvature_steps: bool = True
    hold_mu_on_escape: bool = False
    second_order_corrections: int = 1
    separate_dual_step: bool = True
    modify_schur: bool = True
    min_curvature_length: float = 0.0
    multiplier_safeguard: float = 0.0
    escape_multipliers: Literal["product", "barrier", "keep", "bounded"] = "product"
    curvature_step_max: float = 2.0
    curvature_backtracks: int = 8
    curvature_run_limit: int = 0
    curvature_modification: Literal["shift", "flip"] = "shift"
    curvature_shift_factor: float = 1.5
    deadline: float | None = None

    def __post_init__(self) -> None:
        if self.max_iterations < 1 or self.max_inertia_tries < 1 or self.max_backtracks < 0:
            raise InvalidParameterError("iteration counts must be positive")
        for name in ("gradient_tolerance", "complementarity_tolerance", "eps_tolerance", "mu_initial",
                     "mu_min", "eps_initial", "eps_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InvalidParameterError(f"{name} must be finite and > 0, got {v!r}")
        if not self.eps_growth > 1.0 or not 0.0 < self.eps_shrink < 1.0:
            raise InvalidParameterError("need eps_growth > 1 and 0 < eps_shrink < 1")
        if not 0.0 < self.fraction_to_boundary < 1.0:
            raise InvalidParameterError("fraction_to_boundary must be in (0, 1)")
        if self.curvature_run_limit < 0 or self.curvature_backtracks < 0:
            raise InvalidParameterError("curvature_run_limit and curvature_backtracks must be >= 0")
        if self.curvature_modification not in ("shift", "flip") or not self.curvature_shift_factor > 1.0:
            raise InvalidParameterError("curvature_modification must be 'shift' or 'flip', shift factor > 1")
        if self.escape_multipliers not in ("product", "barrier", "keep", "bounded"):
            raise InvalidParameterError(f"unknown escape_multipliers {self.escape_multipliers!r}")
        if self.mu_schedule not in ("predictor", "monotone"):
            raise InvalidParameterError(f"unknown mu_schedule {self.mu_schedule!r}")


@dataclass(frozen=True, slots=True)
class MinMaxResult:
    """Outcome of :meth:`MinMaxProblem.solve`.

    Attributes:
        status: see MinMaxStatus.
        u, z: last iterate of each player.
        lambda_u, lambda_z: multipliers of Fu and Fz.
        objective: f(u, z) at the last iterate.
        iterations: Newton iterations done.
        gradient_norm: ||grad_v L||_inf at the last iterate.
        complementarity: max_i lam_i F_i at the last iterate.
        eps_u, eps_z: regularisations used in the last factorisation.
        mu: barrier parameter at exit.
        solve_time_s: wall-clock time of the solve.
    """

    status: MinMaxStatus
    u: FloatArray
    z: FloatArray
    lambda_u: FloatArray
    lambda_z: FloatArray
    objective: float
    iterations: int
    gradient_norm: float
    complementarity: float
    eps_u: float
    eps_z: float
    mu: float
    solve_time_s: float
    history: list[tuple[float, float, float, float, float]] = field(default_factory=list)

    @property
    def converged(self) -> bool:
        return self.status is MinMaxStatus.CONVERGED


def compiled_cache_dir() -> Path:
    """Where compiled solver functions are cached: $PLANNER_CACHE_DIR or ~/.cache/coop_uav_tracking."""
    env = os.environ.get("PLANNER_CACHE_DIR")
    if env:
        return Path(env)
    return Path.home() / ".cache" / "coop_uav_tracking"


_COMPILE_LOCK = threading.Lock()
_DEFAULT_CFLAGS = "-Og"


def _shared_library(
    source: bytes, name: str, flags: Sequence[str], timeout_s: float, salt: bytes = b""
) -> Path | None:
    """The shared library built from the C ``source`` with ``flags``, cached in
    :func:`compiled_cache_dir` as ``<name>_<hash of source, salt and flags>.so``; on a miss it is
    compiled in a temporary folder and published atomically (concurrent builders never load a
    half-written library). None if there is no C compiler or the build fails. Call with
    ``_COMPILE_LOCK`` held."""
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        return None
    digest = hashlib.sha256(source + salt + " ".join(flags).encode()).hexdigest()[:20]
    cache = compiled_cache_dir()
    lib = cache / f"{name}_{digest}.so"
    if lib.exists():
        return lib
    try:
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_bytes(source)
            tmp_lib = Path(tmp) / "out.so"
            subprocess.run(
                [compiler, *flags, "-fPIC", "-shared", "-o", str(tmp_lib), str(src), "-lm"],
                check=True, capture_output=True, timeout=timeout_s,
            )
            fd, staged = tempfile.mkstemp(dir=cache, suffix=".so.tmp")
            os.close(fd)
            shutil.copyfile(tmp_lib, staged)
            os.replace(staged, lib)
    except (OSError, subprocess.SubprocessError):
        return None
    return lib


def _compile_functions(functions: list[ca.Function], name: str) -> list[ca.Function] | None:
    """Generate C for ``functions``, compile to a shared library (cached by source hash), load them.

    Compiler flags come from $PLANNER_CFLAGS (default "-Og": the generated functions are one long
    straight-line block; for the 70-variable MPC/MHE, -Og evaluates ~3x faster than -O0 (38 vs 121 us)
    and compiles in ~25 s (-O0 ~10 s, -O1 ~80 s) on the 2-core machine. IEEE semantics are the same at
    every level (no -ffast-math), so the results do not depend on the flag).

    Returns None if no C compiler is available or compilation fails (the caller keeps SX functions).
    """
    with _COMPILE_LOCK, tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for fn in functions:
            cg.add(fn)
        cg.generate(tmp + os.sep)
        source = (Path(tmp) / f"{name}.c").read_bytes()
        flags = os.environ.get("PLANNER_CFLAGS", _DEFAULT_CFLAGS).split()
        salt = str(getattr(ca, "__version__", "")).encode()
        lib = _shared_library(source, name, flags, timeout_s=600.0, salt=salt)
        if lib is None:
            return None
        try:
            return [ca.external(fn.name(), str(lib)) for fn in functions]
        except RuntimeError:
            return None


# -- small C kernels for the per-iteration scalar loops -----------------------------------------

#: C source of the solver's scalar loops (step-length ratios, curved-constraint roots, the diagonal
#: part of the condensed matrix, strict feasibility). Each reproduces its numpy fallback operation by
#: operation (same IEEE double expressions in the same order; built with -ffp-contract=off so that no
#: multiply-add is fused), so results are identical with or without a C compiler.
_KERNEL_SOURCE = r"""
#include <math.h>

/* min over dx_i < 0 of -x_i / dx_i; INFINITY if there is none; NAN if a ratio is NAN (as numpy's min) */
static double ratio(int n, const double *x, const double *dx) {
    double best = INFINITY;
    for (int i = 0; i < n; i++) {
        if (dx[i] < 0.0) {
            double r = -x[i] / dx[i];
            if (r != r) return NAN;
            if (r < best) best = r;
        }
    }
    return best;
}

/* out[0] = ratio(f, jdv) (if jdv), out[1] = ratio(lam, dlam) (if dlam) */
void mm_ratios(int n, const double *f, const double *jdv, const double *lam, const double *dlam,
               double *out) {
    out[0] = jdv ? ratio(n, f, jdv) : INFINITY;
    out[1] = dlam ? ratio(n, lam, dlam) : INFINITY;
}

/* smallest positive root over the curved rows of F + t J dv - t^2 b, b = F + J dv - F(v + dv);
   -1 if F(v + dv) is not finite, -2 if no row is curved, INFINITY if no positive root */
double mm_curved(int n, const double *f, const double *jdv, const double *f1) {
    for (int i = 0; i < n; i++)
        if (!isfinite(f1[i])) return -1.0;
    double t_min = INFINITY;
    int curved = 0;
    for (int i = 0; i < n; i++) {
        double a = jdv[i], ff = f[i];
        double bb = (ff + a) - f1[i];
        if (!(bb > 1e-14 * (1.0 + fabs(ff)))) continue;
        curved = 1;
        double disc = a * a + 4.0 * bb * ff;
        if (!(disc >= 0.0) || disc == INFINITY) continue;
        disc = sqrt(disc);
        double den = a > 0.0 ? 2.0 * bb : disc - a;
        if (den == 0.0) continue;
        double root = a > 0.0 ? (a + disc) / den : 2.0 * ff / den;
        if (0.0 < root && root < t_min) t_min = root;
    }
    return curved ? t_min : -2.0;
}

/* W[c, c] -= sum over single-entry rows r of J (column c) of (J[r, c] sd[r]) J[r, c]; J[r, c] at
   r row_stride + c col_stride, W row-major (n x n), work: n doubles (the per-column sums, accumulated
   in the order of the entries, as numpy's bincount does) */
void mm_condense_diag(int nnz, const long *rows, const long *cols, long row_stride, long col_stride,
                      const double *jac, const double *sd, int n, double *w, double *work) {
    for (int c = 0; c < n; c++) work[c] = 0.0;
    for (int k = 0; k < nnz; k++) {
        double val = jac[rows[k] * row_stride + cols[k] * col_stride];
        work[cols[k]] += (val * sd[rows[k]]) * val;
    }
    for (int c = 0; c < n; c++) w[c * (long)n + c] -= work[c];
}

/* top of an iteration: dscale = lam / F, sd = sign dscale, inv_f = 1 / F (m rows); out[0] = max |g_l|
   (n entries), out[1] = max lam F, out[2] = 1 if the nh entries of hess are finite (maxima are NAN if
   an entry is NAN, as numpy's) */
void mm_top(int m, const double *lam, const double *f, const double *sign, double *dscale, double *sd,
            double *inv_f, int n, const double *grad_l, long nh, const double *hess, double *out) {
    double gmax = -INFINITY, cmax = -INFINITY;
    int gnan = 0, cnan = 0;
    for (int i = 0; i < n; i++) {
        double a = fabs(grad_l[i]);
        if (a != a) gnan = 1; else if (a > gmax) gmax = a;
    }
    for (int i = 0; i < m; i++) {
        double c = lam[i] * f[i];
        if (c != c) cnan = 1; else if (c > cmax) cmax = c;
        dscale[i] = lam[i] / f[i];
        sd[i] = sign[i] * dscale[i];
        inv_f[i] = 1.0 / f[i];
    }
    int finite = 1;
    for (long i = 0; i < nh; i++)
        if (!isfinite(hess[i])) { finite = 0; break; }
    out[0] = gnan ? NAN : gmax;
    out[1] = cnan ? NAN : cmax;
    out[2] = finite;
}

/* predictor: dlam_aff = -lam - dscale jdv0; out[0], out[1] = the ratios of (f, jdv0) and (lam, dlam_aff) */
void mm_affine(int m, const double *lam, const double *f, const double *dscale, const double *jdv0,
               double *dlam_aff, double *out) {
    for (int i = 0; i < m; i++) dlam_aff[i] = -lam[i] - dscale[i] * jdv0[i];
    out[0] = ratio(m, f, jdv0);
    out[1] = ratio(m, lam, dlam_aff);
}

/* x + a dx for two pairs (the affine point of the predictor) */
void mm_axpy2(int m, double a, const double *x1, const double *dx1, double *o1, const double *x2,
              const double *dx2, double *o2) {
    for (int i = 0; i < m; i++) { o1[i] = x1[i] + a * dx1[i]; o2[i] = x2[i] + a * dx2[i]; }
}

/* dlam = mu inv_f - lam - dscale (jdv [+ q]) */
void mm_dlam(int m, double mu, const double *inv_f, const double *lam, const double *dscale,
             const double *jdv, const double *q, double *dlam) {
    if (q)
        for (int i = 0; i < m; i++) dlam[i] = mu * inv_f[i] - lam[i] - dscale[i] * (jdv[i] + q[i]);
    else
        for (int i = 0; i < m; i++) dlam[i] = mu * inv_f[i] - lam[i] - dscale[i] * jdv[i];
}

/* second-order correction: q = F(v + dv) - F - J dv where below -0.1 F, else 0; sdq = sd q;
   returns -1 if F(v + dv) is not finite, 1 if some q != 0, else 0 */
int mm_soc(int m, const double *f1, const double *f, const double *jdv, const double *sd, double *q,
           double *sdq) {
    for (int i = 0; i < m; i++)
        if (!isfinite(f1[i])) return -1;
    int any = 0;
    for (int i = 0; i < m; i++) {
        double qi = f1[i] - f[i] - jdv[i];
        qi = qi < -0.1 * f[i] ? qi : 0.0;
        if (qi != 0.0) any = 1;
        q[i] = qi;
        sdq[i] = sd[i] * qi;
    }
    return any;
}

/* lam + a dlam, floored at 1e-300 (NAN kept, as numpy's maximum) */
void mm_lam_update(int m, double a, const double *lam, const double *dlam, double *out) {
    for (int i = 0; i < m; i++) {
        double x = lam[i] + a * dlam[i];
        out[i] = (x != x || x > 1e-300) ? x : 1e-300;
    }
}

/* 1 if every f_i > 0 and finite, else 0 */
int mm_positive(int n, const double *f) {
    for (int i = 0; i < n; i++)
        if (!(f[i] > 0.0) || f[i] == INFINITY) return 0;
    return 1;
}
"""

_KERNEL_FLAGS = ("-O2", "-ffp-contract=off", "-fno-fast-math")
_KERNELS: ctypes.CDLL | None = None
_KERNELS_TRIED = False


def _load_kernels() -> ctypes.CDLL | None:
    """Compile (once, cached on disk by a hash of the source like the CasADi functions) and load the C
    kernels; None if there is no C compiler, compilation fails or $PLANNER_C_KERNELS is "0"."""
    global _KERNELS, _KERNELS_TRIED
    with _COMPILE_LOCK:
        if _KERNELS_TRIED:
            return _KERNELS
        _KERNELS_TRIED = True
        if os.environ.get("PLANNER_C_KERNELS", "1") == "0":
            return None
        lib_path = _shared_library(_KERNEL_SOURCE.encode(), "minmax_kernels", _KERNEL_FLAGS, timeout_s=120.0)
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


class _Kernels:
    """The solver's scalar loops: the C kernels of :data:`_KERNEL_SOURCE` when they could be built,
    else numpy code computing the same values (``use_c`` tells which). Arrays must be float64."""

    def __init__(self, size: int, use_c: bool = True) -> None:
        self._lib = _load_kernels() if use_c else None
        self._out2 = np.zeros(2)
        self._out2_p = self._out2.ctypes.data
        self._out3 = np.zeros(3)
        self._out3_p = self._out3.ctypes.data
        # getting an array's address through numpy's ctypes interface costs ~3 us, copying ~100
        # doubles ~0.8 us: registered (persistent, contiguous) arrays are passed by their cached
        # address, others are copied into these slots first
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
        """Smallest positive root of the curved rows' quadratic model (:meth:`MinMaxProblem._curved_step`):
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


class _Evaluator:
    """Calls a CasADi Function through its buffer interface: numpy in, numpy out, no DM conversion.

    (About 10x faster than ``fn(*args)`` plus ``.full()`` for the ~70-variable problems here.) Outputs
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


def _chol(a: FloatArray) -> FloatArray | None:
    """Lower Cholesky factor of a symmetric matrix, or None if it is not (numerically) positive definite."""
    c, info = lapack.dpotrf(a, lower=1, clean=1, overwrite_a=0)
    if info != 0:
        return None
    return c  # type: ignore[no-any-return]


def _chol_inplace(a: FloatArray) -> FloatArray | None:
    """Like :func:`_chol` but factors a Fortran-ordered buffer in place (no copy) and leaves the strict
    upper triangle as it was (only :func:`_trsolve`, which reads the lower triangle, uses the factor)."""
    c, info = lapack.dpotrf(a, lower=1, clean=0, overwrite_a=1)
    if info != 0:
        return None
    return c  # type: ignore[no-any-return]


def _trsolve(lower: FloatArray, b: FloatArray, trans: int = 0) -> FloatArray:
    x, info = lapack.dtrtrs(lower, b, lower=1, trans=trans)
    if info != 0:
        raise np.linalg.LinAlgError("singular triangular factor")
    return x  # type: ignore[no-any-return]


def _step_length(r_f: float, r_lam: float, tau: float, use_f: bool, use_lam: bool) -> float:
    """tau times the largest alpha in (0, 1/tau] within the boundary ratios used (see ``_max_step``)."""
    alpha = 1.0 / tau
    if use_f:
        alpha = min(alpha, r_f)
    if use_lam:
        alpha = min(alpha, r_lam)
    return min(1.0, tau * alpha)


def _ratio(x: FloatArray, dx: FloatArray) -> float:
    """min over dx_i < 0 of -x_i / dx_i (inf if no dx_i < 0): the boundary of x + alpha dx >= 0."""
    neg = dx < 0.0
    if not neg.any():
        return math.inf
    return float((-x[neg] / dx[neg]).min())


class MinMaxProblem:
    """A constrained min-max problem built once from CasADi SX expressions and solved many times.

    Args:
        u: SX column of the min player's variables.
        z: SX column of the max player's variables.
        objective: scalar SX f(u, z, p).
        min_constraints: SX column Fu(u, p) >= 0 (must not depend on z), or None.
        max_constraints: SX column Fz(u, z, p) >= 0, or None.
        parameters: SX column p of numeric parameters given at solve time, or None.
        compile: "c" compile to C (error if impossible), "auto" try C and fall back to SX, "none" SX only.
        name: C symbol prefix of the compiled functions.

    Raises:
        SolverBuildError: inconsistent expressions, or compile="c" and compilation failed.
    """

    def __init__(
        self,
        u: ca.SX,
        z: ca.SX,
        objective: ca.SX,
        min_constraints: ca.SX | None = None,
        max_constraints: ca.SX | None = None,
        parameters: ca.SX | None = None,
        *,
        compile: CompileMode = "auto",
        name: str = "minmax",
    ) -> None:
        try:
            p = parameters if parameters is not None else ca.SX.sym("p_unused", 0)
            fu = min_constraints if min_constraints is not None else ca.SX(0, 1)
            fz = max_constraints if max_constraints is not None else ca.SX(0, 1)
            if objective.numel() != 1:
                raise SolverBuildError("objective must be scalar")
            if fu.numel() and ca.depends_on(fu, z):
                raise SolverBuildError("min-player constraints Fu must not depend on z")
            self.n_u = int(u.numel())
            self.n_z = int(z.numel())
            self.n_fu = int(fu.numel())
            self.n_fz = int(fz.numel())
            self.n_p = int(p.numel())
            v = ca.vertcat(u, z)
            big_f = ca.vertcat(fu, fz)
            m = self.n_fu + self.n_fz
            lam = ca.SX.sym("lam", m)
            sign = np.concatenate([-np.ones(self.n_fu), np.ones(self.n_fz)])
            lagrangian = objective + ca.dot(ca.DM(sign) * lam, big_f) if m else objective
            hess_l = ca.hessian(lagrangian, v)[0]
            grad_f = ca.gradient(objective, v)
            jac = ca.jacobian(big_f, v) if m else ca.SX(0, v.numel())
            jac_rows, jac_cols = (np.asarray(a, dtype=np.intp) for a in jac.sparsity().get_triplet())
            kkt = ca.Function(
                f"{name}_kkt",
                [v, lam, p],
                [objective, grad_f, big_f, ca.densify(jac), ca.densify(hess_l)],
                ["v", "lam", "p"],
                ["f", "g", "F", "J", "H"],
            )
            cons = ca.Function(f"{name}_cons", [v, p], [big_f, objective], ["v", "p"], ["F", "f"])
        except SolverBuildError:
            raise
        except Exception as exc:  # casadi raises RuntimeError/TypeError with its own messages
            raise SolverBuildError(f"could not build the min-max functions: {exc}") from exc
        self._sign = sign
        self._kern = _Kernels(max(m, self.n_u + self.n_z))
        self._init_structure(jac_rows, jac_cols, m)
        self.compiled = False
        if compile in ("c", "auto"):
            out = _compile_functions([kkt, cons], name)
            if out is not None:
                kkt, cons = out
                self.compiled = True
            elif compile == "c":
                raise SolverBuildError("C compilation of the min-max functions failed")
        elif compile != "none":
            raise InvalidParameterError(f"unknown compile mode {compile!r}")
        self._kkt = _Evaluator(kkt)
        self._cons = _Evaluator(cons)
        # the evaluators' persistent outputs: the Hessian (its finiteness test) and F(v)
        self._hess_raw = self._kkt.outputs[4]
        self._kern.register(self._sign, self._hess_raw, self._cons.outputs[0])
        # casadi functions keep per-call work memory; calls from several threads must not overlap
        self._lock = threading.Lock()
        self._schur_nc: FloatArray | None = None
        self._lz_memo: tuple[float, FloatArray | None] | None = None

    def _init_structure(self, jac_rows: NDArray[np.intp], jac_cols: NDArray[np.intp], m: int) -> None:
        """Sparsity of J used by the condensed matrix and preallocated factorisation buffers.

        Rows of J with one structural non-zero (simple bounds, e.g. all Fu rows of the MPC/MHE and the
        box rows of D) contribute only to the diagonal of J^T S diag(lam/F) J; the other rows span a
        column range [c0, c1) (for the MPC/MHE: the target's velocity, d and w), where their product
        is formed densely. Zero entries of J then add no exact zeros, so W differs from the dense
        product only by the order of the summation (round-off).
        """
        n = self.n_u + self.n_z
        counts = np.bincount(jac_rows, minlength=m) if m else np.zeros(0, dtype=np.intp)
        single = counts[jac_rows] == 1
        self._jd_rows = np.ascontiguousarray(jac_rows[single], dtype=np.intp)
        self._jd_cols = np.ascontiguousarray(jac_cols[single], dtype=np.intp)
        multi_rows = np.flatnonzero(counts > 1)
        self._jm_rows = multi_rows
        if multi_rows.size:
            cols = jac_cols[np.isin(jac_rows, multi_rows)]
            self._jm_span = (int(cols.min()), int(cols.max()) + 1)
        else:
            self._jm_span = (0, 0)
        self._n_v = n
        # Fortran order like the evaluator's Hessian (a plain copy) and the LAPACK buffers its blocks
        # are copied into; W's values do not depend on the layout
        self._w_buf = np.zeros((n, n), order="F")
        self._diag_buf = np.zeros(n)
        # per-iteration copies of the evaluator's outputs, and products, in persistent buffers
        self._g_buf = np.zeros(n)
        self._f_buf = np.zeros(m)
        self._jac_buf = np.zeros((m, n))
        self._sd_buf = np.zeros(m)
        self._jdv0_buf = np.zeros(m)
        self._jdv_buf = np.zeros(m)
        self._gl_buf = np.zeros(n)
        self._dscale_buf = np.zeros(m)
        self._inv_f_buf = np.zeros(m)
        self._dlam_aff_buf = np.zeros(m)
        self._aff_lam_buf = np.zeros(m)
        self._aff_f_buf = np.zeros(m)
        self._dlam_buf = np.zeros(m)
        self._q_buf = np.zeros(m)
        self._sdq_buf = np.zeros(m)
        self._lam_bufs = (np.zeros(m), np.zeros(m))
        self._kern.register(self._gl_buf, self._dscale_buf, self._inv_f_buf, self._dlam_aff_buf,
                            self._aff_lam_buf, self._aff_f_buf, self._dlam_buf, self._q_buf, self._sdq_buf,
                            *self._lam_bufs)
        self._kern.register(self._jd_rows, self._jd_cols, self._w_buf, self._diag_buf, self._f_buf,
                            self._jac_buf, self._sd_buf, self._jdv0_buf, self._jdv_buf)
        self._lz_buf = np.zeros((self.n_z, self.n_z), order="F")
        self._zz_buf = np.zeros((self.n_z, self.n_z), order="F")
        self._ls_buf = np.zeros((self.n_u, self.n_u), order="F")

    def _condensed(self, hess: FloatArray, jac: FloatArray, sd: FloatArray) -> FloatArray:
        """W = hess L - J^T diag(sd) J with sd = S lam / F, using the structure of J (see
        :meth:`_init_structure`). Returns a preallocated buffer (overwritten by the next call)."""
        w_mat = self._w_buf
        np.copyto(w_mat, hess)
        if self._jd_rows.size:
            self._kern.condense_diag(self._jd_rows, self._jd_cols, jac, sd, w_mat, self._diag_buf)
        if self._jm_rows.size:
            c0, c1 = self._jm_span
            jm = jac[self._jm_rows, c0:c1]
            w_mat[c0:c1, c0:c1] -= (jm.T * sd[self._jm_rows]) @ jm
        return w_mat

    # -- evaluation helpers ---------------------------------------------------------------------

    def _p(self, p: FloatArray | None) -> FloatArray:
        if self.n_p == 0:
            return np.zeros(0)
        if p is None:
            raise InvalidParameterError("this problem needs parameters p")
        arr = np.asarray(p, dtype=np.float64).reshape(-1)
        if arr.shape != (self.n_p,):
            raise InvalidParameterError(f"p must have length {self.n_p}, got {arr.shape}")
        return arr

    def constraints(self, u: FloatArray, z: FloatArray, p: FloatArray | None = None) -> FloatArray:
        """F = (Fu(u), Fz(u, z)) at a point."""
        v = np.concatenate([np.asarray(u, float).reshape(-1), np.asarray(z, float).reshape(-1)])
        with self._lock:
            out = self._cons(v, self._p(p))
            return out[0].copy()

    def objective(self, u: FloatArray, z: FloatArray, p: FloatArray | None = None) -> float:
        """f(u, z; p)."""
        v = np.concatenate([np.asarray(u, float).reshape(-1), np.asarray(z, float).reshape(-1)])
        with self._lock:
            out = self._cons(v, self._p(p))
            return float(out[1][0])

    def derivatives(
        self, u: FloatArray, z: FloatArray, lam: FloatArray, p: FloatArray | None = None
    ) -> tuple[float, FloatArray, FloatArray, FloatArray, FloatArray]:
        """(f, grad f, F, J, hess L) at (u, z) with multipliers lam (for tests and diagnostics)."""
        v = np.concatenate([np.asarray(u, float).reshape(-1), np.asarray(z, float).reshape(-1)])
        with self._lock:
            f, g, big_f, jac, hess = self._kkt(v, np.asarray(lam, float), self._p(p))
            return float(f[0]), g.copy(), big_f.copy(), jac.copy(), hess.copy()

    # -- the solver -----------------------------------------------------------------------------

    def solve(
        self,
        u0: FloatArray,
        z0: FloatArray,
        p: FloatArray | None = None,
        settings: MinMaxSettings | None = None,
        *,
        multipliers0: FloatArray | None = None,
        record_history: bool = False,
    ) -> MinMaxResult:
        """Seek a local saddle point from (u0, z0), which must be strictly feasible.

        Args:
            u0, z0: start point.
            p: parameters.
            settings: solver settings (defaults if None).
            multipliers0: optional warm-start multipliers (Fu then Fz rows), positive.
            record_history: keep (||grad L||, max lam F, mu, alpha, max eps) per iteration.

        Never raises on finite inputs of the right shapes: failures are statuses.
        """
        with self._lock:
            return self._solve(u0, z0, self._p(p), settings or MinMaxSettings(), multipliers0, record_history)

    def _solve(
        self,
        u0: FloatArray,
        z0: FloatArray,
        p: FloatArray,
        st: MinMaxSettings,
        lam0: FloatArray | None,
        record: bool,
    ) -> MinMaxResult:
        t_start = time.perf_counter()
        nu, nz = self.n_u, self.n_z
        m = self.n_fu + self.n_fz
        sign = self._sign
        kern = self._kern
        v = np.concatenate([np.asarray(u0, float).reshape(-1), np.asarray(z0, float).reshape(-1)])
        if v.shape != (nu + nz,):
            raise InvalidParameterError(f"u0, z0 must have lengths {nu}, {nz}")
        history: list[tuple[float, float, float, float, float]] = []
        eps_u = 0.0
        eps_z = 0.0
        mu = st.mu_initial
        big_f = self._cons(v, p)[0].copy()
        if m and not np.all(big_f > 0.0):
            return self._result(MinMaxStatus.INFEASIBLE_START, v, np.ones(m), p, 0, math.inf, math.inf,
                                eps_u, eps_z, mu, t_start, history)
        if lam0 is not None and np.shape(lam0) == (m,) and np.all(np.asarray(lam0) > 0.0):
            lam = np.array(lam0, dtype=np.float64)
        else:
            lam = mu / big_f if m else np.zeros(0)
        grad_norm = math.inf
        comp = math.inf
        status = MinMaxStatus.MAX_ITERATIONS
        iteration = 0
        escapes = 0
        escaped_last = False
        curv_run = 0
        while True:
            out = self._kkt(v, lam, p)
            # copies (the evaluator's outputs are overwritten by the next call) in persistent buffers,
            # valid until the next iteration
            g = self._g_buf
            np.copyto(g, out[1])
            big_f = self._f_buf
            np.copyto(big_f, out[2])
            jac = self._jac_buf
            np.copyto(jac, out[3])
            hess = out[4]  # read only (W is formed in its own buffer) before the next kkt evaluation
            s_lam = sign * lam
            grad_l = np.add(g, np.matmul(jac.T, s_lam, out=self._gl_buf), out=self._gl_buf)
            if m and grad_l.size:
                # dscale = lam / F, sd = S dscale, inv_f = 1 / F into their buffers, and the norms
                dscale, inv_f = self._dscale_buf, self._inv_f_buf
                grad_norm, comp, hess_ok = kern.top(lam, big_f, sign, grad_l, self._hess_raw, dscale,
                                                    self._sd_buf, inv_f)
            else:
                grad_norm = float(np.abs(grad_l).max()) if grad_l.size else 0.0
                comp = float((lam * big_f).max()) if m else 0.0
                hess_ok = bool(np.isfinite(hess).all())
                dscale = lam / big_f if m else np.zeros(0)
                inv_f = 1.0 / big_f if m else np.zeros(0)
                np.multiply(sign, dscale, out=self._sd_buf)
            if not (math.isfinite(grad_norm) and math.isfinite(comp) and hess_ok):
                status = MinMaxStatus.NON_FINITE
                break
            # condensed matrix W = hess L - J^T S diag(lam / F) J (without eps)
            w_mat = self._condensed(hess, jac, self._sd_buf) if m else hess
            self._lz_memo = None  # a new W: no factor of its -W_zz yet
            # -W_zz + eps_z I positive definite with eps_z <= tol implies it for tol: the factor that the
            # step needs anyway then answers the max player's inertia test (one Cholesky, not two)
            zz_ok = (bool(self.n_z) and eps_z <= st.eps_tolerance
                     and self._neg_wzz_factor(w_mat, eps_z) is not None)
            if (st.curvature_steps and self.n_z and self.n_fz and not zz_ok
                    and self._zz_wrong(w_mat, st.eps_tolerance)):
                if iteration >= st.max_iterations:
                    status = MinMaxStatus.MAX_ITERATIONS
                    break
                if st.deadline is not None and time.perf_counter() > st.deadline:
                    status = MinMaxStatus.TIME_LIMIT
                    break
                if st.curvature_run_limit and curv_run >= st.curvature_run_limit:
                    status = MinMaxStatus.CURVATURE_STALL
                    break
                step = self._curvature_step_z(v, lam, p, float(out[0][0]), g, big_f, jac, w_mat, mu, st)
                if step is not None:
                    curv_run += 1
                    if record:
                        history.append((grad_norm, comp, mu, -step[2], math.nan))
                    v, lam = step[0], step[1]
                    iteration += 1
                    escapes += 1
                    escaped_last = True
                    continue
            # inertia-controlled factorisation
            factors = None
            timed_out = False
            u_mod = 0.0
            for _ in range(st.max_inertia_tries):
                factors, failed = self._factor(w_mat, eps_u, eps_z)
                if factors is not None:
                    break
                if failed == "u" and st.modify_schur:
                    modified = self._factor_modified_u(w_mat, eps_z)
                    if modified is not None:
                        factors, u_mod = modified
                        break
                if st.deadline is not None and time.perf_counter() > st.deadline:
                    timed_out = True
                    break
                if failed == "z":
                    eps_z = max(eps_z * st.eps_growth, st.eps_initial)
                    if eps_z > st.eps_max:
                        break
                else:
                    eps_u = max(eps_u * st.eps_growth, st.eps_initial)
                    if eps_u > st.eps_max:
                        break
            if factors is None:
                status = MinMaxStatus.TIME_LIMIT if timed_out else MinMaxStatus.INERTIA_FAILURE
                break
            curv_run = 0
            if record:
                history.append((grad_norm, comp, mu, float("nan"), max(eps_u, eps_z, u_mod)))
            if (grad_norm <= st.gradient_tolerance and comp <= st.complementarity_tolerance
                    and max(eps_u, eps_z, u_mod) <= st.eps_tolerance):
                status = MinMaxStatus.CONVERGED
                break
            if iteration >= st.max_iterations:
                status = MinMaxStatus.MAX_ITERATIONS
                break
            if st.deadline is not None and time.perf_counter() > st.deadline:
                status = MinMaxStatus.TIME_LIMIT
                break
            iteration += 1
            if grad_norm <= st.escape_gradient and (eps_z > st.eps_tolerance or eps_u > st.eps_tolerance):
                escaped = self._escape(v, lam, p, w_mat, mu, eps_z > st.eps_tolerance)
                if escaped is not None:
                    v, lam = escaped
                    escapes += 1
                    continue
            # right-hand sides: -grad f - J^T S lam (mu = 0 part) and -J^T S (1/F) (per unit mu)
            rhs = np.empty((nu + nz, 2))
            rhs[:, 0] = -g
            rhs[:, 1] = -(jac.T @ (sign * inv_f)) if m else 0.0
            sol = self._backsolve(factors, w_mat, rhs)
            dv0, dv1 = sol[:, 0], sol[:, 1]
            jdv0 = np.matmul(jac, dv0, out=self._jdv0_buf)
            if m and st.mu_schedule == "predictor":
                # affine-scaling predictor (mu = 0), then sigma = (gap_aff / gap)^3
                dlam_aff = self._dlam_aff_buf
                a_aff = _step_length(*kern.affine(lam, big_f, dscale, jdv0, dlam_aff), 1.0, True, True)
                gap = float(lam @ big_f) / m
                kern.axpy2(a_aff, lam, dlam_aff, self._aff_lam_buf, big_f, jdv0, self._aff_f_buf)
                gap_aff = float(self._aff_lam_buf @ self._aff_f_buf) / m
                sigma = min(1.0, max(0.0, gap_aff / gap)) ** 3 if gap > 0 else 0.0
                mu_new = max(st.mu_min, sigma * gap)
                if st.hold_mu_on_escape and (u_mod > st.eps_tolerance or eps_u > st.eps_tolerance
                                             or eps_z > st.eps_tolerance or escaped_last):
                    # the path is not a local saddle here: do not follow it towards mu = 0
                    mu_new = max(mu_new, mu)
                mu = mu_new
            escaped_last = False
            dv = dv0 + mu * dv1
            if u_mod > st.eps_tolerance and st.min_curvature_length > 0.0 and self._schur_nc is not None:
                # negative curvature of the min player (reduced, z following its linear response
                # dz = -W_zz^-1 W_zu du): the modified Newton step alone vanishes at a stationary
                # point; descend along the eigenvector in the sense of the reduced gradient
                du = self._schur_nc
                w_zu = w_mat[nu:, :nu]
                dz_nc = -np.linalg.solve(w_mat[nu:, nu:], w_zu @ du) if nz else np.zeros(0)
                slope = float(du @ (g[:nu] + jac[:, :nu].T @ (sign * lam)))
                sgn = -1.0 if slope > 0.0 else 1.0
                dv = dv + sgn * st.min_curvature_length * np.concatenate([du, dz_nc])
            jdv = np.matmul(jac, dv, out=self._jdv_buf)
            dlam = kern.dlam(mu, inv_f, lam, dscale, jdv, None, self._dlam_buf) if m else np.zeros(0)
            # F(v + dv) for the final dv when already evaluated (reused by the curved-step rule and
            # the first backtracking trial instead of evaluating it again)
            f_full: FloatArray | None = None
            if m and st.second_order_corrections:
                # second-order correction for curved constraints: with q = F(v + dv) - F - J dv the
                # complementarity row lam (F + J dv + q) + F dlam = mu gives W dv_c = J^T S (lam/F) q
                # (same factors); a nearly active concave constraint then moves along its arc
                # instead of along its tangent.
                for _ in range(st.second_order_corrections):
                    f1 = self._cons(v + dv, p)[0]
                    # q (rows below -0.1 F kept) and S (lam / F) q into their buffers
                    if kern.soc(f1, big_f, jdv, self._sd_buf, self._q_buf, self._sdq_buf) <= 0:
                        f_full = f1.copy()  # not finite, or no correction needed
                        break
                    corr = self._backsolve(factors, w_mat, (jac.T @ self._sdq_buf).reshape(-1, 1))[:, 0]
                    dv = dv + corr
                    jdv = np.matmul(jac, dv, out=self._jdv_buf)
                    dlam = kern.dlam(mu, inv_f, lam, dscale, jdv, self._q_buf, self._dlam_buf)
            if m and st.separate_dual_step:
                r_f, r_lam = kern.ratios(big_f, jdv, lam, dlam)
                alpha = _step_length(r_f, r_lam, st.fraction_to_boundary, True, False)
                alpha_dual = _step_length(r_f, r_lam, st.fraction_to_boundary, False, True)
            else:
                alpha = self._max_step(big_f, jdv, lam, dlam, st.fraction_to_boundary) if m else 1.0
                alpha_dual = -1.0
            if m:
                a_curved, f_full = self._curved_step(v, dv, big_f, jdv, p, st.fraction_to_boundary, f_full)
                alpha = min(alpha, a_curved)
            # backtrack on the true constraints
            ok = False
            for _ in range(st.max_backtracks + 1):
                v_new = v + alpha * dv
                if m == 0:
                    ok = True
                    break
                # v + 1.0 * dv is v + dv exactly, where F is known
                f_new = f_full if alpha == 1.0 and f_full is not None else self._cons(v_new, p)[0]
                if self._kern.positive(f_new):
                    ok = True
                    break
                alpha *= 0.5
            if not ok:
                status = MinMaxStatus.LINE_SEARCH_FAILURE
                break
            v = v_new
            if m:
                # max(lam + a dlam, 1e-300) into the multiplier buffer that lam is not
                lam_out = self._lam_bufs[1] if lam is self._lam_bufs[0] else self._lam_bufs[0]
                lam = kern.lam_update(alpha if alpha_dual < 0.0 else alpha_dual, lam, dlam, lam_out)
            else:
                lam = lam + (alpha if alpha_dual < 0.0 else alpha_dual) * dlam
                if st.multiplier_safeguard > 1.0:
                    f_now = self._cons(v, p)[0]
                    kap = st.multiplier_safeguard
                    lam = np.clip(lam, mu / (kap * f_now), kap * mu / f_now)
            if record:
                history[-1] = (history[-1][0], history[-1][1], mu, alpha, history[-1][4])
            if st.mu_schedule == "monotone" and m:
                if alpha > 0.5 and grad_norm <= max(10.0 * mu, st.gradient_tolerance):
                    mu = max(st.mu_min, min(0.2 * mu, mu**1.5))
                elif alpha < 0.1:
                    mu = min(st.mu_initial, 1.1 * mu)
                    lam = mu / self._cons(v, p)[0]
            # shrink the regularisation after a successful factorisation
            eps_u = eps_u * st.eps_shrink if eps_u > st.eps_initial else 0.0
            eps_z = eps_z * st.eps_shrink if eps_z > st.eps_initial else 0.0
        return self._result(status, v, lam, p, iteration, grad_norm, comp, eps_u, eps_z, mu, t_start, history)

    def _zz_wrong(self, w_mat: FloatArray, tol: float) -> bool:
        """True if W_zz + tol I is not negative definite (the max player's inertia is wrong)."""
        nu = self.n_u
        a = self._zz_buf
        np.negative(w_mat[nu:, nu:], out=a)
        a.flat[:: self.n_z + 1] += tol
        return _chol_inplace(a) is None

    def _curvature_step_z(
        self, v: FloatArray, lam: FloatArray, p: FloatArray, f_v: float, g: FloatArray, big_f: FloatArray,
        jac: FloatArray, w_mat: FloatArray, mu: float, st: MinMaxSettings,
    ) -> tuple[FloatArray, FloatArray, float] | None:
        """One max-player step (u fixed) of a modified Newton method with negative curvature.

        The merit is the max player's barrier function phi(z) = f + mu sum log Fz. With W_zz =
        Q diag(ev) Q^T (barrier terms included), the direction is the Newton direction of a negative
        definite modification of W_zz (an ascent direction of phi): W_zz - s I with s a multiple of the
        top eigenvalue ("shift", Levenberg-Marquardt / More-Sorensen style: only the top eigenpair is
        computed), or Q diag(-max(|ev|, floor)) Q^T (wrong-signed eigenvalues flipped, Gill-Murray
        style, "flip"; also the fallback). A second candidate is the top eigenvector q itself (positive
        curvature: phi grows along it in both senses to second order), in the sense of phi's slope
        along q, with the fraction-to-boundary length of the linearised constraints capped at
        ``curvature_step_max``. Each candidate's length is halved until the true constraints are
        strictly positive and phi has increased; the candidate with the larger phi wins. The moved
        player's multipliers are then updated (``escape_multipliers``).

        Only one sense of q is tried, also when the slope along q is nearly zero: on evasive-6
        (lambda_d = 55, 16 seeds) the opposite sense was tried in 68 % of the curvature steps, won
        1 % of them and cost most of its 9 trials each time; without it the step costs 12 % less
        CPU per iteration over the whole solve, at the same iterations per step.

        Returns (v, lam, alpha) or None if no trial point increased phi.
        """
        nu = self.n_u
        rows = slice(self.n_fu, None)
        fz = big_f[rows]
        jz = jac[rows, nu:]
        gphi = g[nu:] + jz.T @ (mu / fz)
        newton_dir: FloatArray | None = None
        if st.curvature_modification == "shift":
            wzz = w_mat[nu:, nu:]
            a = self._zz_buf
            np.copyto(a, wzz)
            w_top, z_top, _, _, info = lapack.dsyevr(a, compute_v=1, range="I", il=self.n_z, iu=self.n_z,
                                                     lower=1, overwrite_a=1)
            if info == 0:
                ev_top = float(w_top[0])
                qt = np.ascontiguousarray(z_top[:, 0])
                # floor as in "flip" (the infinity norm bounds the largest |eigenvalue|; row sums of a
                # C-ordered copy, summed in the same order whatever W's layout)
                scale = 1.0 + float(np.abs(np.ascontiguousarray(wzz)).sum(axis=1).max())
                shift = st.curvature_shift_factor * max(ev_top, 1e-6 * scale)
                np.negative(wzz, out=a)
                a.flat[:: self.n_z + 1] += shift
                lc = _chol_inplace(a)
                if lc is not None:
                    newton_dir = _trsolve(lc, _trsolve(lc, gphi), trans=1)
                    gq = float(qt @ gphi)
        if newton_dir is None:
            ev, q = np.linalg.eigh(w_mat[nu:, nu:])
            # modified Newton: eigenvalues of the wrong sign flipped and all magnitudes floored at the
            # largest wrong one (so that nearly singular directions do not swamp the step)
            floor = max(float(ev[-1]), 1e-6 * (1.0 + float(np.max(np.abs(ev)))))
            mag = np.maximum(np.abs(ev), floor)
            qg = q.T @ gphi
            newton_dir = q @ (qg / mag)
            qt = q[:, -1]
            gq = float(qg[-1])
        tau = st.fraction_to_boundary

        fz_c = np.ascontiguousarray(fz)

        def boundary(d: FloatArray) -> float:
            return self._kern.ratios(fz_c, jz @ d, fz_c, None)[0]

        def merit_of(ff: FloatArray, fval: float) -> float | None:
            # strictly feasible and finite: min > 0 fails on nan too, max < inf catches inf
            if not self._kern.positive(ff):
                return None
            return fval + mu * float(np.log(ff[rows]).sum())

        def merit(vv: FloatArray) -> tuple[float, FloatArray] | None:
            out = self._cons(vv, p)
            val = merit_of(out[0], float(out[1][0]))
            # the evaluator's buffer is overwritten by the next call: callers copy what they keep
            return None if val is None else (val, out[0])

        # phi at v from F(v) and f(v) of this iteration's KKT evaluation (v is strictly feasible)
        base = f_v + mu * float(np.log(fz).sum())
        # candidates (direction, first length): the modified Newton direction (its full step), and
        # the negative-curvature direction scaled to the linearised boundary (phi grows along it
        # until the barrier stops it); the best trial point wins
        nc_dir = qt if gq >= 0.0 else -qt
        t_nc = boundary(nc_dir)
        nc_len = min(tau * t_nc, st.curvature_step_max) if math.isfinite(t_nc) else st.curvature_step_max
        a_newton = boundary(newton_dir)
        candidates = [(newton_dir, min(1.0, tau * a_newton) if math.isfinite(a_newton) else 1.0),
                      (nc_dir, nc_len)]
        best: tuple[float, FloatArray, FloatArray, float] | None = None
        for d, alpha in candidates:
            full = np.zeros_like(v)
            full[nu:] = alpha * d
            # F and f at the full trial point: for the curved-step rule and, when that rule does not
            # shorten the step, for the first trial below (the same point, not evaluated twice)
            out_full = self._cons(v + full, p)
            f_full = out_full[0].copy()
            fval_full = float(out_full[1][0])
            shrink = self._curved_step(v, full, big_f, jac @ full, p, tau, f_full)[0]
            alpha *= shrink
            for k in range(min(st.max_backtracks, st.curvature_backtracks) + 1):
                trial = v.copy()
                trial[nu:] += alpha * d
                if k == 0 and shrink == 1.0:
                    m_full = merit_of(f_full, fval_full)
                    val = None if m_full is None else (m_full, f_full)
                else:
                    val = merit(trial)
                if val is not None and val[0] > base:
                    if best is None or val[0] > best[0]:
                        best = (val[0], trial, val[1].copy(), alpha)
                    break
                alpha *= 0.5
        if best is None:
            return None
        _, v_new, f_new, alpha = best
        # multipliers of the moved player: see MinMaxSettings.escape_multipliers
        lam_new = lam.copy()
        f_old = fz
        f_nz = f_new[rows]
        if st.escape_multipliers == "product":
            lam_new[rows] = lam[rows] * (f_old / f_nz)
        elif st.escape_multipliers == "barrier":
            lam_new[rows] = mu / f_nz
        elif st.escape_multipliers == "bounded":
            lam_new[rows] = np.minimum(lam[rows] * (f_old / f_nz), np.maximum(lam[rows], mu / f_nz))
        return v_new, lam_new, alpha

    def _escape(
        self, v: FloatArray, lam: FloatArray, p: FloatArray, w_mat: FloatArray, mu: float, max_player: bool
    ) -> tuple[FloatArray, FloatArray] | None:
        """Leave a stationary point that is not a local saddle along a direction of wrong curvature.

        For the max player: the top eigenvector of W_zz (barrier terms included) has positive
        curvature, so f + mu sum log Fz increases along it in both senses; for the min player the
        bottom eigenvector of the Schur complement (z following its linear response). The sense and
        length (1, 1/2, 1/4, 1/8 in the variables' units) are chosen by evaluating the barrier merit
        of the moving player at strictly feasible trial points. Returns None if no trial improves it.
        """
        nu = self.n_u
        dv = np.zeros_like(v)
        if max_player:
            ev, vecs = np.linalg.eigh(w_mat[nu:, nu:])
            if ev[-1] <= 0.0:
                return None
            dv[nu:] = vecs[:, -1]
            sense = 1.0
        else:
            wzz = w_mat[nu:, nu:]
            wzu = w_mat[nu:, :nu]
            try:
                resp = -np.linalg.solve(wzz, wzu) if self.n_z else np.zeros((0, nu))
            except np.linalg.LinAlgError:
                return None
            schur = w_mat[:nu, :nu] + w_mat[:nu, nu:] @ resp
            ev, vecs = np.linalg.eigh(0.5 * (schur + schur.T))
            if ev[0] >= 0.0:
                return None
            du = vecs[:, 0]
            dv[:nu] = du
            dv[nu:] = resp @ du
            sense = -1.0
        rows = slice(self.n_fu, None) if max_player else slice(0, self.n_fu)

        def merit(vv: FloatArray) -> float | None:
            out = self._cons(vv, p)
            ff = out[0]
            if not (ff > 0.0).all():
                return None
            return sense * float(out[1][0]) + mu * float(np.log(ff[rows]).sum())

        base = merit(v)
        if base is None:
            return None
        best: tuple[float, FloatArray] | None = None
        for length in (1.0, 0.5, 0.25, 0.125):
            for sgn in (1.0, -1.0):
                trial = v + sgn * length * dv
                val = merit(trial)
                if val is not None and val > base and (best is None or val > best[0]):
                    best = (val, trial)
            if best is not None:
                break
        if best is None:
            return None
        v_new = best[1]
        f_new = self._cons(v_new, p)[0].copy()
        # multipliers consistent with the current barrier parameter at the new point
        lam_new = np.maximum(lam, mu / f_new) if lam.size else lam
        return v_new, lam_new

    def _result(
        self, status: MinMaxStatus, v: FloatArray, lam: FloatArray, p: FloatArray, iterations: int,
        grad_norm: float, comp: float, eps_u: float, eps_z: float, mu: float, t_start: float,
        history: list[tuple[float, float, float, float, float]],
    ) -> MinMaxResult:
        try:
            fval = float(self._cons(v, p)[1][0])
        except RuntimeError:
            fval = float("nan")
        return MinMaxResult(
            status=status,
            u=v[: self.n_u].copy(),
            z=v[self.n_u:].copy(),
            lambda_u=lam[: self.n_fu].copy(),
            lambda_z=lam[self.n_fu:].copy(),
            objective=fval,
            iterations=iterations,
            gradient_norm=grad_norm,
            complementarity=comp,
            eps_u=eps_u,
            eps_z=eps_z,
            mu=mu,
            solve_time_s=time.perf_counter() - t_start,
            history=history,
        )

    def _neg_wzz_factor(self, w_mat: FloatArray, eps_z: float) -> FloatArray | None:
        """Cholesky factor of -W_zz + eps_z I in a preallocated buffer, or None if not positive definite.

        The last answer is memoised per eps_z (``_solve`` clears it whenever W changes), so the inertia
        test, the factorisation and its retries with another eps_u share one Cholesky."""
        memo = self._lz_memo
        if memo is not None and memo[0] == eps_z:
            return memo[1]
        a = self._lz_buf
        nu = self.n_u
        np.negative(w_mat[nu:, nu:], out=a)
        if eps_z:
            a.flat[:: self.n_z + 1] += eps_z
        lz = _chol_inplace(a)
        self._lz_memo = (eps_z, lz)
        return lz

    def _factor(
        self, w_mat: FloatArray, eps_u: float, eps_z: float
    ) -> tuple[tuple[FloatArray | None, FloatArray | None, FloatArray | None], None] | tuple[None, str]:
        """Cholesky of -W_zz + eps_z I and of the Schur complement; (None, 'z'|'u') names the failure."""
        nu = self.n_u
        lz = None
        x = None
        if self.n_z:
            lz = self._neg_wzz_factor(w_mat, eps_z)
            if lz is None:
                return None, "z"
        if nu:
            schur = self._ls_buf
            np.copyto(schur, w_mat[:nu, :nu])
            if eps_u:
                schur.flat[:: nu + 1] += eps_u
            if self.n_z:
                assert lz is not None
                x = _trsolve(lz, w_mat[nu:, :nu])
                schur += x.T @ x
            ls = _chol_inplace(schur)
            if ls is None:
                return None, "u"
            return (lz, x, ls), None
        return (lz, None, None), None

    def _factor_modified_u(
        self, w_mat: FloatArray, eps_z: float
    ) -> tuple[tuple[FloatArray | None, FloatArray | None, FloatArray | None], float] | None:
        """Factors with the Schur complement's eigenvalues made positive (flipped, floored at the most
        negative one's magnitude): a modified Newton step for the min player instead of an eps_u shift.

        Returns (factors, size of the modification) or None if W_zz + eps_z I is not negative definite.
        """
        nu = self.n_u
        lz = None
        x = None
        schur = w_mat[:nu, :nu].copy()
        if self.n_z:
            lz = self._neg_wzz_factor(w_mat, eps_z)
            if lz is None:
                return None
            x = _trsolve(lz, w_mat[nu:, :nu])
            schur += x.T @ x
        ev, q = np.linalg.eigh(0.5 * (schur + schur.T))
        if ev[0] > 0.0:
            mag = ev
            shift = 0.0
        else:
            floor = max(-float(ev[0]), 1e-8 * (1.0 + float(np.max(np.abs(ev)))))
            mag = np.maximum(np.abs(ev), floor)
            shift = 2.0 * floor
        ls = _chol((q * mag) @ q.T)
        if ls is None:
            return None
        self._schur_nc = q[:, 0].copy() if shift > 0.0 else None
        return (lz, x, ls), shift

    def _backsolve(
        self,
        factors: tuple[FloatArray | None, FloatArray | None, FloatArray | None],
        w_mat: FloatArray,
        rhs: FloatArray,
    ) -> FloatArray:
        """Solve W dv = rhs with the factors of :meth:`_factor` (block elimination of z)."""
        nu = self.n_u
        lz, x, ls = factors
        r_u = rhs[:nu]
        r_z = rhs[nu:]
        out = np.empty_like(rhs)
        if self.n_z and lz is not None:
            t = _trsolve(lz, r_z)
            if nu and ls is not None and x is not None:
                ru2 = r_u + x.T @ t
                du = _trsolve(ls, _trsolve(ls, ru2), trans=1)
                out[:nu] = du
                out[nu:] = -_trsolve(lz, t - x @ du, trans=1)
            else:
                out[nu:] = -_trsolve(lz, t, trans=1)
        elif ls is not None:
            out[:nu] = _trsolve(ls, _trsolve(ls, r_u), trans=1)
        return out

    def _curved_step(self, v: FloatArray, dv: FloatArray, big_f: FloatArray, jdv: FloatArray,
                     p: FloatArray, tau: float, f1: FloatArray | None = None) -> tuple[float, FloatArray]:
        """Fraction-to-boundary length for curved constraints: tau times the smallest positive root of
        F + alpha J dv - alpha^2 b, with b = F + J dv - F(v + dv) from one evaluation at the full step
        (``f1`` = F(v + dv) if the caller has it already).

        Exact for quadratic constraints (the speed bound of the MPC/MHE is one); for others a good
        first guess that the true-constraint backtracking then checks. A nearly active curved
        constraint otherwise cuts the linearised step by many halvings (the step follows the tangent).

        Returns (length, F(v + dv)) (the latter a copy, for reuse by the caller).
        """
        if f1 is None:
            f1 = self._cons(v + dv, p)[0].copy()
        t_min = self._kern.curved(big_f, jdv, f1)
        if t_min < 0.0:  # F(v + dv) not finite, or no curved row
            return 1.0, f1
        return min(1.0, tau * t_min), f1

    def _max_step(self, big_f: FloatArray, jdv: FloatArray | None, lam: FloatArray, dlam: FloatArray | None,
                  tau: float) -> float:
        """tau times the largest alpha in (0, 1/tau] keeping F + alpha J dv >= 0 and lam + alpha dlam >= 0
        (``jdv`` / ``dlam`` None: that part is not limited)."""
        r_f, r_lam = self._kern.ratios(big_f, jdv, lam, dlam)
        return _step_length(r_f, r_lam, tau, jdv is not None, dlam is not None)
