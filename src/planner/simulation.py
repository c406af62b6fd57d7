"""A simple truth simulation of N aircraft and one ground target, for closed-loop tests and benchmarks.

It is an independent implementation of the paper's plant (it does not use ``planner.models``):

- Aircraft j (eq. 2 **with** ``tan phi``, the model the planner approximates)::

      x' = s_j cos psi + w_1,  y' = s_j sin psi + w_2,  psi' = (g / s_j) tan phi,
      phi' = -alpha_phi,j (phi - u_j)

  integrated with classical RK4 at ``substeps`` substeps per sample period, the roll setpoint u_j
  held (zero-order hold) over each period and clipped to ``[-u_bar, u_bar]``.
- Target: the double integrator of eq. (4) with a zero-order-hold acceleration (integrated
  exactly), chosen by a behaviour: ``ConstantVelocityTarget``, ``EvasiveTarget`` (applies the
  acceleration handed to ``advance()``, projected onto the set D of eq. 4) or
  ``CasualDriverTarget`` (seeded random casual driving).
- Measurements: ``y_a = xi + n_a`` (eq. 5) and the fused target measurement ``y_g`` (eq. 7). Each
  camera's geolocation error is drawn from its covariance model P_j (``planner.geolocation``) at
  the true geometry; the fusion weights are the covariances P_hat_j evaluated at the noisy
  telemetry (noisy position, altitude and attitude, the camera's own geolocation as the target
  position), as the paper says is done in practice. Because P_hat_j is evaluated at the camera's
  own noisy geolocation, the weights correlate slightly with the errors: y_g has a small bias
  towards the aircraft (about 0.1 sigma at Table 1's noise and 50-60 m ranges) and a covariance a few
  per cent above the optimal fused P of the true geometry. ``target_covariance_m2`` is the fused
  P_hat, what a real ground station would report.

Frames: the paper's (East-North [m], psi from East counter-clockwise, phi positive for a
counter-clockwise turn). The heading psi is kept continuous (not wrapped) in the truth state and in
the measurements, so the linear heading model of eq. (2) holds across an estimation window.
The state is x = (xi_1, ..., xi_N, eta), xi_j = (east, north, psi, phi), eta = (east, north,
v_east, v_north).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import InvalidParameterError
from planner.geolocation import camera_geolocation_covariance, fuse_geolocations
from planner.params import TrackingParams
from planner.types import Measurement

__all__ = [
    "CasualDriverTarget",
    "ConstantVelocityTarget",
    "EvasiveTarget",
    "TargetBehaviour",
    "TargetDriver",
    "TruthSimulation",
    "default_initial_state",
    "project_target_acceleration",
]

FloatArray = NDArray[np.float64]

#: radius [m] of the warm-up circle the aircraft fly about the target in the default initial state.
DEFAULT_INITIAL_CIRCLE_RADIUS_M = 60.0


# --------------------------------------------------------------------------------------------------
# The target's admissible accelerations (eq. 4)
# --------------------------------------------------------------------------------------------------


def project_target_acceleration(
    accel_mps2: ArrayLike,
    velocity_mps: ArrayLike,
    max_accel_mps2: float,
    max_speed_mps: float,
    sample_period_s: float,
) -> FloatArray:
    """Euclidean projection of an acceleration onto D = {d : |d|_inf <= d_bar, |v + d Ts| <= v_bar}.

    D is the intersection of a box and a disc (centre -v / Ts, radius v_bar / Ts), both convex. The
    projection is the closest feasible point among the KKT candidates: the point itself, its
    projections onto the box and onto the disc, and the intersections of the circle with the box's
    edge lines (where the disc and one or two box constraints are active).

    If D is empty (the current speed exceeds v_bar by more than d_bar Ts allows to recover) the
    result is the box point that reduces the speed the most.

    Args:
        accel_mps2: (2,) requested acceleration, East-North [m/s^2].
        velocity_mps: (2,) current target velocity [m/s].
        max_accel_mps2: d_bar [m/s^2].
        max_speed_mps: v_bar [m/s].
        sample_period_s: T_s [s].

    Returns:
        (2,) the admissible acceleration closest to the request [m/s^2].
    """
    a = np.asarray(accel_mps2, dtype=np.float64)
    v = np.asarray(velocity_mps, dtype=np.float64)
    centre = -v / sample_period_s
    radius = max_speed_mps / sample_period_s
    box = max_accel_mps2
    tol = 1e-9 * max(1.0, radius, box)

    def feasible(d: FloatArray) -> bool:
        return bool(np.max(np.abs(d)) <= box + tol and np.linalg.norm(d - centre) <= radius + tol)

    candidates: list[FloatArray] = [a, np.clip(a, -box, box)]
    offset = a - centre
    dist = float(np.linalg.norm(offset))
    if dist > 0.0:
        candidates.append(centre + offset * (radius / dist))
    for axis in (0, 1):
        other = 1 - axis
        for level in (-box, box):
            gap = level - centre[axis]
            half_chord_sq = radius * radius - gap * gap
            if half_chord_sq < 0.0:
                continue
            half_chord = math.sqrt(half_chord_sq)
            for sign in (-1.0, 1.0):
                d = np.empty(2)
                d[axis] = level
                d[other] = centre[other] + sign * half_chord
                candidates.append(d)
    best: FloatArray | None = None
    best_dist = math.inf
    for d in candidates:
        if feasible(d):
            dd = float(np.linalg.norm(d - a))
            if dd < best_dist:
                best, best_dist = d, dd
    if best is None:
        # D is empty: brake as hard as the box allows.
        speed = float(np.linalg.norm(v))
        direction = -v / speed if speed > 0.0 else np.zeros(2)
        return np.clip(direction * box * math.sqrt(2.0), -box, box)
    # Pull a candidate that is feasible only within tolerance exactly inside D.
    best = np.clip(best, -box, box)
    excess = float(np.linalg.norm(best - centre))
    if excess > radius:
        best = centre + (best - centre) * (radius / excess)
    return best


# --------------------------------------------------------------------------------------------------
# Target behaviours
# --------------------------------------------------------------------------------------------------


class TargetDriver(Protocol):
    """The stateful part of a target behaviour for one simulation run."""

    def acceleration_mps2(self, target_state: FloatArray, commanded_mps2: FloatArray | None) -> FloatArray:
        """Acceleration d_k [m/s^2] held over the next period, given eta_k and the caller's request."""
        ...


