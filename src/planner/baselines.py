"""Baseline planners, so that every claim about the min-max MPC/MHE is made against a real alternative.

``StandoffPlanner``: coordinated standoff orbits (the "traditional practice" the paper argues
against, section 0.1). Each aircraft follows the Lyapunov guidance vector field of Frew, Lawrence &
Morris (J. Guidance Control Dyn. 2008) for a counter-clockwise circle of radius ``r_d`` about the
estimated target; the aircraft are spread pi / N apart in phase (orthogonal viewing angles for
N = 2, the standoff literature's optimum for fusing two elongated ellipses). Because the airspeed is
fixed (paper, section 0.2), phase is controlled through the roll command alone: an aircraft that
lags its slot flies a slightly smaller circle (higher angular rate), one that leads a larger one.

Pipeline per step (sample period T_s, all in the paper frame: East-North [m], psi from East CCW,
phi positive for a CCW turn):

1. Target: a constant-velocity Kalman filter (the double integrator of eq. 4 driven by white
   acceleration) on the fused geolocation y_g, weighted by its reported covariance when given.
2. Wind: estimated from the measured aircraft tracks, ``w ~ (p_k - p_{k-1}) / T_s - s * (mean
   heading direction) * sinc(d_psi / 2)`` (the chord of a constant-rate arc), low-pass filtered and
   projected onto W (eq. 1); ``StandoffGains.estimate_wind = False`` ignores it (zero).
3. Guidance: the vector field gives the desired direction ``f`` of the aircraft's velocity
   relative to the target; its magnitude ``lambda`` is chosen so that the air velocity
   ``v_target + lambda f - w`` has the fixed airspeed s. The desired heading is that air velocity's
   direction; the heading-rate command is a proportional term plus the field's rate along the
   motion (finite difference), converted to roll by the coordinated-turn relation
   ``u = atan(s psi_rate / g)`` and clipped to [-u_bar, u_bar].

Default radius: ``(1.5 s)^2 / (g tan u_bar)``, i.e. the radius at which the maximum roll still
turns fast enough when the aircraft's speed relative to the target reaches 1.5 s (a target plus
head/tail wind of up to half the airspeed); 73.7 m with Table 1's figures (the minimum turn radius
is 32.8 m).

Limits: far from the target (hundreds of metres) the camera's range error grows like rho^2 / h
sigma_theta, so the filtered target estimate, and with it the guidance, is poor until the aircraft
close in; the tests start within ~200 m. The airspeed is not modulated; phase is held to about
+-0.3 rad of pi / N by the radius adjustment with a 7.5 m/s target.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.errors import InvalidMeasurementError, InvalidParameterError
from planner.params import TrackingParams
from planner.types import Measurement, PlanResult, PlanStatus

__all__ = ["StandoffGains", "StandoffPlanner", "default_standoff_radius_m"]

FloatArray = NDArray[np.float64]


def _wrap(angle: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def default_standoff_radius_m(params: TrackingParams) -> float:
    """``(1.5 s_max)^2 / (g tan u_bar)`` [m] (module docstring)."""
    s = max(params.airspeeds_mps)
    return (1.5 * s) ** 2 / (params.gravity_mps2 * math.tan(params.max_roll_rad))


@dataclass(frozen=True, slots=True)
class StandoffGains:
    """Tuning of the standoff baseline.

    Attributes:
        heading_gain_per_s: proportional gain from heading error [rad] to heading-rate command [rad/s].
        phase_gain: fractional change of an aircraft's orbit radius per radian of phase error.
        max_radius_change: bound on that fractional change (keeps the orbit flyable).
        feedforward_step_s: time step of the finite difference giving the field's heading rate [s].
        target_accel_std_mps2: standard deviation of the Kalman filter's white acceleration [m/s^2].
        default_target_std_m: geolocation standard deviation used when a measurement has no
            covariance [m].
        estimate_wind: estimate the wind from the tracks (True) or ignore it (False).
        wind_time_constant_s: time constant of the wind estimate's low-pass filter [s].
    """

    heading_gain_per_s: float = 0.5
    phase_gain: float = 0.25
    max_radius_change: float = 0.3
    feedforward_step_s: float = 0.2
    target_accel_std_mps2: float = 0.7
    default_target_std_m: float = 5.0
    estimate_wind: bool = True
    wind_time_constant_s: float = 20.0

    def __post_init__(self) -> None:
        for name in (
            "heading_gain_per_s",
            "feedforward_step_s",
            "target_accel_std_mps2",
            "default_target_std_m",
            "wind_time_constant_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidParameterError(f"StandoffGains.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.phase_gain) and self.phase_gain >= 0.0):
            raise InvalidParameterError("StandoffGains.phase_gain must be finite and >= 0")
        if not 0.0 <= self.max_radius_change < 1.0:
            raise InvalidParameterError("StandoffGains.max_radius_change must be in [0, 1)")


@dataclass(slots=True)
class _TargetKalmanFilter:
    """Constant-velocity Kalman filter on the fused target position (eq. 4 with white d)."""

    sample_period_s: float
    accel_std_mps2: float
    max_speed_mps: float
    mean: FloatArray | None = None
    covariance: FloatArray = field(default_factory=lambda: np.eye(4))

    def update(self, position_m: FloatArray, covariance_m2: FloatArray) -> FloatArray:
        ts = self.sample_period_s
        a = np.block([[np.eye(2), ts * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
        b = np.vstack([0.5 * ts * ts * np.eye(2), ts * np.eye(2)])
        c = np.hstack([np.eye(2), np.zeros((2, 2))])
        if self.mean is None:
            self.mean = np.concatenate([position_m, np.zeros(2)])
            self.covariance = np.diag([*np.diag(covariance_m2), self.max_speed_mps**2, self.max_speed_mps**2])
            self.covariance[:2, :2] = covariance_m2
            return self.mean.copy()
        mean = a @ self.mean
        cov = a @ self.covariance @ a.T + self.accel_std_mps2**2 * (b @ b.T)
        innovation_cov = c @ cov @ c.T + covariance_m2
        gain = np.linalg.solve(innovation_cov, c @ cov).T
        mean = np.asarray(mean + gain @ (position_m - c @ mean), dtype=np.float64)
        # Joseph form: stays symmetric positive definite
        i_kc = np.eye(4) - gain @ c
        cov = i_kc @ cov @ i_kc.T + gain @ covariance_m2 @ gain.T
        self.mean = mean
        self.covariance = 0.5 * (cov + cov.T)
        return mean.copy()


class StandoffPlanner:
    """Coordinated standoff orbits about the Kalman-filtered target (module docstring).

    Implements ``planner.types.Planner``: one ``step`` per sample period T_s.

    Args:
        params: the tracking problem (airspeeds, max roll, T_s, target bounds, N).
        standoff_radius_m: nominal orbit radius r_d [m]; default ``default_standoff_radius_m``. It
            must exceed the minimum turn radius s^2 / (g tan u_bar).
        gains: tuning (``StandoffGains``).
    """

    def __init__(
        self,
        params: TrackingParams,
        standoff_radius_m: float | None = None,
        gains: StandoffGains | None = None,
    ) -> None:
        self._params = params
        self._gains = gains if gains is not None else StandoffGains()
        radius = default_standoff_radius_m(params) if standoff_radius_m is None else float(standoff_radius_m)
        min_turn = max(params.airspeeds_mps) ** 2 / (params.gravity_mps2 * math.tan(params.max_roll_rad))
        if not (math.isfinite(radius) and radius > min_turn):
            raise InvalidParameterError(
                f"standoff_radius_m must exceed the minimum turn radius {min_turn:.1f} m, got {radius!r}"
            )
        self._radius = radius
        self.reset()

    @property
    def standoff_radius_m(self) -> float:
        """Nominal orbit radius r_d [m]."""
        return self._radius

    def reset(self) -> None:
        """Forget the target filter, the wind estimate and the previous measurement."""
        self._kf = _TargetKalmanFilter(
            self._params.sample_period_s, self._gains.target_accel_std_mps2, self._params.max_target_speed_mps
        )
        self._wind = np.zeros(2)
        self._wind_samples = 0
        self._previous_uav: FloatArray | None = None

    # ---- pieces -------------------------------------------------------------------------------

    def _update_wind(self, uav: FloatArray) -> None:
        previous, self._previous_uav = self._previous_uav, uav.copy()
        if not self._gains.estimate_wind or previous is None:
            return
        p = self._params
        ts = p.sample_period_s
        d_psi = uav[:, 2] - previous[:, 2]
        d_psi = (d_psi + math.pi) % (2.0 * math.pi) - math.pi  # also correct if psi arrives wrapped
        psi_mid = previous[:, 2] + 0.5 * d_psi
        chord = np.sinc(d_psi / (2.0 * math.pi))  # numpy's sinc(x) = sin(pi x) / (pi x)
        air = (
            np.array(p.airspeeds_mps)[:, None]
            * chord[:, None]
            * np.column_stack([np.cos(psi_mid), np.sin(psi_mid)])
        )
        sample = np.mean((uav[:, :2] - previous[:, :2]) / ts - air, axis=0)
        self._wind_samples += 1
        gain = max(1.0 / self._wind_samples, min(1.0, ts / self._gains.wind_time_constant_s))
        wind = self._wind + gain * (sample - self._wind)
        norm = float(np.linalg.norm(wind))
        if norm > p.max_wind_mps:  # project onto W (eq. 1)
            wind = wind * (p.max_wind_mps / norm)
        self._wind = wind

    def _orbit_radii(self, relative: FloatArray) -> FloatArray:
        n = self._params.n_aircraft
        phases = np.arctan2(relative[:, 1], relative[:, 0])
        offsets = -math.pi * np.arange(n) / n  # slot of aircraft j trails aircraft 0 by j pi / N
        reference = math.atan2(
            float(np.mean(np.sin(phases - offsets))), float(np.mean(np.cos(phases - offsets)))
        )
        errors = np.array([_wrap(reference + offsets[j] - phases[j]) for j in range(n)])
        # error > 0: behind its slot (orbit is counter-clockwise) -> tighter circle, faster phase
        change = np.clip(
            self._gains.phase_gain * errors, -self._gains.max_radius_change, self._gains.max_radius_change
        )
        radii: FloatArray = self._radius * (1.0 - change)
        return radii

    def _desired_heading(
        self, relative: FloatArray, radius: float, relative_velocity_offset: FloatArray, airspeed: float
    ) -> tuple[float, FloatArray]:
        """Heading [rad] of the air velocity that follows the field, and the relative velocity [m/s]."""
        r = float(np.linalg.norm(relative))
        if r < 1e-6:
            direction = np.array([1.0, 0.0])
        else:
            perpendicular = np.array([relative[1], -relative[0]])
            direction = -((r * r - radius * radius) * relative + 2.0 * r * radius * perpendicular) / (
                r * (r * r + radius * radius)
            )
        # |lambda f + c| = s, c = v_target - w: the relative speed the fixed airspeed allows
        fc = float(direction @ relative_velocity_offset)
        disc = fc * fc - float(relative_velocity_offset @ relative_velocity_offset) + airspeed * airspeed
        lam = -fc + math.sqrt(max(disc, 0.0))
        air = lam * direction + relative_velocity_offset
        return math.atan2(float(air[1]), float(air[0])), lam * direction

    # ---- Planner protocol ---------------------------------------------------------------------

    def step(self, measurement: Measurement) -> PlanResult:
        """Roll setpoints u_k [rad] for the next period from y_k (see the module docstring)."""
        started = time.perf_counter()
        p = self._params
        n = p.n_aircraft
        if measurement.n_aircraft != n:
            raise InvalidMeasurementError(
                f"expected {n} aircraft, the measurement has {measurement.n_aircraft}"
            )
        uav = measurement.uav_states
        cov = measurement.target_covariance_m2
        if cov is None:
            cov = self._gains.default_target_std_m**2 * np.eye(2)
        target = self._kf.update(measurement.target_position_m, cov)
        self._update_wind(uav)

        target_velocity = target[2:4]
        offset = target_velocity - self._wind
        relative = uav[:, :2] - target[:2]
        radii = self._orbit_radii(relative)
        dt = self._gains.feedforward_step_s
        commands = np.empty(n)
        for j in range(n):
            s = p.airspeeds_mps[j]
            psi_d, rel_velocity = self._desired_heading(relative[j], float(radii[j]), offset, s)
            psi_d_ahead, _ = self._desired_heading(
                relative[j] + rel_velocity * dt, float(radii[j]), offset, s
            )
            rate = _wrap(psi_d_ahead - psi_d) / dt + self._gains.heading_gain_per_s * _wrap(
                psi_d - float(uav[j, 2])
            )
            commands[j] = math.atan(s * rate / p.gravity_mps2)
        commands = np.clip(commands, -p.max_roll_rad, p.max_roll_rad)
        return PlanResult(
            status=PlanStatus.CONVERGED,
            roll_commands_rad=commands,
            state_estimate=np.concatenate([uav.reshape(-1), target]),
            wind_estimate_mps=self._wind.copy(),
            solve_time_s=time.perf_counter() - started,
        )
