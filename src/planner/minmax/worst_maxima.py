"""The worst of the max player's local maxima: min_u max_i phi_i(u), solved and certified.

When the max player's problem max_z f(u, z) s.t. Fz(u, z) >= 0 is not concave it can have several
local maxima z_i(u) that compete (at Table 1's lambda_d = 10 in the MPC/MHE of eq. 11 the target's
maxima lie on the boundary of D, on either side of an interior saddle). A smooth local saddle of f
then often does not exist, and the saddle-point iteration of :class:`MinMaxProblem` ends at points
that are stationary for both players but not a local maximum of the max player. This module treats
the maxima explicitly:

    min_{u: Fu(u) >= 0}  Phi(u) = max_i phi_i(u),   phi_i(u) = f(u, z_i(u)),

with each z_i(u) a verified local maximiser (an interior-point ascent in z alone, u fixed; the same
barrier-augmented second-order test as the saddle solver: -W_zz positive definite). Each branch is
smooth where its maximiser is strict, with gradient (envelope theorem) grad_u L(u, z_i, lam_i) and
Hessian the Schur complement S_i = W_uu - W_uz W_zz^-1 W_zu. The outer problem, in epigraph form
min t s.t. phi_i(u) <= t, is solved by SQP: a QP in (du, t) with the linearised branches,
the linearised Fu and a trust box, the Hessian sum_i mu_i S_i (mu_i the branches' multipliers,
eigenvalues flipped and floored), and a backtracking line search on Phi with every branch
re-maximised at the trial point (warm-started along its sensitivity dz_i/du). The set of maxima
is searched from the caller's starts at the first u and again at the solution; new maxima found
there restart the outer iteration.

A result is *certified* (:attr:`WorstMaximaResult.certified`) when, at the returned u,

1. every maximum z_i in the set is a verified local maximiser of the max player (KKT residuals of
   the max player's problem within tolerance, -W_zz positive definite),
2. u is first-order stationary for min_u max_i phi_i over Fu >= 0: multipliers mu_i >= 0 with
   sum mu_i = 1 and lam_u >= 0 exist with ||sum_i mu_i grad phi_i - J_u^T lam_u||_inf <= the gradient
   tolerance and mu_i (Phi - phi_i), lam_u Fu <= the complementarity tolerance,
3. the second-order sufficient condition of the epigraph problem holds: sum_i mu_i S_i is positive
   definite on the null space of the strongly active constraints (the active Fu rows and the
   differences of the strongly active branches' gradients),
4. searching again from every start at u found no maximum above Phi.

What it does not certify: that the maxima found include the global maximum over the max player's
set (that needs an exhaustive search), nor that u is a global minimiser.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from planner.errors import InvalidParameterError
from planner.minmax.problem import CompileMode, MinMaxProblem
from planner.minmax.settings import MinMaxSettings, MinMaxStatus

__all__ = ["LocalMaximum", "WorstMaximaResult", "WorstMaximaSettings", "WorstMaximaSolver"]

FloatArray = NDArray[np.float64]

#: fraction-to-boundary factor of the QP's interior-point method
_TAU = 0.995
#: Armijo constant of the min player's line search
_ARMIJO = 1e-4
#: eigenvalue floor (relative to the largest magnitude) of the min player's flipped QP Hessian
_HESSIAN_FLOOR = 1e-6


@dataclass(frozen=True, slots=True)
class WorstMaximaSettings:
    """Settings of :meth:`WorstMaximaSolver.solve`.

    Attributes:
        gradient_tolerance, complementarity_tolerance: the KKT tolerances of both levels (as in
            MinMaxSettings).
        max_outer_iterations: SQP iterations of the min player.
        max_inner_iterations: ascent iterations of one local maximisation.
        mu_initial: barrier parameter of a maximisation from one of the caller's starts.
        mu_follow: barrier parameter of a branch's re-maximisation at a trial u (warm multipliers).
        max_follow_iterations: iteration cap of that re-maximisation.
        predict_follow: start it from the sensitivity prediction z_i + dz_i/du du when that is
            strictly feasible (else, and if that fails, from z_i).
        follow_curvature_steps: that re-maximisation may take the max player's curvature steps (off:
            a start outside the branch's region of concavity fails at once instead of wandering).
        max_maxima: the set keeps at most this many maxima (the highest).
        distinct_tolerance: two maxima whose z differ by less than this (inf norm) are one.
        trust_radius, trust_radius_initial: the largest and the initial bound on |du| per component
            (doubled after a full step, cut after a rejected one: a branch's linearisation holds only
            over a short distance where the max player's active set changes).
        research_at_solution: search again from every start at the solution (condition 4).
        mirror_starts: the first this many starts are also mirrored through (see ``_search``).
        deadline: absolute time.perf_counter() after which the solve stops (uncertified).
    """

    gradient_tolerance: float = 1e-4
    complementarity_tolerance: float = 1e-5
    max_outer_iterations: int = 20
    max_inner_iterations: int = 60
    mu_initial: float = 1e-2
    mu_follow: float = 1e-3
    max_follow_iterations: int = 20
    predict_follow: bool = True
    follow_curvature_steps: bool = True
    max_maxima: int = 4
    distinct_tolerance: float = 1e-3
    trust_radius: float = 0.5
    trust_radius_initial: float = 0.05
    research_at_solution: bool = True
    mirror_starts: int = 0
    deadline: float | None = None

    def __post_init__(self) -> None:
        for name in ("gradient_tolerance", "complementarity_tolerance", "mu_initial", "mu_follow",
                     "distinct_tolerance", "trust_radius", "trust_radius_initial"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InvalidParameterError(f"{name} must be finite and > 0, got {v!r}")
        if min(self.max_outer_iterations, self.max_inner_iterations, self.max_follow_iterations,
               self.max_maxima) < 1 or self.mirror_starts < 0:
            raise InvalidParameterError("iteration counts and max_maxima must be >= 1")


@dataclass(slots=True)
class LocalMaximum:
    """One local maximiser z_i of the max player at a fixed u, and its branch phi_i at u.

    Attributes:
        z, lam: the maximiser and the multipliers of Fz.
        mu: the barrier parameter it was found with.
        value: phi_i(u) = f(u, z_i).
        gradient: grad phi_i(u) (envelope: grad_u of the Lagrangian).
        hessian: the Schur complement S_i (the branch's Hessian in u).
        sensitivity: dz_i/du (n_z, n_u).
        verified: KKT residuals within tolerance and -W_zz positive definite.
        iterations: ascent iterations spent.
    """

    z: FloatArray
    lam: FloatArray
    mu: float
    value: float
    gradient: FloatArray
    hessian: FloatArray
    sensitivity: FloatArray
    verified: bool
    iterations: int


@dataclass(slots=True)
class WorstMaximaResult:
    """Outcome of :meth:`WorstMaximaSolver.solve`.

    Attributes:
        certified: conditions 1-4 of the module docstring hold at ``u``.
        first_order: conditions 1 and 2 hold (stationary for the worst of the maxima found).
        u: the min player's point.
        maxima: the verified maxima at ``u``, highest first.
        weights: mu_i of each maximum (same order).
        value: Phi(u) = the highest maximum's value.
        gradient_norm, complementarity: the outer KKT residuals at ``u``.
        outer_iterations, inner_iterations: SQP iterations and ascent iterations in all.
        reason: why the solve ended.
    """

    certified: bool
    first_order: bool
    u: FloatArray
    maxima: list[LocalMaximum]
    weights: FloatArray
    value: float
    gradient_norm: float
    complementarity: float
    outer_iterations: int
    inner_iterations: int
    reason: str
    history: list[tuple[float, int, float]] = field(default_factory=list)

    @property
    def worst(self) -> LocalMaximum | None:
        """The maximum with the highest value (the worst case of the min player)."""
        return self.maxima[0] if self.maxima else None


def _weighted(weights: FloatArray, arrays: list[FloatArray]) -> FloatArray:
    """sum_i weights_i arrays_i."""
    out = np.zeros_like(arrays[0])
    for w, x in zip(weights, arrays, strict=True):
        out += w * x
    return out


def _chol(a: FloatArray) -> FloatArray | None:
    try:
        return np.asarray(np.linalg.cholesky(a), dtype=np.float64)
    except np.linalg.LinAlgError:
        return None


def _solve_chol(c: FloatArray, b: FloatArray) -> FloatArray:
    return np.linalg.solve(c.T, np.linalg.solve(c, b))


def _qp_direction(mat: FloatArray, a: FloatArray, rd: FloatArray, rp: FloatArray, s: FloatArray,
                  y: FloatArray, rc: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The QP's Newton direction for Q dx + A'dy = -rd, A dx + ds = -rp, S dy + Y ds = -rc
    (``mat`` = Q + A' diag(y/s) A)."""
    rhs = -rd + a.T @ ((rc - y * rp) / s)
    try:
        dx = np.asarray(np.linalg.solve(mat, rhs), dtype=np.float64)
    except np.linalg.LinAlgError:
        dx = np.asarray(np.linalg.lstsq(mat, rhs, rcond=None)[0], dtype=np.float64)
    ds = -rp - a @ dx
    dy = (-rc - y * ds) / s
    return dx, ds, dy


def _max_step(v: FloatArray, dv: FloatArray) -> float:
    neg = dv < 0.0
    return min(1.0, float(np.min(-v[neg] / dv[neg]))) if np.any(neg) else 1.0


def solve_qp(q: FloatArray, c: FloatArray, a: FloatArray, b: FloatArray,
             iterations: int = 60, tol: float = 1e-10) -> tuple[FloatArray, FloatArray]:
    """min 0.5 x'Qx + c'x s.t. A x <= b (Q positive semidefinite, Q + A' D A positive definite for
    D > 0), by a dense primal-dual interior-point method (Mehrotra predictor-corrector). Returns
    (x, y) with y >= 0 the multipliers of the rows of A."""
    n, m = q.shape[0], a.shape[0]
    x = np.zeros(n)
    s = np.maximum(b - a @ x, 1.0)
    y = np.ones(m)
    for _ in range(iterations):
        rd = q @ x + c + a.T @ y
        rp = a @ x + s - b
        gap = float(s @ y) / m
        if max(float(np.max(np.abs(rd))), float(np.max(np.abs(rp)))) <= tol and gap <= tol:
            break
        dd = y / s
        mat = q + (a.T * dd) @ a + 1e-13 * np.eye(n)
        dx, ds, dy = _qp_direction(mat, a, rd, rp, s, y, s * y)
        a_aff = min(_max_step(s, ds), _max_step(y, dy))
        gap_aff = float((s + a_aff * ds) @ (y + a_aff * dy)) / m
        sigma = (gap_aff / max(gap, 1e-300)) ** 3
        dx, ds, dy = _qp_direction(mat, a, rd, rp, s, y, s * y + ds * dy - sigma * gap)
        alpha = min(1.0, _TAU * min(_max_step(s, ds), _max_step(y, dy)))
        x = x + alpha * dx
        s = np.maximum(s + alpha * ds, 1e-16)
        y = np.maximum(y + alpha * dy, 1e-16)
    return x, y


class WorstMaximaSolver:
    """min_u max_i phi_i(u) over the max player's local maxima found (module docstring).

    ``problem`` is the min-max problem (its derivatives give each branch's gradient and Hessian),
    ``max_player`` the same objective and Fz as a problem in z alone with (u, p) as its parameters
    (its interior-point solve is the local maximisation); :meth:`build` makes both."""

    def __init__(self, problem: MinMaxProblem, max_player: MinMaxProblem) -> None:
        if (max_player.n_u != 0 or max_player.n_z != problem.n_z
                or max_player.n_p != problem.n_u + problem.n_p):
            raise InvalidParameterError("max_player must be the max player's problem alone, with (u, p) as "
                                        "parameters")
        self.problem = problem
        self.max_player = max_player
        self.n_u, self.n_z = problem.n_u, problem.n_z
        self._rz = slice(problem.n_fu, problem.n_fu + problem.n_fz)
        self._ru = slice(0, problem.n_fu)
        self.inner_iterations = 0

    # -- the max player ---------------------------------------------------------------------------

    @classmethod
    def build(cls, u: ca.SX, z: ca.SX, objective: ca.SX, min_constraints: ca.SX | None = None,
              max_constraints: ca.SX | None = None, parameters: ca.SX | None = None, *,
              compile: CompileMode = "auto", name: str = "minmax", problem: MinMaxProblem | None = None
              ) -> WorstMaximaSolver:
        """The solver for min_u max_z ``objective`` (arguments as MinMaxProblem's); ``problem`` is the
        MinMaxProblem of the same expressions if one exists already (else it is built)."""
        full = problem or MinMaxProblem(u, z, objective, min_constraints, max_constraints, parameters,
                                        compile=compile, name=name)
        p = parameters if parameters is not None else ca.SX.sym("p_unused", 0)
        max_player = MinMaxProblem(ca.SX.sym("none", 0), z, objective, None, max_constraints,
                                   ca.vertcat(u, p), compile=compile, name=f"{name}_max_player")
        return cls(full, max_player)

    def _settings(self, st: WorstMaximaSettings, mu0: float, follow: bool) -> MinMaxSettings:
        return MinMaxSettings(max_iterations=st.max_follow_iterations if follow else st.max_inner_iterations,
                              gradient_tolerance=st.gradient_tolerance,
                              complementarity_tolerance=st.complementarity_tolerance, mu_initial=mu0,
                              deadline=st.deadline, curvature_steps=st.follow_curvature_steps or not follow)

    def maximise(self, u: FloatArray, z0: FloatArray, p: FloatArray | None, settings: WorstMaximaSettings,
                 lam0: FloatArray | None = None, mu0: float | None = None) -> LocalMaximum | None:
        """A local maximiser of f(u, .) s.t. Fz >= 0 from z0 (strictly feasible), u fixed: the
        interior-point method of MinMaxProblem on the max player's problem alone (its curvature steps
        move off saddles of the max player; CONVERGED there is the verified test: -W_zz positive
        definite), then the branch's value, gradient, Hessian and sensitivity from the full problem's
        derivatives at the maximiser. None if the start is infeasible or the result not finite."""
        u = np.asarray(u, float).reshape(-1)
        pz = np.concatenate([u, np.zeros(0) if p is None else np.asarray(p, float).reshape(-1)])
        res = self.max_player.solve(np.zeros(0), z0, pz,
                                    self._settings(settings, mu0 or settings.mu_initial, lam0 is not None),
                                    multipliers0=lam0)
        self.inner_iterations += res.iterations
        if res.status is MinMaxStatus.INFEASIBLE_START or not np.all(np.isfinite(res.z)):
            return None
        z, lam = res.z, res.lambda_z
        n_u = self.n_u
        full = np.zeros(self.problem.n_fu + self.problem.n_fz)
        full[self._rz] = lam
        f, g, big_f, jac, hess = self.problem.derivatives(u, z, full, p)
        fz = big_f[self._rz]
        jz = jac[self._rz, n_u:]
        ju = jac[self._rz, :n_u]
        sd = lam / fz
        w_zz = hess[n_u:, n_u:] - (jz.T * sd) @ jz
        w_uz = hess[:n_u, n_u:] - (ju.T * sd) @ jz
        w_uu = hess[:n_u, :n_u] - (ju.T * sd) @ ju
        chol = _chol(-w_zz)
        if chol is not None:
            sens = _solve_chol(chol, w_uz.T)  # dz/du = (-W_zz)^-1 W_zu
            hessian = w_uu + w_uz @ sens
        else:
            sens = np.zeros((self.n_z, n_u))
            hessian = w_uu
        verified = res.converged and chol is not None
        return LocalMaximum(z=z.copy(), lam=lam.copy(), mu=res.mu, value=float(f),
                            gradient=g[:n_u] + ju.T @ lam, hessian=hessian, sensitivity=sens,
                            verified=verified, iterations=res.iterations)

    def _search(self, u: FloatArray, starts: list[FloatArray], p: FloatArray | None,
                st: WorstMaximaSettings) -> list[LocalMaximum]:
        """The verified maxima found from each start; for the first ``mirror_starts`` starts also from
        the mirror image z0 - t (z_i - z0) of the start z0 through it (t = 1, 1/2, 1/4: the first strictly
        feasible), where the ascent moved away from z0: a start at a saddle of the max player has a
        competing maximum on its other side."""
        found = []
        for i, z0 in enumerate(starts):
            m = self.maximise(u, z0, p, st)
            if m is not None and m.verified:
                found.append(m)
            if i >= st.mirror_starts or m is None or float(np.max(np.abs(m.z - z0))) <= st.distinct_tolerance:
                continue
            for t in (1.0, 0.5, 0.25):
                zm = z0 - t * (m.z - z0)
                if np.all(self.problem.constraints(u, zm, p)[self._rz] > 0.0):
                    mm = self.maximise(u, zm, p, st)
                    if mm is not None and mm.verified:
                        found.append(mm)
                    break
        return found

    def _merge(self, maxima: list[LocalMaximum], st: WorstMaximaSettings) -> list[LocalMaximum]:
        out: list[LocalMaximum] = []
        for m in sorted(maxima, key=lambda m: -m.value):
            if all(float(np.max(np.abs(m.z - o.z))) > st.distinct_tolerance for o in out):
                out.append(m)
        return out[: st.max_maxima]

    def _follow(self, u: FloatArray, du: FloatArray, maxima: list[LocalMaximum], p: FloatArray | None,
                st: WorstMaximaSettings) -> list[LocalMaximum] | None:
        """Every branch re-maximised at u + du, warm-started along its sensitivity (from its z when
        that prediction is not strictly feasible) with its multipliers and at most
        ``max_follow_iterations``; None if one of them is not found again (a trial that loses a branch
        is rejected: dropping a maximum would lower Phi artificially)."""
        out = []
        ut = u + du
        for m in maxima:
            res = None
            zp = m.z + m.sensitivity @ du
            if st.predict_follow and np.all(self.problem.constraints(ut, zp, p)[self._rz] > 0.0):
                res = self.maximise(ut, zp, p, st, lam0=m.lam, mu0=st.mu_follow)
            if res is None or not res.verified:
                res = self.maximise(ut, m.z, p, st, lam0=m.lam, mu0=st.mu_follow)
            if res is None or not res.verified:
                return None
            out.append(res)
        return self._merge(out, st)

    # -- the min player ---------------------------------------------------------------------------

    def _fu(self, u: FloatArray, p: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        if self.problem.n_fu == 0:
            return np.zeros(0), np.zeros((0, self.n_u))
        zdummy = np.zeros(self.n_z)
        lam = np.zeros(self.problem.n_fu + self.problem.n_fz)
        _, _, big_f, jac, _ = self.problem.derivatives(u, zdummy, lam, p)
        return big_f[self._ru], jac[self._ru, : self.n_u]

    def _qp(self, maxima: list[LocalMaximum], weights: FloatArray, fu: FloatArray, ju: FloatArray,
            radius: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The SQP subproblem in (du, t - Phi): (du, branch multipliers, Fu multipliers)."""
        n = self.n_u
        top = maxima[0].value
        b_mat = _weighted(weights, [m.hessian for m in maxima])
        b_mat = 0.5 * (b_mat + b_mat.T)
        ev, vec = np.linalg.eigh(b_mat)
        floor = _HESSIAN_FLOOR * max(1.0, float(np.max(np.abs(ev))))
        b_mat = (vec * np.maximum(np.abs(ev), floor)) @ vec.T
        q = np.zeros((n + 1, n + 1))
        q[:n, :n] = b_mat
        c = np.zeros(n + 1)
        c[n] = 1.0
        rows = [np.append(m.gradient, -1.0) for m in maxima]
        rhs = [top - m.value for m in maxima]
        for i in range(fu.size):
            rows.append(np.append(-ju[i], 0.0))
            rhs.append(float(fu[i]))
        eye = np.eye(n, n + 1)
        a = np.vstack([np.array(rows), eye, -eye])
        b = np.concatenate([np.array(rhs), np.full(2 * n, radius)])
        x, y = solve_qp(q, c, a, b)
        k = len(maxima)
        return x[:n], y[:k], y[k: k + fu.size]

    def _stationarity(self, maxima: list[LocalMaximum], mu_b: FloatArray, lam_u: FloatArray, fu: FloatArray,
                      ju: FloatArray) -> tuple[float, float, FloatArray, FloatArray]:
        """Outer KKT residuals at u with the QP's multipliers (normalised to sum 1)."""
        mu_b = np.maximum(mu_b, 0.0)
        total = float(mu_b.sum())
        mu_b = mu_b / total if total > 0 else np.full(len(maxima), 1.0 / len(maxima))
        lam_u = np.maximum(lam_u, 0.0)
        grad = _weighted(mu_b, [m.gradient for m in maxima]) - ju.T @ lam_u
        top = maxima[0].value
        comp = max([w * (top - m.value) for w, m in zip(mu_b, maxima, strict=True)]
                   + ([float(np.max(lam_u * fu))] if fu.size else []))
        return float(np.max(np.abs(grad))), float(comp), mu_b, lam_u

    def _second_order(self, maxima: list[LocalMaximum], mu_b: FloatArray, lam_u: FloatArray,
                      ju: FloatArray) -> bool:
        """sum mu_i S_i positive definite on the null space of the strongly active constraints."""
        strong = 1e-6
        b_mat = _weighted(mu_b, [m.hessian for m in maxima])
        act = [i for i, w in enumerate(mu_b) if w > strong]
        rows = [ju[i] for i in np.flatnonzero(lam_u > strong)]
        rows += [maxima[i].gradient - maxima[act[0]].gradient for i in act[1:]]
        if rows:
            c = np.array(rows)
            _, sv, vt = np.linalg.svd(c)
            rank = int(np.sum(sv > 1e-10 * max(1.0, float(sv[0]))))
            basis = vt[rank:].T
        else:
            basis = np.eye(self.n_u)
        if basis.shape[1] == 0:
            return True
        red = basis.T @ (0.5 * (b_mat + b_mat.T)) @ basis
        return bool(np.min(np.linalg.eigvalsh(red)) > 0.0)

    def solve(self, u0: FloatArray, z_starts: list[FloatArray], p: FloatArray | None = None,
              settings: WorstMaximaSettings | None = None) -> WorstMaximaResult:
        """min_u max_i phi_i(u) from u0 (strictly feasible for Fu) with the maxima searched from
        ``z_starts`` (each strictly feasible for Fz; infeasible ones are skipped)."""
        st = settings or WorstMaximaSettings()
        self.inner_iterations = 0
        u = np.asarray(u0, float).reshape(-1).copy()
        maxima = self._merge(self._search(u, z_starts, p, st), st)
        radius = st.trust_radius_initial
        history: list[tuple[float, int, float]] = []
        outer = 0
        reason = "max_outer_iterations"
        weights = np.full(len(maxima), 1.0 / max(len(maxima), 1))
        gnorm, comp, first_order, second_order = math.inf, math.inf, False, False
        researched = False
        while maxima:
            fu, ju = self._fu(u, p)
            if len(weights) != len(maxima):
                weights = np.full(len(maxima), 1.0 / len(maxima))
            du, mu_b, lam_u = self._qp(maxima, weights, fu, ju, radius)
            gnorm, comp, weights, lam_u = self._stationarity(maxima, mu_b, lam_u, fu, ju)
            history.append((maxima[0].value, len(maxima), gnorm))
            first_order = gnorm <= st.gradient_tolerance and comp <= st.complementarity_tolerance
            if first_order:
                second_order = self._second_order(maxima, weights, lam_u, ju)
                if not st.research_at_solution or researched:
                    reason = "stationary"
                    break
                # condition 4: search again from every start at u
                researched = True
                new = self._search(u, z_starts, p, st)
                merged = self._merge(maxima + new, st)
                higher = merged[0].value > maxima[0].value + st.complementarity_tolerance
                if not higher and len(merged) == len(maxima):
                    reason = "stationary"
                    break
                maxima, researched = merged, False
                continue
            if outer >= st.max_outer_iterations:
                break
            if st.deadline is not None and time.perf_counter() > st.deadline:
                reason = "deadline"
                break
            outer += 1
            top = maxima[0].value
            pred = max([m.value + float(m.gradient @ du) for m in maxima]) - top
            alpha = 1.0
            accepted = False
            for _ in range(8):
                ut = u + alpha * du
                fut, _ = self._fu(ut, p)
                if fut.size == 0 or np.all(fut > 0.0):
                    trial = self._follow(u, alpha * du, maxima, p, st)
                    if trial is not None and trial[0].value <= top + _ARMIJO * alpha * min(pred, 0.0):
                        u, maxima, accepted = ut, trial, True
                        break
                alpha *= 0.5
            if not accepted:
                radius *= 0.25 * alpha
                if radius < 1e-10:
                    reason = "line_search_failure"
                    break
            else:
                if alpha == 1.0:
                    radius = min(2.0 * radius, st.trust_radius)
                if len(weights) != len(maxima):
                    weights = np.full(len(maxima), 1.0 / len(maxima))
                researched = False
        if not maxima:
            return WorstMaximaResult(False, False, u, [], np.zeros(0), math.nan, math.inf, math.inf, outer,
                                     self.inner_iterations, "no_verified_maximum", history)
        certified = bool(first_order and second_order and reason == "stationary")
        return WorstMaximaResult(certified, bool(first_order), u, maxima, weights, maxima[0].value, gnorm,
                                 comp, outer, self.inner_iterations, reason, history)