class TargetBehaviour(Protocol):
    """A frozen description of how the target moves; ``start`` makes the per-run driver."""

    def initial_velocity_mps(self, params: TrackingParams) -> FloatArray:
        """Target velocity [m/s] at step 0 of the default initial state."""
        ...

    def start(self, params: TrackingParams) -> TargetDriver:
        """A fresh driver for one run (deterministic: a given behaviour always drives the same)."""
        ...


@dataclass(frozen=True, slots=True)
class ConstantVelocityTarget:
    """A target moving at a constant velocity (the paper's first scenario: 7.5 m/s East).

    Attributes:
        velocity_mps: (east, north) velocity [m/s]; its norm must not exceed v_bar.
    """

    velocity_mps: tuple[float, float] = (7.5, 0.0)

    def initial_velocity_mps(self, params: TrackingParams) -> FloatArray:
        return np.array(self.velocity_mps, dtype=np.float64)

    def start(self, params: TrackingParams) -> TargetDriver:
        return _ZeroAccelerationDriver()


class _ZeroAccelerationDriver:
    def acceleration_mps2(self, target_state: FloatArray, commanded_mps2: FloatArray | None) -> FloatArray:
        return np.zeros(2)


@dataclass(frozen=True, slots=True)
class EvasiveTarget:
    """A target that applies the acceleration given to ``advance()`` (the planner's worst case d*),
    projected onto the admissible set D of eq. (4); zero when none is given.

    Attributes:
        initial_velocity: (east, north) velocity at step 0 [m/s] (the paper starts it at rest).
    """

    initial_velocity: tuple[float, float] = (0.0, 0.0)

    def initial_velocity_mps(self, params: TrackingParams) -> FloatArray:
        return np.array(self.initial_velocity, dtype=np.float64)

    def start(self, params: TrackingParams) -> TargetDriver:
        return _EvasiveDriver(params)


