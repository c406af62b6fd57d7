"""The min-max problem built once from CasADi expressions, and its interior-point solve (see the
package docstring, :mod:`planner.minmax`, for the method)."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from planner.errors import InvalidParameterError, SolverBuildError
from planner.minmax.build_cache import compile_casadi_functions
from planner.minmax.evaluator import Evaluator
from planner.minmax.kernels import Kernels
from planner.minmax.linalg import Factors, SaddleFactoriser, chol_inplace, trsolve
from planner.minmax.settings import MinMaxResult, MinMaxSettings, MinMaxStatus

__all__ = [
    "CURVATURE_BACKTRACKS",
    "CURVATURE_SHIFT_FACTOR",
    "CURVATURE_STEP_MAX",
    "EPS_GROWTH",
    "EPS_INITIAL",
    "FRACTION_TO_BOUNDARY",
    "MAX_BACKTRACKS",
    "MAX_INERTIA_TRIES",
    "MU_MIN",
    "CompileMode",
    "MinMaxProblem",
]

FloatArray = NDArray[np.float64]
CompileMode = Literal["auto", "c", "none"]

# The method's fixed constants (docs/SOLVER.md, "Tuning measurements behind the solver's defaults",
# has the measurements behind the curvature-step ones).

#: floor of the barrier parameter
MU_MIN = 1e-10
#: smallest non-zero eps tried when a factorisation fails
EPS_INITIAL = 1e-9
#: factor applied to an eps after a failed factorisation
EPS_GROWTH = 10.0
#: factorisation attempts per iteration (then INERTIA_FAILURE)
MAX_INERTIA_TRIES = 30
#: tau of the fraction-to-boundary rule (primal and dual lengths)
FRACTION_TO_BOUNDARY = 0.99
#: halvings of the step to restore strict feasibility (then LINE_SEARCH_FAILURE)
MAX_BACKTRACKS = 40
#: longest negative-curvature trial of a curvature step (the variables' units; the
#: fraction-to-boundary length is used when shorter)
CURVATURE_STEP_MAX = 2.0
#: halvings of each curvature-step trial (a trial shorter than 1/256 of its first length is not worth
#: the merit evaluations)
CURVATURE_BACKTRACKS = 8
#: s / ev_top of the "shift" curvature modification (> 1)
CURVATURE_SHIFT_FACTOR = 1.5


@dataclass(slots=True)
class _Iterate:
    """The state of one solve between iterations."""

    v: FloatArray
    lam: FloatArray
    mu: float
    record: bool
    eps_u: float = 0.0
    eps_z: float = 0.0
    iteration: int = 0
    #: consecutive max-player curvature steps
    curv_run: int = 0
    grad_norm: float = math.inf
    comp: float = math.inf
    history: list[tuple[float, float, float, float, float]] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class _Linearisation:
    """The problem at the current iterate (arrays in the problem's buffers, valid for one iteration)."""

    f_value: float
    g: FloatArray
    big_f: FloatArray
    jac: FloatArray
    #: lam / F and 1 / F
    dscale: FloatArray
    inv_f: FloatArray
    #: hess L - J^T S diag(lam / F) J, without eps
    w_mat: FloatArray


def _step_length(r_f: float, r_lam: float, tau: float, use_f: bool, use_lam: bool) -> float:
    """tau times the largest alpha in (0, 1/tau] within the boundary ratios used: ``r_f`` of the
    linearised constraints F + alpha J dv >= 0, ``r_lam`` of the multipliers lam + alpha dlam >= 0."""
    alpha = 1.0 / tau
    if use_f:
        alpha = min(alpha, r_f)
    if use_lam:
        alpha = min(alpha, r_lam)
    return min(1.0, tau * alpha)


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
        self._kern = Kernels(max(m, self.n_u + self.n_z))
        self._init_structure(jac_rows, jac_cols, m)
        self.compiled = False
        if compile in ("c", "auto"):
            out = compile_casadi_functions([kkt, cons], name)
            if out is not None:
                kkt, cons = out
                self.compiled = True
            elif compile == "c":
                raise SolverBuildError("C compilation of the min-max functions failed")
        elif compile != "none":
            raise InvalidParameterError(f"unknown compile mode {compile!r}")
        self._kkt = Evaluator(kkt)
        self._cons = Evaluator(cons)
        # the evaluators' persistent outputs: the Hessian (its finiteness test) and F(v)
        self._hess_raw = self._kkt.outputs[4]
        self._kern.register(self._sign, self._hess_raw, self._cons.outputs[0])
        # casadi functions keep per-call work memory; calls from several threads must not overlap
        self._lock = threading.Lock()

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
        self._saddle = SaddleFactoriser(self.n_u, self.n_z)
        self._zz_buf = np.zeros((self.n_z, self.n_z), order="F")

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
        """The iteration: linearise; stop if first-order acceptance holds; a max-player curvature step
        when W_zz has the wrong inertia; otherwise the inertia-controlled factorisation, the
        convergence test and a Newton step (direction, step length, backtracking, update)."""
        t_start = time.perf_counter()
        it = self._start(u0, z0, p, st, lam0, record)
        if it is None:
            m = self.n_fu + self.n_fz
            v = np.concatenate([np.asarray(u0, float).reshape(-1), np.asarray(z0, float).reshape(-1)])
            return self._result(MinMaxStatus.INFEASIBLE_START, v, np.ones(m), p, 0, math.inf, math.inf,
                                0.0, 0.0, st.mu_initial, t_start, [])
        while True:
            lin = self._linearise(it, p)
            if lin is None:
                status = MinMaxStatus.NON_FINITE
                break
            if (st.acceptance == "first_order" and it.grad_norm <= st.gradient_tolerance
                    and it.comp <= st.complementarity_tolerance):
                # first-order stationary: stop here, and say whether the inertia holds without more
                # regularisation than the strict test allows (then it is also a verified local min-max)
                tol = st.eps_tolerance
                verified = self._saddle.factor(lin.w_mat, tol, tol)[0] is not None
                status = MinMaxStatus.CONVERGED if verified else MinMaxStatus.STATIONARY
                break
            if self._max_player_inertia_wrong(lin, it, st):
                stop = self._out_of_budget(it, st)
                if stop is None and st.curvature_run_limit and it.curv_run >= st.curvature_run_limit:
                    stop = MinMaxStatus.CURVATURE_STALL
                if stop is not None:
                    status = stop
                    break
                if self._take_curvature_step(lin, it, p, st):
                    continue
            factored = self._factor_with_inertia_control(lin.w_mat, it, st)
            if isinstance(factored, MinMaxStatus):
                status = factored
                break
            factors, u_mod = factored
            it.curv_run = 0
            if record:
                it.history.append((it.grad_norm, it.comp, it.mu, math.nan, max(it.eps_u, it.eps_z, u_mod)))
            if (it.grad_norm <= st.gradient_tolerance and it.comp <= st.complementarity_tolerance
                    and max(it.eps_u, it.eps_z, u_mod) <= st.eps_tolerance):
                status = MinMaxStatus.CONVERGED
                break
            stop = self._out_of_budget(it, st)
            if stop is not None:
                status = stop
                break
            it.iteration += 1
            if not self._newton_step(lin, factors, it, p, st):
                status = MinMaxStatus.LINE_SEARCH_FAILURE
                break
        return self._result(status, it.v, it.lam, p, it.iteration, it.grad_norm, it.comp, it.eps_u, it.eps_z,
                            it.mu, t_start, it.history,
                            first_order=(it.grad_norm <= st.gradient_tolerance
                                         and it.comp <= st.complementarity_tolerance))

    # -- the steps of an iteration --------------------------------------------------------------

    def _start(self, u0: FloatArray, z0: FloatArray, p: FloatArray, st: MinMaxSettings,
               lam0: FloatArray | None, record: bool) -> _Iterate | None:
        """The first iterate: (u0, z0) with the warm-start multipliers if they are usable, else
        lam = mu0 / F; None if (u0, z0) is not strictly feasible."""
        nu, nz = self.n_u, self.n_z
        m = self.n_fu + self.n_fz
        v = np.concatenate([np.asarray(u0, float).reshape(-1), np.asarray(z0, float).reshape(-1)])
        if v.shape != (nu + nz,):
            raise InvalidParameterError(f"u0, z0 must have lengths {nu}, {nz}")
        mu = st.mu_initial
        big_f = self._cons(v, p)[0].copy()
        if m and not np.all(big_f > 0.0):
            return None
        if lam0 is not None and np.shape(lam0) == (m,) and np.all(np.asarray(lam0) > 0.0):
            lam = np.array(lam0, dtype=np.float64)
        else:
            lam = mu / big_f if m else np.zeros(0)
        return _Iterate(v=v, lam=lam, mu=mu, record=record)

    def _linearise(self, it: _Iterate, p: FloatArray) -> _Linearisation | None:
        """Evaluate f, grad f, F, J and hess L at the iterate, the norms of the convergence test (into
        ``it``), lam / F, 1 / F and the condensed matrix W (without eps); None if anything is not
        finite."""
        m = self.n_fu + self.n_fz
        sign = self._sign
        lam = it.lam
        out = self._kkt(it.v, lam, p)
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
            it.grad_norm, it.comp, hess_ok = self._kern.top(lam, big_f, sign, grad_l, self._hess_raw, dscale,
                                                            self._sd_buf, inv_f)
        else:
            it.grad_norm = float(np.abs(grad_l).max()) if grad_l.size else 0.0
            it.comp = float((lam * big_f).max()) if m else 0.0
            hess_ok = bool(np.isfinite(hess).all())
            dscale = lam / big_f if m else np.zeros(0)
            inv_f = 1.0 / big_f if m else np.zeros(0)
            np.multiply(sign, dscale, out=self._sd_buf)
        if not (math.isfinite(it.grad_norm) and math.isfinite(it.comp) and hess_ok):
            return None
        w_mat = self._condensed(hess, jac, self._sd_buf) if m else hess
        self._saddle.new_matrix()  # a new W: no factor of its -W_zz yet
        return _Linearisation(f_value=float(out[0][0]), g=g, big_f=big_f, jac=jac, dscale=dscale, inv_f=inv_f,
                              w_mat=w_mat)

    def _past_deadline(self, st: MinMaxSettings) -> bool:
        """The solve's one deadline test (``MinMaxSettings.deadline``, on time.perf_counter())."""
        return st.deadline is not None and time.perf_counter() > st.deadline

    def _out_of_budget(self, it: _Iterate, st: MinMaxSettings) -> MinMaxStatus | None:
        """MAX_ITERATIONS or TIME_LIMIT if no further iteration may start, else None."""
        if it.iteration >= st.max_iterations:
            return MinMaxStatus.MAX_ITERATIONS
        if self._past_deadline(st):
            return MinMaxStatus.TIME_LIMIT
        return None

    def _max_player_inertia_wrong(self, lin: _Linearisation, it: _Iterate, st: MinMaxSettings) -> bool:
        """True if a max-player curvature step is due: curvature steps are on and W_zz + eps_tolerance I
        is not negative definite."""
        # -W_zz + eps_z I positive definite with eps_z <= tol implies it for tol: the factor that the
        # step needs anyway then answers the max player's inertia test (one Cholesky, not two)
        zz_ok = (bool(self.n_z) and it.eps_z <= st.eps_tolerance
                 and self._saddle.neg_wzz_factor(lin.w_mat, it.eps_z) is not None)
        return bool(st.curvature_steps and self.n_z and self.n_fz and not zz_ok
                    and self._saddle.zz_wrong(lin.w_mat, st.eps_tolerance))

    def _take_curvature_step(self, lin: _Linearisation, it: _Iterate, p: FloatArray,
                             st: MinMaxSettings) -> bool:
        """Move the max player by :meth:`_curvature_step_z`; False if no trial point improved its merit
        (the iteration then goes on with the regularised joint step)."""
        step = self._curvature_step_z(it.v, it.lam, p, lin.f_value, lin.g, lin.big_f, lin.jac, lin.w_mat,
                                      it.mu, st)
        if step is None:
            return False
        it.curv_run += 1
        if it.record:
            it.history.append((it.grad_norm, it.comp, it.mu, -step[2], math.nan))
        it.v, it.lam = step[0], step[1]
        it.iteration += 1
        return True

    def _factor_with_inertia_control(
        self, w_mat: FloatArray, it: _Iterate, st: MinMaxSettings
    ) -> tuple[Factors, float] | MinMaxStatus:
        """Factors of W with the saddle inertia: a failed Cholesky of -W_zz grows eps_z, a failed one
        of the Schur complement is replaced by the modified (eigenvalue-flipped) factor, else grows
        eps_u. Returns (factors, size of the Schur modification), or INERTIA_FAILURE (eps cap, number
        of tries) or TIME_LIMIT."""
        for _ in range(MAX_INERTIA_TRIES):
            factors, failed = self._saddle.factor(w_mat, it.eps_u, it.eps_z)
            if factors is not None:
                return factors, 0.0
            if failed == "u":
                modified = self._saddle.factor_modified_u(w_mat, it.eps_z)
                if modified is not None:
                    return modified
            if self._past_deadline(st):
                return MinMaxStatus.TIME_LIMIT
            if failed == "z":
                it.eps_z = max(it.eps_z * EPS_GROWTH, EPS_INITIAL)
                if it.eps_z > st.eps_max:
                    break
            else:
                it.eps_u = max(it.eps_u * EPS_GROWTH, EPS_INITIAL)
                if it.eps_u > st.eps_max:
                    break
        return MinMaxStatus.INERTIA_FAILURE

    def _newton_step(self, lin: _Linearisation, factors: Factors, it: _Iterate, p: FloatArray,
                     st: MinMaxSettings) -> bool:
        """One primal-dual step: the direction (:meth:`_direction`), its length to the boundary (linear
        ratios, curved constraints), halvings until F > 0, then the multipliers, the barrier parameter
        (monotone rule) and the regularisations. False if no length kept F > 0."""
        m = self.n_fu + self.n_fz
        dv, jdv, dlam, f_full = self._direction(lin, factors, it, p, st)
        v, lam, big_f = it.v, it.lam, lin.big_f
        if m:
            r_f, r_lam = self._kern.ratios(big_f, jdv, lam, dlam)
            alpha = _step_length(r_f, r_lam, FRACTION_TO_BOUNDARY, True, False)
            # the multipliers take their own fraction-to-boundary length
            alpha_dual = _step_length(r_f, r_lam, FRACTION_TO_BOUNDARY, False, True)
            a_curved, f_full = self._curved_step(v, dv, big_f, jdv, p, FRACTION_TO_BOUNDARY, f_full)
            alpha = min(alpha, a_curved)
        else:
            alpha = 1.0
            alpha_dual = -1.0
        # backtrack on the true constraints
        ok = False
        for _ in range(MAX_BACKTRACKS + 1):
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
            return False
        it.v = v_new
        if m:
            # max(lam + a dlam, 1e-300) into the multiplier buffer that lam is not
            lam_out = self._lam_bufs[1] if lam is self._lam_bufs[0] else self._lam_bufs[0]
            it.lam = self._kern.lam_update(alpha if alpha_dual < 0.0 else alpha_dual, lam, dlam, lam_out)
        else:
            it.lam = lam + (alpha if alpha_dual < 0.0 else alpha_dual) * dlam
        if it.record:
            h = it.history[-1]
            it.history[-1] = (h[0], h[1], it.mu, alpha, h[4])
        if st.mu_schedule == "monotone" and m:
            if alpha > 0.5 and it.grad_norm <= max(10.0 * it.mu, st.gradient_tolerance):
                it.mu = max(MU_MIN, min(0.2 * it.mu, it.mu**1.5))
            elif alpha < 0.1:
                it.mu = min(st.mu_initial, 1.1 * it.mu)
                it.lam = it.mu / self._cons(it.v, p)[0]
        # shrink the regularisation after a successful factorisation
        it.eps_u = it.eps_u * st.eps_shrink if it.eps_u > EPS_INITIAL else 0.0
        it.eps_z = it.eps_z * st.eps_shrink if it.eps_z > EPS_INITIAL else 0.0
        return True

    def _direction(self, lin: _Linearisation, factors: Factors, it: _Iterate, p: FloatArray,
                   st: MinMaxSettings) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray | None]:
        """The Newton direction (dv, J dv, dlam) of the condensed system, with the predictor's barrier
        parameter (into ``it.mu``) and one second-order correction for curved constraints; also
        F(v + dv) when it was evaluated for the final dv (else None)."""
        nu, nz = self.n_u, self.n_z
        m = self.n_fu + self.n_fz
        kern = self._kern
        lam, big_f, jac = it.lam, lin.big_f, lin.jac
        # right-hand sides: -grad f - J^T S lam (mu = 0 part) and -J^T S (1/F) (per unit mu)
        rhs = np.empty((nu + nz, 2))
        rhs[:, 0] = -lin.g
        rhs[:, 1] = -(jac.T @ (self._sign * lin.inv_f)) if m else 0.0
        sol = self._saddle.backsolve(factors, rhs)
        dv0, dv1 = sol[:, 0], sol[:, 1]
        jdv0 = np.matmul(jac, dv0, out=self._jdv0_buf)
        if m and st.mu_schedule == "predictor":
            # affine-scaling predictor (mu = 0), then sigma = (gap_aff / gap)^3
            dlam_aff = self._dlam_aff_buf
            a_aff = _step_length(*kern.affine(lam, big_f, lin.dscale, jdv0, dlam_aff), 1.0, True, True)
            gap = float(lam @ big_f) / m
            kern.axpy2(a_aff, lam, dlam_aff, self._aff_lam_buf, big_f, jdv0, self._aff_f_buf)
            gap_aff = float(self._aff_lam_buf @ self._aff_f_buf) / m
            sigma = min(1.0, max(0.0, gap_aff / gap)) ** 3 if gap > 0 else 0.0
            it.mu = max(MU_MIN, sigma * gap)
        mu = it.mu
        dv = dv0 + mu * dv1
        jdv = np.matmul(jac, dv, out=self._jdv_buf)
        if not m:
            return dv, jdv, np.zeros(0), None
        dlam = kern.dlam(mu, lin.inv_f, lam, lin.dscale, jdv, None, self._dlam_buf)
        # second-order correction for curved constraints: with q = F(v + dv) - F - J dv the
        # complementarity row lam (F + J dv + q) + F dlam = mu gives W dv_c = J^T S (lam/F) q (same
        # factors); a nearly active concave constraint then moves along its arc instead of along its
        # tangent. F(v + dv) is kept for the final dv when no correction was needed (reused by the
        # curved-step rule and the first backtracking trial instead of evaluating it again).
        f1 = self._cons(it.v + dv, p)[0]
        # q (rows below -0.1 F kept) and S (lam / F) q into their buffers
        if kern.soc(f1, big_f, jdv, self._sd_buf, self._q_buf, self._sdq_buf) <= 0:
            return dv, jdv, dlam, f1.copy()  # not finite, or no correction needed
        corr = self._saddle.backsolve(factors, (jac.T @ self._sdq_buf).reshape(-1, 1))[:, 0]
        dv = dv + corr
        jdv = np.matmul(jac, dv, out=self._jdv_buf)
        dlam = kern.dlam(mu, lin.inv_f, lam, lin.dscale, jdv, self._q_buf, self._dlam_buf)
        return dv, jdv, dlam, None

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
        :data:`CURVATURE_STEP_MAX`. Each candidate's length is halved (at most
        :data:`CURVATURE_BACKTRACKS` times) until the true constraints are strictly positive and phi
        has increased; the candidate with the larger phi wins. The moved player's multipliers keep
        their products lam F.

        Only one sense of q is tried, also when the slope along q is nearly zero (the opposite sense
        rarely wins and costs most of its trials; docs/SOLVER.md, "Tuning of the solver").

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
                shift = CURVATURE_SHIFT_FACTOR * max(ev_top, 1e-6 * scale)
                np.negative(wzz, out=a)
                a.flat[:: self.n_z + 1] += shift
                lc = chol_inplace(a)
                if lc is not None:
                    newton_dir = trsolve(lc, trsolve(lc, gphi), trans=1)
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
        tau = FRACTION_TO_BOUNDARY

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
        nc_len = min(tau * t_nc, CURVATURE_STEP_MAX) if math.isfinite(t_nc) else CURVATURE_STEP_MAX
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
            for k in range(min(MAX_BACKTRACKS, CURVATURE_BACKTRACKS) + 1):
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
        # the moved player's multipliers keep their products lam F (its complementarity)
        lam_new = lam.copy()
        lam_new[rows] = lam[rows] * (fz / f_new[rows])
        return v_new, lam_new, alpha

    def _result(
        self, status: MinMaxStatus, v: FloatArray, lam: FloatArray, p: FloatArray, iterations: int,
        grad_norm: float, comp: float, eps_u: float, eps_z: float, mu: float, t_start: float,
        history: list[tuple[float, float, float, float, float]], first_order: bool = False,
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
            first_order=first_order,
        )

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
