"""Frozen, validated parameters of the tracking problem, with the paper's Table 1 as defaults.

All angles are radians and all lengths metres inside the planner; the ``*_deg`` constructors exist
for configuration files. The planner frame is the paper's: East-North-Up positions, heading psi
measured from East counter-clockwise, roll phi positive for a left (counter-clockwise) turn, so that
psi' = (g / s) phi (eq. 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from planner.errors import InvalidParameterError

__all__ = ["DAEMON_LAMBDA_D", "DAEMON_LAMBDA_D_ONE_AIRCRAFT", "DAEMON_MHE_RESIDUAL_WEIGHTS",
           "FIRST_ORDER_POLICIES", "INNER_MAXIMA", "MHE_RESIDUAL_WEIGHTS", "RESTART_RULES",
           "GeolocationNoise", "SolverOptions", "TrackingParams"]

#: Roll-loop bandwidth alpha_phi [1/s] used until the emulator's identified value is fed in. The paper
#: does not give it (planner/data/paper_tables.json, notes); 1/alpha_phi = 0.5 s is typical of a small
#: fixed-wing autopilot's roll loop.
DEFAULT_ROLL_BANDWIDTH_PER_S = 2.0
#: values of TrackingParams.mhe_residual_weights
MHE_RESIDUAL_WEIGHTS = ("paper", "noise")
#: The formulation the daemon flies by default (gcs.config.PlannerConfig's defaults, which read these;
#: planner-bench measures it by default). Both differ from Table 1 (lambda_d 10, the plain norm of eq.
#: 10): docs/SOLVER.md lists every difference from the paper with its measured effect.
DAEMON_LAMBDA_D = 55.0
DAEMON_LAMBDA_D_ONE_AIRCRAFT = 80.0
DAEMON_MHE_RESIDUAL_WEIGHTS = "noise"
#: values of SolverOptions.first_order_policy and SolverOptions.restart_rule (first = default)
FIRST_ORDER_POLICIES = ("fallback", "apply")
RESTART_RULES = ("daemon", "paper")
#: values of SolverOptions.inner_maxima (first = default)
INNER_MAXIMA = ("single", "multi")


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise InvalidParameterError(message)


def _require_finite(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, float | int) and not isinstance(v, bool):
                _require(math.isfinite(v), f"{type(obj).__name__}.{f.name} must be finite, got {value!r}")


@dataclass(frozen=True, slots=True)
class GeolocationNoise:
    """Noise of one camera geolocation's inputs (eq. 6, Table 1).

    Attributes:
        sigma_position_m: standard deviation of the aircraft's North and East position [m].
        sigma_altitude_m: standard deviation of the aircraft's altitude [m].
        sigma_euler_rad: standard deviation of each Euler angle of the sensor (roll, pitch, yaw) [rad].
    """

    sigma_position_m: float = 2.5
    sigma_altitude_m: float = 4.0
    sigma_euler_rad: float = math.radians(3.0)

    def __post_init__(self) -> None:
        _require_finite(self)
        _require(self.sigma_position_m >= 0.0, "sigma_position_m must be >= 0")
        _require(self.sigma_altitude_m >= 0.0, "sigma_altitude_m must be >= 0")
        _require(self.sigma_euler_rad >= 0.0, "sigma_euler_rad must be >= 0")


@dataclass(frozen=True, slots=True)
class TrackingParams:
    """The tracking problem of eq. (1)-(11) for N aircraft; defaults are Table 1 (N = 2).

    Attributes:
        airspeeds_mps: constant airspeed s_j of each aircraft [m/s]; its length is N.
        altitudes_m: constant altitude h_j of each aircraft above the ground plane [m].
        roll_bandwidth_per_s: alpha_phi,j of eq. (2) [1/s], one per aircraft (1/alpha is the roll
            time constant identified from the autopilot).
        max_roll_rad: bound u_bar on the roll setpoints, U = [-u_bar, u_bar]^N.
        max_target_accel_mps2: d_bar, bound on each component of the target's acceleration (set D).
        max_target_speed_mps: v_bar, bound on the target's speed (set D).
        gravity_mps2: alpha_g of eq. (2).
        beta1, beta2: weights of the stage cost g(x), eq. (9).
        lambda_u, lambda_d, lambda_n: weights of eq. (10).
        sample_period_s: T_s.
        past_horizon: L, number of past steps in the estimation window.
        future_horizon: K, number of future steps planned.
        noise: noise of the measurements (eq. 5, 6).
        mhe_residual_weights: how eq. (10)'s measurement term lambda_n ||y_l - C x_l||^2 weighs the
            output channels. ``"paper"`` (default): the plain 2-norm as printed, so a heading or roll
            residual of 1 rad costs as much as a position residual of 1 m. Headings are then almost
            free for the estimator (3 deg of noise costs 0.003, 2.5 m of position noise 6.25), and
            over an 8 s window an initial-heading error is hard to tell from a crosswind: the wind
            estimate wanders from step to step (docs/SOLVER.md, "noise-weighted MHE residuals").
            ``"noise"``: each aircraft's heading and roll residual is weighted by (sigma_position /
            sigma_euler)^2 (2280 with Table 1's noise), i.e. every aircraft channel is whitened by its
            noise and lambda_n keeps its meaning for positions; the target's position residual keeps
            weight 1. A deviation from the paper, see planner-bench.
    """

    airspeeds_mps: tuple[float, ...] = (15.0, 15.0)
    altitudes_m: tuple[float, ...] = (40.0, 45.0)
    roll_bandwidth_per_s: tuple[float, ...] = (DEFAULT_ROLL_BANDWIDTH_PER_S, DEFAULT_ROLL_BANDWIDTH_PER_S)
    max_roll_rad: float = math.radians(35.0)
    max_target_accel_mps2: float = 3.0 / math.sqrt(2.0)
    max_target_speed_mps: float = 10.0
    gravity_mps2: float = 9.81
    beta1: float = 0.04
    beta2: float = 0.002
    lambda_u: float = 5.0
    lambda_d: float = 10.0
    lambda_n: float = 40.0
    sample_period_s: float = 1.0
    past_horizon: int = 8
    future_horizon: int = 10
    noise: GeolocationNoise = field(default_factory=GeolocationNoise)
    mhe_residual_weights: str = "paper"

    def __post_init__(self) -> None:
        _require_finite(self)
        n = len(self.airspeeds_mps)
        _require(n >= 1, "at least one aircraft is needed")
        _require(
            len(self.altitudes_m) == n and len(self.roll_bandwidth_per_s) == n,
            f"airspeeds_mps, altitudes_m and roll_bandwidth_per_s must all have length N = {n}",
        )
        _require(all(s > 0.0 for s in self.airspeeds_mps), "airspeeds must be > 0")
        _require(all(h > 0.0 for h in self.altitudes_m), "altitudes must be > 0 (above the ground plane)")
        _require(all(a > 0.0 for a in self.roll_bandwidth_per_s), "roll bandwidths must be > 0")
        _require(0.0 < self.max_roll_rad < math.pi / 2, "max_roll_rad must be in (0, pi/2)")
        _require(self.max_target_accel_mps2 > 0.0, "max_target_accel_mps2 must be > 0")
        _require(self.max_target_speed_mps > 0.0, "max_target_speed_mps must be > 0")
        _require(self.gravity_mps2 > 0.0, "gravity_mps2 must be > 0")
        for name in ("beta1", "beta2", "lambda_u", "lambda_d", "lambda_n", "sample_period_s"):
            _require(getattr(self, name) > 0.0, f"{name} must be > 0")
        _require(self.past_horizon >= 1, "past_horizon (L) must be >= 1")
        _require(self.future_horizon >= 1, "future_horizon (K) must be >= 1")
        _require(self.mhe_residual_weights in MHE_RESIDUAL_WEIGHTS,
                 f"mhe_residual_weights must be one of {MHE_RESIDUAL_WEIGHTS}, "
                 f"got {self.mhe_residual_weights!r}")
        if self.mhe_residual_weights == "noise":
            _require(self.noise.sigma_euler_rad > 0.0 and self.noise.sigma_position_m > 0.0,
                     'mhe_residual_weights "noise" needs sigma_position_m > 0 and sigma_euler_rad > 0')

    @property
    def angle_residual_weight(self) -> float:
        """Weight of each aircraft's heading and roll residual in eq. (10)'s measurement term,
        relative to its position residuals (see ``mhe_residual_weights``)."""
        if self.mhe_residual_weights == "noise":
            return (self.noise.sigma_position_m / self.noise.sigma_euler_rad) ** 2
        return 1.0

    @classmethod
    def for_aircraft(cls, n_aircraft: int, **overrides: object) -> TrackingParams:
        """Table 1 for ``n_aircraft`` aircraft: airspeed 15 m/s, altitudes 40, 45, 50, ... m."""
        _require(n_aircraft >= 1, "n_aircraft must be >= 1")
        base: dict[str, object] = {
            "airspeeds_mps": (15.0,) * n_aircraft,
            "altitudes_m": tuple(40.0 + 5.0 * j for j in range(n_aircraft)),
            "roll_bandwidth_per_s": (DEFAULT_ROLL_BANDWIDTH_PER_S,) * n_aircraft,
        }
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]

    @property
    def n_aircraft(self) -> int:
        """N, the number of aircraft."""
        return len(self.airspeeds_mps)

    @property
    def state_dim(self) -> int:
        """Dimension of the stacked state x = (xi_1, ..., xi_N, eta): 4 N + 4."""
        return 4 * self.n_aircraft + 4

    @property
    def output_dim(self) -> int:
        """Dimension of y = C x (eq. 8): 4 N + 2."""
        return 4 * self.n_aircraft + 2

    @property
    def max_wind_mps(self) -> float:
        """Radius of the wind set W of eq. (1): half the smallest airspeed."""
        return 0.5 * min(self.airspeeds_mps)


@dataclass(frozen=True, slots=True)
class SolverOptions:
    """Options of the min-max interior-point solver and of the receding-horizon controller.

    Attributes:
        max_iterations: Newton iterations per attempt (Table 1 text: 140).
        max_attempts: attempts per step, the first warm-started, the rest from random starts (5).
        time_budget_s: wall-clock budget of one step over all attempts [s]; well inside T_s.
        gradient_tolerance: exit tolerance on the infinity norm of the Lagrangian's gradient.
        complementarity_tolerance: exit tolerance on the barrier parameter / complementarity gap.
        seed: seed of the random restarts (deterministic runs).
        first_order_policy: what a step does with a point that is first-order stationary (gradient
            and complementarity within tolerance) but not verified as a local min-max (inertia
            correction still needed: the target's problem is not locally concave there).
            ``"fallback"`` (default): the solver goes on seeking a verified point, and a step without
            one flies the previous plan's next input (FALLBACK). ``"apply"``: every attempt stops at
            the first first-order stationary point and the step applies it (STATIONARY; CONVERGED
            when it is also verified), which is the paper's "% converge" read as a first-order test.
        restart_rule: ``"daemon"`` (default): every attempt but the last possible one capped at
            MpcMheTuning.attempt_iterations (60), attempt 2 a cold start from the measurements,
            attempt 3 a bang-bang boundary start, the warm attempt ends after a run of max-player
            curvature steps, all within ``time_budget_s``. ``"paper"`` (sec. 0.4): every attempt
            gets ``max_iterations`` (140), the warm start is followed by random restarts only, no
            curvature-run cut, and the wall budget is the sample period T_s (the paper counts a step
            as converged when it converged and took less than T_s).
        inner_maxima: ``"single"`` (default): the interior-point solver seeks one local saddle point
            (the restart rule and first-order policy above apply). ``"multi"``: the target's local
            maxima are treated explicitly: the aircraft minimise the worst of the target's verified
            local maxima found (planner.minmax.worst_maxima), searched from the warm start, the
            previous step's maxima and boundary starts of D, within ``time_budget_s``; a step is
            CONVERGED when that answer is certified (docs/SOLVER.md, "Certified steps"), and
            otherwise follows ``first_order_policy``.
    """

    max_iterations: int = 140
    max_attempts: int = 5
    time_budget_s: float = 0.5
    gradient_tolerance: float = 1e-4
    complementarity_tolerance: float = 1e-5
    seed: int = 0
    first_order_policy: str = "fallback"
    restart_rule: str = "daemon"
    inner_maxima: str = "single"

    def __post_init__(self) -> None:
        _require_finite(self)
        _require(self.max_iterations >= 1, "max_iterations must be >= 1")
        _require(self.max_attempts >= 1, "max_attempts must be >= 1")
        _require(self.time_budget_s > 0.0, "time_budget_s must be > 0")
        _require(self.gradient_tolerance > 0.0, "gradient_tolerance must be > 0")
        _require(self.complementarity_tolerance > 0.0, "complementarity_tolerance must be > 0")
        _require(self.first_order_policy in FIRST_ORDER_POLICIES,
                 f"first_order_policy must be one of {', '.join(FIRST_ORDER_POLICIES)}")
        _require(self.restart_rule in RESTART_RULES,
                 f"restart_rule must be one of {', '.join(RESTART_RULES)}")
        _require(self.inner_maxima in INNER_MAXIMA, f"inner_maxima must be one of {', '.join(INNER_MAXIMA)}")