class _EvasiveDriver:
    def __init__(self, params: TrackingParams) -> None:
        self._params = params

    def acceleration_mps2(self, target_state: FloatArray, commanded_mps2: FloatArray | None) -> FloatArray:
        if commanded_mps2 is None:
            return np.zeros(2)
        p = self._params
        return project_target_acceleration(
            commanded_mps2,
            target_state[2:4],
            p.max_target_accel_mps2,
            p.max_target_speed_mps,
            p.sample_period_s,
        )


@dataclass(frozen=True, slots=True)
class CasualDriverTarget:
    """A seeded, smooth "casual driver": cruises at a slowly varying speed, turns now and then (at a
    gentle turn rate, left or right), and occasionally stops for a while before driving on.

    The driver tracks a desired velocity (desired speed along a desired course) with a first-order
    law; the resulting acceleration is projected onto D (eq. 4), so |d|_inf <= d_bar and the speed
    stays <= v_bar. Deterministic for its seed; independent of the acceleration passed to advance().

    Attributes:
        seed: seed of the driver's own random generator.
        cruise_speed_range_mps: range of the cruise speeds drawn for each cruise leg [m/s].
        mean_leg_duration_s: mean duration of a cruise leg between manoeuvres [s].
        stop_probability: probability that a manoeuvre is a stop rather than a turn.
        stop_duration_range_s: range of the time spent stopped [s].
        turn_rate_radps: course rate during a turn [rad/s].
        speed_gain_per_s: gain of the speed/course tracking law [1/s].
    """

    seed: int = 0
    cruise_speed_range_mps: tuple[float, float] = (4.0, 9.0)
    mean_leg_duration_s: float = 25.0
    stop_probability: float = 0.25
    stop_duration_range_s: tuple[float, float] = (5.0, 15.0)
    turn_rate_radps: float = 0.15
    speed_gain_per_s: float = 0.4

    def __post_init__(self) -> None:
        lo, hi = self.cruise_speed_range_mps
        if not 0.0 < lo <= hi:
            raise InvalidParameterError("cruise_speed_range_mps must satisfy 0 < low <= high")
        if self.mean_leg_duration_s <= 0.0 or self.turn_rate_radps <= 0.0 or self.speed_gain_per_s <= 0.0:
            raise InvalidParameterError("durations, turn rate and gain must be > 0")
        if not 0.0 <= self.stop_probability <= 1.0:
            raise InvalidParameterError("stop_probability must be in [0, 1]")
        if not 0.0 <= self.stop_duration_range_s[0] <= self.stop_duration_range_s[1]:
            raise InvalidParameterError("stop_duration_range_s must satisfy 0 <= low <= high")

    def initial_velocity_mps(self, params: TrackingParams) -> FloatArray:
        return np.zeros(2)

    def start(self, params: TrackingParams) -> TargetDriver:
        return _CasualDriver(self, params)


