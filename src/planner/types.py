"""What goes into a planner each step and what comes out: the contract between planner and gcs.

Frames and units (the paper's convention, eq. 2-8): positions East-North [m] in the run's local
frame; heading psi [rad] from East, counter-clockwise positive; roll phi [rad] positive for a
counter-clockwise (left) turn. The stacked state is x = (xi_1, ..., xi_N, eta) with
xi_j = (east_m, north_m, psi_rad, phi_rad) and eta = (east_m, north_m, v_east_mps, v_north_mps).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from planner.errors import InvalidMeasurementError

__all__ = ["Measurement", "PlanResult", "PlanStatus", "Planner"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Measurement:
    """The output y_k of eq. (8) at step k, plus the input applied over the last sample period.

    Attributes:
        uav_states: (N, 4) measured (east_m, north_m, psi_rad, phi_rad) of each aircraft, y_a of eq. (5).
        target_position_m: (2,) fused target position y_g of eq. (7), East-North [m].
        applied_roll_input_rad: (N,) roll setpoint u_{k-1} that was in force over [k-1, k]. When the
            aircraft flew under their own autopilot (warm-up, no setpoints), pass the measured roll.
        target_covariance_m2: optional (2, 2) covariance of y_g (the fused P of eq. 7); planners may
            use it to weight the target measurement, the paper's formulation ignores it.
    """

    uav_states: FloatArray
    target_position_m: FloatArray
    applied_roll_input_rad: FloatArray
    target_covariance_m2: FloatArray | None = None

    def __post_init__(self) -> None:
        uav = np.asarray(self.uav_states, dtype=np.float64)
        if uav.ndim != 2 or uav.shape[1] != 4 or uav.shape[0] < 1:
            raise InvalidMeasurementError(f"uav_states must have shape (N, 4), got {uav.shape}")
        target = np.asarray(self.target_position_m, dtype=np.float64)
        if target.shape != (2,):
            raise InvalidMeasurementError(f"target_position_m must have shape (2,), got {target.shape}")
        applied = np.asarray(self.applied_roll_input_rad, dtype=np.float64)
        if applied.shape != (uav.shape[0],):
            raise InvalidMeasurementError(
                f"applied_roll_input_rad must have shape ({uav.shape[0]},), got {applied.shape}"
            )
        arrays = [uav, target, applied]
        if self.target_covariance_m2 is not None:
            cov = np.asarray(self.target_covariance_m2, dtype=np.float64)
            if cov.shape != (2, 2):
                raise InvalidMeasurementError(f"target_covariance_m2 must have shape (2, 2), got {cov.shape}")
            object.__setattr__(self, "target_covariance_m2", cov)
            arrays.append(cov)
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise InvalidMeasurementError("measurement contains non-finite values")
        object.__setattr__(self, "uav_states", uav)
        object.__setattr__(self, "target_position_m", target)
        object.__setattr__(self, "applied_roll_input_rad", applied)

    @property
    def n_aircraft(self) -> int:
        return int(self.uav_states.shape[0])

    def output_vector(self) -> FloatArray:
        """y = (y_a^(1), ..., y_a^(N), y_g) as one vector of length 4 N + 2 (eq. 8)."""
        return np.concatenate([self.uav_states.reshape(-1), self.target_position_m])


class PlanStatus(enum.Enum):
    """How a planner step ended."""

    #: the optimisation converged (on the first or a later attempt).
    CONVERGED = "converged"
    #: no attempt converged within the iterations/attempts/time budget; the commands are the previous
    #: plan's next input u*_{k|k-1} (the paper's rule).
    FALLBACK = "fallback"
    #: fewer than L + 1 measurements so far: no estimate, no commands yet.
    WARMING_UP = "warming_up"
    #: no attempt converged and no previous plan exists: the commands hold the measured roll.
    FAILED = "failed"
    #: ``SolverOptions.first_order_policy = "apply"`` only: an attempt reached a first-order stationary
    #: point (KKT residuals within tolerance) that is not verified as a local min-max, and it is applied.
    STATIONARY = "stationary"


@dataclass(frozen=True, slots=True)
class PlanResult:
    """The outcome of one planner step at time k (paper convention, see module docstring).

    Attributes:
        status: see PlanStatus.
        roll_commands_rad: (N,) roll setpoints u_k to apply now; None while warming up.
        planned_roll_commands_rad: (K, N) the whole planned sequence u*_{k:k+K-1|k}.
        state_estimate: (4N+4,) current state estimate x_hat_{k|k}.
        wind_estimate_mps: (2,) wind estimate w_hat, East-North [m/s].
        worst_case_target_accel_mps2: (2,) worst-case target input d*_{k|k}.
        estimated_past_states: (L+1, 4N+4) x_hat_{k-L:k|k}.
        predicted_states: (K+1, 4N+4) x_hat_{k:k+K|k} under the plan and the worst case.
        cost: value of J_k at the solution (eq. 10); nan when not solved.
        iterations: Newton iterations summed over the attempts of this step.
        attempts: attempts made this step (0 while warming up).
        first_attempt_converged: the warm-started first attempt converged.
        solve_time_s: wall-clock time spent in this step [s].
        first_order_stationary: an attempt of this step ended at a first-order stationary point (KKT
            residuals within tolerance, whatever the curvature there).
        verified_minmax: an attempt of this step ended at a verified local min-max point (gradient
            <= tolerance, complementarity <= tolerance, no inertia correction left); implies
            ``first_order_stationary``; equals ``status is CONVERGED`` for the min-max planner in its
            default (single-saddle) mode.
        worst_case_source: where ``worst_case_target_accel_mps2`` comes from: ``"solve"`` (this step's
            converged or applied stationary solve), ``"previous_plan"`` (a FALLBACK step: the previous
            solution's d*_{k|k-1}, never an unconverged attempt's) or ``""`` (none).
        certified: ``SolverOptions.inner_maxima = "multi"`` only: the commands minimise the worst of
            the target's verified local maxima found, certified as in planner.minmax.worst_maxima
            (status CONVERGED; ``verified_minmax`` stays reserved for the single-saddle test).
        n_maxima: ``inner_maxima = "multi"`` only: the number of the target's local maxima kept.
    """

    status: PlanStatus
    roll_commands_rad: FloatArray | None
    planned_roll_commands_rad: FloatArray | None = None
    state_estimate: FloatArray | None = None
    wind_estimate_mps: FloatArray | None = None
    worst_case_target_accel_mps2: FloatArray | None = None
    estimated_past_states: FloatArray | None = None
    predicted_states: FloatArray | None = None
    cost: float = float("nan")
    iterations: int = 0
    attempts: int = 0
    first_attempt_converged: bool = False
    solve_time_s: float = 0.0
    first_order_stationary: bool = False
    verified_minmax: bool = False
    worst_case_source: str = ""
    certified: bool = False
    n_maxima: int = 0

    @property
    def converged(self) -> bool:
        return self.status is PlanStatus.CONVERGED

    @property
    def solved(self) -> bool:
        """The commands come from this step's own solve (CONVERGED, or STATIONARY applied by policy)."""
        return self.status in (PlanStatus.CONVERGED, PlanStatus.STATIONARY)


class Planner(Protocol):
    """A receding-horizon planner stepped once per sample period T_s."""

    def step(self, measurement: Measurement) -> PlanResult:
        """Consume y_k (and u_{k-1}) and return the commands u_k to apply over [k, k+1]."""
        ...

    def reset(self) -> None:
        """Forget all past measurements and plans (a new engagement)."""
        ...
