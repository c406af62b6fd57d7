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
    """Settings of one solve (defaults follow docs/SOLVER.md; the method's fixed constants are in
    :mod:`planner.minmax.problem`).

    Attributes:
        max_iterations: Newton iterations.
        gradient_tolerance: exit bound on ||grad_v L||_inf.
        complementarity_tolerance: exit bound on max_i lam_i F_i.
        eps_tolerance: both regularisations must be at most this at exit (inertia holds unregularised).
        mu_initial: barrier parameter at the start (lam0 = mu0 / F(v0) unless multipliers are given).
        mu_schedule: "predictor" (Mehrotra-style sigma = (gap_aff / gap)^3) or "monotone" (the smaller
            of 0.2 mu and mu^1.5 after a long step close to the path).
        eps_max: cap of each eps; a failure at the cap ends the solve with INERTIA_FAILURE.
        eps_shrink: factor applied to each eps after a successful factorisation.
        curvature_steps: when W_zz (barrier terms included) is not negative definite within
            ``eps_tolerance``, take a max-player step (u fixed) of a modified Newton method on the
            barrier merit f + mu sum log Fz instead of the eps-shifted joint step (see
            ``MinMaxProblem._curvature_step_z``).
        curvature_modification: how a curvature step makes W_zz negative definite. "shift" (default):
            -W_zz + s I with s a multiple of max(top eigenvalue, floor), which needs only W_zz's top
            eigenpair (LAPACK dsyevr) and one Cholesky factor; the top direction keeps curvature
            -(s - ev_top), the others are damped. "flip": the full eigendecomposition with
            wrong-signed eigenvalues flipped and floored (also the fallback of "shift"). docs/SOLVER.md
            compares them.
        curvature_run_limit: end the solve with CURVATURE_STALL when the max player's inertia is still
            wrong after this many consecutive curvature steps (0 = off; for warm starts that landed
            in a region without a local max of the max player, where further steps rarely recover).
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
    mu_schedule: Literal["predictor", "monotone"] = "predictor"
    eps_max: float = 1e2
    eps_shrink: float = 0.25
    curvature_steps: bool = True
    curvature_modification: Literal["shift", "flip"] = "shift"
    curvature_run_limit: int = 0
    deadline: float | None = None
    acceptance: Literal["verified", "first_order"] = "verified"

    def __post_init__(self) -> None:
        if self.max_iterations < 1:
            raise InvalidParameterError("max_iterations must be positive")
        for name in ("gradient_tolerance", "complementarity_tolerance", "eps_tolerance", "mu_initial",
                     "eps_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InvalidParameterError(f"{name} must be finite and > 0, got {v!r}")
        if not 0.0 < self.eps_shrink < 1.0:
            raise InvalidParameterError("need 0 < eps_shrink < 1")
        if self.curvature_run_limit < 0:
            raise InvalidParameterError("curvature_run_limit must be >= 0")
        if self.curvature_modification not in ("shift", "flip"):
            raise InvalidParameterError("curvature_modification must be 'shift' or 'flip'")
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