class _CasualDriver:
    """State machine of CasualDriverTarget: 'cruise' -> ('turn' | 'stop') -> 'cruise' ..."""

    def __init__(self, spec: CasualDriverTarget, params: TrackingParams) -> None:
        self._spec = spec
        self._params = params
        self._rng = np.random.default_rng(spec.seed)
        self._course_rad = float(self._rng.uniform(-math.pi, math.pi))
        self._mode = "cruise"
        self._new_leg()

    def _cruise_speed(self) -> float:
        lo, hi = self._spec.cruise_speed_range_mps
        return min(float(self._rng.uniform(lo, hi)), self._params.max_target_speed_mps)

    def _new_leg(self) -> None:
        self._mode = "cruise"
        self._speed_mps = self._cruise_speed()
        self._remaining_s = float(self._rng.exponential(self._spec.mean_leg_duration_s)) + 5.0
        # the speed drifts towards a second value during the leg, so cruise speed keeps varying
        self._speed_drift_mps = (self._cruise_speed() - self._speed_mps) / self._remaining_s

    def _new_manoeuvre(self) -> None:
        if self._rng.uniform() < self._spec.stop_probability:
            self._mode = "stop"
            lo, hi = self._spec.stop_duration_range_s
            self._remaining_s = float(self._rng.uniform(lo, hi)) + self._params.max_target_speed_mps / (
                self._params.max_target_accel_mps2
            )
        else:
            self._mode = "turn"
            angle = float(self._rng.uniform(math.pi / 6, math.pi / 2)) * float(self._rng.choice([-1.0, 1.0]))
            self._turn_sign = math.copysign(1.0, angle)
            self._remaining_s = abs(angle) / self._spec.turn_rate_radps

    def acceleration_mps2(self, target_state: FloatArray, commanded_mps2: FloatArray | None) -> FloatArray:
        ts = self._params.sample_period_s
        if self._mode == "cruise":
            self._speed_mps = min(
                max(self._speed_mps + self._speed_drift_mps * ts, 0.0), self._params.max_target_speed_mps
            )
            desired_speed = self._speed_mps
        elif self._mode == "turn":
            self._course_rad += self._turn_sign * self._spec.turn_rate_radps * ts
            desired_speed = self._speed_mps
        else:
            desired_speed = 0.0
        self._remaining_s -= ts
        if self._remaining_s <= 0.0:
            if self._mode == "cruise":
                self._new_manoeuvre()
            else:
                self._new_leg()
        desired_velocity = desired_speed * np.array([math.cos(self._course_rad), math.sin(self._course_rad)])
        request = self._spec.speed_gain_per_s * (desired_velocity - target_state[2:4])
        p = self._params
        return project_target_acceleration(
            request, target_state[2:4], p.max_target_accel_mps2, p.max_target_speed_mps, ts
        )


# --------------------------------------------------------------------------------------------------
# The simulation
# --------------------------------------------------------------------------------------------------


def default_initial_state(
    params: TrackingParams,
    target_velocity_mps: ArrayLike = (0.0, 0.0),
    circle_radius_m: float = DEFAULT_INITIAL_CIRCLE_RADIUS_M,
) -> FloatArray:
    """The warm-up configuration: target at the origin, aircraft j on a counter-clockwise circle of
    ``circle_radius_m`` about it at phase 2 pi j / N, heading tangent, roll at the steady-turn value
    ``atan(s_j^2 / (g R))`` (clipped to u_bar)."""
    n = params.n_aircraft
    x = np.zeros(4 * n + 4)
    for j in range(n):
        phase = 2.0 * math.pi * j / n
        s = params.airspeeds_mps[j]
        roll = min(math.atan(s * s / (params.gravity_mps2 * circle_radius_m)), params.max_roll_rad)
        x[4 * j : 4 * j + 4] = (
            circle_radius_m * math.cos(phase),
            circle_radius_m * math.sin(phase),
            phase + math.pi / 2.0,
            roll,
        )
    x[4 * n + 2 : 4 * n + 4] = np.asarray(target_velocity_mps, dtype=np.float64)
    return x


