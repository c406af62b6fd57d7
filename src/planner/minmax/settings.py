"""What a solve is asked to do and how it ended: status, settings and result of a min-max solve."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from planner.errors import InvalidParameterError

__all__ = ["MinMaxResult", "MinMaxSettings", "MinMaxStatus"]

FloatArray = NDArray[np.float64]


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
    #: ``acceptance="first_order"`` only: the KKT residuals are within tolerance (first-order
    #: stationary) but the inertia test fails there, so the point is not verified as a local min-max.
    STATIONARY = "stationary"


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
        acceptance: when a solve ends. "verified" (default): only at a verified local min-max point
            (gradient, complementarity and both eps within tolerance: CONVERGED). "first_order": also
            at the first iterate whose gradient and complementarity are within tolerance whatever the
            curvature there (the test the paper's "% converge" can be read as): CONVERGED if the
            inertia test passes at that point with eps = ``eps_tolerance``, else STATIONARY.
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
    acceptance: Literal["verified", "first_order"] = "verified"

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
        if self.acceptance not in ("verified", "first_order"):
            raise InvalidParameterError(f"unknown acceptance {self.acceptance!r}")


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
        first_order: the last iterate is first-order stationary: gradient and complementarity
            within the settings' tolerances, whatever the curvature there. ``converged`` (status
            CONVERGED) is the stricter test: a verified local min-max point (no inertia correction).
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
    first_order: bool = False

    @property
    def converged(self) -> bool:
        """A verified local min-max point (the strict test; see ``first_order`` for the other)."""
        return self.status is MinMaxStatus.CONVERGED