class TruthSimulation:
    """The true plant, stepped once per sample period T_s (see the module docstring).

    Args:
        params: the tracking problem (airspeeds, altitudes, roll bandwidths, bounds, noise, T_s).
        target: the target's behaviour.
        wind_mps: constant wind (east, north) [m/s].
        seed: seed of the measurement noise (numpy Generator); runs are deterministic for a seed.
        initial_state: optional (4N+4,) x_0; default: ``default_initial_state`` with the behaviour's
            initial target velocity.
        substeps: RK4 substeps per sample period.

    Attributes (read-only properties): ``truth_state``, ``time_s``, ``step_index``,
    ``last_fused_noise_m``, ``wind_mps``, ``applied_roll_input_rad``.
    """

    def __init__(
        self,
        params: TrackingParams,
        target: TargetBehaviour | None = None,
        wind_mps: ArrayLike = (0.0, 0.0),
        seed: int = 0,
        initial_state: ArrayLike | None = None,
        substeps: int = 20,
    ) -> None:
        self._params = params
        self._behaviour: TargetBehaviour = target if target is not None else ConstantVelocityTarget()
        self._driver = self._behaviour.start(params)
        wind = np.asarray(wind_mps, dtype=np.float64)
        if wind.shape != (2,) or not np.all(np.isfinite(wind)):
            raise InvalidParameterError(f"wind_mps must be a finite (2,) vector, got {wind!r}")
        self._wind = wind
        if substeps < 1:
            raise InvalidParameterError("substeps must be >= 1")
        self._substeps = substeps
        n = params.n_aircraft
        if initial_state is None:
            x0 = default_initial_state(params, self._behaviour.initial_velocity_mps(params))
        else:
            x0 = np.array(initial_state, dtype=np.float64)
        if x0.shape != (4 * n + 4,) or not np.all(np.isfinite(x0)):
            raise InvalidParameterError(f"initial_state must be a finite ({4 * n + 4},) vector")
        if np.linalg.norm(x0[4 * n + 2 :]) > params.max_target_speed_mps + 1e-9:
            raise InvalidParameterError("the initial target speed exceeds max_target_speed_mps")
        self._x = x0
        self._rng = np.random.default_rng(seed)
        self._k = 0
        self._applied = x0[3 : 4 * n : 4].copy()  # initially the true roll (flying on own autopilot)
        self._last_fused_noise = np.full(2, np.nan)
        self._airspeeds = np.array(params.airspeeds_mps)
        self._altitudes = np.array(params.altitudes_m)
        self._alpha = np.array(params.roll_bandwidth_per_s)

    # ---- read-only state ----------------------------------------------------------------------

    @property
    def params(self) -> TrackingParams:
        return self._params

    @property
    def truth_state(self) -> FloatArray:
        """(4N+4,) true x_k (a copy), paper frame."""
        return self._x.copy()

    @property
    def time_s(self) -> float:
        """Simulated time k T_s [s]."""
        return self._k * self._params.sample_period_s

    @property
    def step_index(self) -> int:
        """k, the number of periods advanced so far."""
        return self._k

    @property
    def wind_mps(self) -> FloatArray:
        """The true constant wind (east, north) [m/s]."""
        return self._wind.copy()

    @property
    def applied_roll_input_rad(self) -> FloatArray:
        """(N,) the (clipped) roll setpoints in force over the last period."""
        return self._applied.copy()

    @property
    def last_fused_noise_m(self) -> FloatArray:
        """(2,) n_g = y_g - p_g of the last ``measure()`` [m] (nan before the first)."""
        return self._last_fused_noise.copy()

    def true_distances_m(self) -> FloatArray:
        """(N,) true 3-D distances r_j from each aircraft to the target [m] (eq. 9)."""
        n = self._params.n_aircraft
        uav = self._x[: 4 * n].reshape(n, 4)
        horizontal = uav[:, :2] - self._x[4 * n : 4 * n + 2]
        distances: FloatArray = np.sqrt(np.sum(horizontal**2, axis=1) + self._altitudes**2)
        return distances

    # ---- dynamics -----------------------------------------------------------------------------

    def _aircraft_derivative(self, xi: FloatArray, u: FloatArray) -> FloatArray:
        """Eq. (2) with tan(phi), for all aircraft at once: xi is (N, 4)."""
        psi, phi = xi[:, 2], xi[:, 3]
        d = np.empty_like(xi)
        d[:, 0] = self._airspeeds * np.cos(psi) + self._wind[0]
        d[:, 1] = self._airspeeds * np.sin(psi) + self._wind[1]
        d[:, 2] = (self._params.gravity_mps2 / self._airspeeds) * np.tan(phi)
        d[:, 3] = -self._alpha * (phi - u)
        return d

    def advance(self, roll_commands_rad: ArrayLike, target_accel_mps2: ArrayLike | None = None) -> None:
        """Integrate one sample period T_s from x_k to x_{k+1}.

        Args:
            roll_commands_rad: (N,) roll setpoints u_k [rad], held over the period; clipped to
                [-u_bar, u_bar] (the clipped value is what ``measure()`` reports as applied).
            target_accel_mps2: optional (2,) acceleration request for the target [m/s^2]; only the
                EvasiveTarget uses it (projected onto D).
        """
        p = self._params
        n = p.n_aircraft
        u = np.asarray(roll_commands_rad, dtype=np.float64)
        if u.shape != (n,) or not np.all(np.isfinite(u)):
            raise InvalidParameterError(f"roll_commands_rad must be a finite ({n},) vector, got {u!r}")
        u = np.clip(u, -p.max_roll_rad, p.max_roll_rad)
        request = None
        if target_accel_mps2 is not None:
            request = np.asarray(target_accel_mps2, dtype=np.float64)
            if request.shape != (2,) or not np.all(np.isfinite(request)):
                raise InvalidParameterError(
                    f"target_accel_mps2 must be a finite (2,) vector, got {request!r}"
                )
        eta = self._x[4 * n :]
        d = np.asarray(self._driver.acceleration_mps2(eta.copy(), request), dtype=np.float64)

        xi = self._x[: 4 * n].reshape(n, 4).copy()
        h = p.sample_period_s / self._substeps
        for _ in range(self._substeps):
            k1 = self._aircraft_derivative(xi, u)
            k2 = self._aircraft_derivative(xi + 0.5 * h * k1, u)
            k3 = self._aircraft_derivative(xi + 0.5 * h * k2, u)
            k4 = self._aircraft_derivative(xi + h * k3, u)
            xi = xi + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

        ts = p.sample_period_s
        new_eta = np.empty(4)
        new_eta[:2] = eta[:2] + ts * eta[2:] + 0.5 * ts * ts * d  # eq. (4), exact for a ZOH input
        new_eta[2:] = eta[2:] + ts * d
        self._x = np.concatenate([xi.reshape(-1), new_eta])
        self._applied = u
        self._k += 1

    # ---- measurements -------------------------------------------------------------------------

    def measure(self) -> Measurement:
        """Draw y_k (eq. 5, 7, 8) at the current step; every call draws fresh noise.

        Returns:
            Measurement with the noisy aircraft states, the fused target position y_g, the roll
            setpoint applied over the last period, and the fused covariance (from the noisy
            telemetry, eq. 7 with P_hat_j).
        """
        p = self._params
        noise = p.noise
        n = p.n_aircraft
        rng = self._rng
        uav = self._x[: 4 * n].reshape(n, 4)
        target = self._x[4 * n : 4 * n + 2]

        sigma_a = np.array(
            [noise.sigma_position_m, noise.sigma_position_m, noise.sigma_euler_rad, noise.sigma_euler_rad]
        )
        y_uav = uav + rng.normal(size=(n, 4)) * sigma_a

        geolocations = np.empty((n, 2))
        estimated_covariances = np.empty((n, 2, 2))
        for j in range(n):
            true_position = np.array([uav[j, 0], uav[j, 1], self._altitudes[j]])
            true_cov = camera_geolocation_covariance(true_position, target, noise)
            geolocations[j] = target + np.linalg.cholesky(true_cov) @ rng.normal(size=2)
            # P_hat_j from the telemetry: noisy position, altitude and attitude; the camera's own
            # geolocation stands in for the unknown target position.
            telemetry_position = np.array(
                [
                    y_uav[j, 0],
                    y_uav[j, 1],
                    # kept above the ground plane (a > 10 sigma event at Table 1's figures)
                    max(self._altitudes[j] + noise.sigma_altitude_m * rng.normal(), 1.0),
                ]
            )
            telemetry_attitude_ned = np.array(
                [-y_uav[j, 3], noise.sigma_euler_rad * rng.normal(), math.pi / 2.0 - y_uav[j, 2]]
            )
            estimated_covariances[j] = camera_geolocation_covariance(
                telemetry_position, geolocations[j], noise, aircraft_attitude_ned_rad=telemetry_attitude_ned
            )
        fused, fused_cov = fuse_geolocations(geolocations, estimated_covariances)
        self._last_fused_noise = fused - target
        return Measurement(
            uav_states=y_uav,
            target_position_m=fused,
            applied_roll_input_rad=self._applied.copy(),
            target_covariance_m2=fused_cov,
        )
