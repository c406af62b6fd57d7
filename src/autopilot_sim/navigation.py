"""Navigation-estimate error: what the aircraft reports (and geolocates with) versus its truth.

Paper eq. (5)-(6): the measured aircraft state is the truth plus noise, sigma_p = 2.5 m on North and
East, sigma_a = 4 m on altitude and sigma_theta = 3 deg on each Euler angle (Table 1). A real
aircraft's estimate (GPS + AHRS/EKF) is the same one in every message and the one its camera
geolocates with, and its error is correlated in time. Here each of the six channels
(north, east, down, roll, pitch, yaw) is an independent stationary first-order Gauss-Markov process

    e(t + dt) = a e(t) + sigma sqrt(1 - a^2) w,   a = exp(-dt / tau),   w ~ N(0, 1),

started from its stationary law N(0, sigma^2), so that at every instant e ~ N(0, sigma^2) and
E[e(t) e(t + dt)] = sigma^2 exp(-|dt| / tau). tau = 0 gives white noise (a fresh draw at every new
instant). The process is evaluated lazily, exactly, at the instants something is reported (the
discretisation above is exact for any dt), and every query at the same world instant returns the
same sample, so ATTITUDE, GLOBAL_POSITION_INT, GPS_RAW_INT, VFR_HUD, the camera's geolocation and the
truth log's ``nav_*`` fields of one instant all agree.

Where the noise enters (documented in docs of :mod:`autopilot_sim.world` too): the reported position,
altitude and Euler angles (and the headings derived from yaw). Velocities, body rates, airspeed and
ground speed/course are reported exactly. The autopilot's own loops fly on truth (its estimate error
would only add a small position/attitude offset to the flown path). The camera's gimbal pointing is
ideal (paper: "the noise on the estimate of the camera's attitude [is] the same as that on the
estimate of the UAV's attitude"), so the camera has no pointing error of its own: with navigation
noise on, its only error sources are these six channels.

Frames: NED about the origin [m], 3-2-1 Euler angles in the aerospace convention [rad].
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import NamedTuple

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.messages import AircraftState

__all__ = [
    "SIGMA_ALTITUDE_M",
    "SIGMA_EULER_RAD",
    "SIGMA_POSITION_M",
    "NavigationError",
    "NavigationNoiseConfig",
    "NavigationPose",
    "true_pose",
]

#: Paper Table 1: std of the aircraft's North/East position estimate, sigma_p [m].
SIGMA_POSITION_M = 2.5
#: Paper Table 1: std of the aircraft's altitude estimate, sigma_a [m].
SIGMA_ALTITUDE_M = 4.0
#: Paper Table 1: std of each of the aircraft's Euler-angle estimates, sigma_theta (3 deg) [rad].
SIGMA_EULER_RAD = math.radians(3.0)


class NavigationPose(NamedTuple):
    """An aircraft pose as its navigation reports it: NED position [m] and 3-2-1 Euler angles [rad].

    ``yaw_rad`` is wrapped to (-pi, pi].
    """

    north_m: float
    east_m: float
    down_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class NavigationNoiseConfig:
    """Standard deviations (paper Table 1), correlation time and seed of the navigation error.

    Attributes:
        sigma_position_m: std of the North and East position error, sigma_p [m].
        sigma_altitude_m: std of the altitude (down) error, sigma_a [m].
        sigma_euler_rad: std of each Euler-angle error (roll, pitch, yaw), sigma_theta [rad].
        correlation_time_s: Gauss-Markov correlation time tau [s]; 0 = white. The default 0.3 s makes
            consecutive 1 Hz samples (the planner's Ts) nearly independent (correlation e^-3.3 = 0.04).
        seed: base seed; each aircraft draws from its own stream derived from (seed, aircraft_index).
    """

    sigma_position_m: float = SIGMA_POSITION_M
    sigma_altitude_m: float = SIGMA_ALTITUDE_M
    sigma_euler_rad: float = SIGMA_EULER_RAD
    correlation_time_s: float = 0.3
    seed: int = 0

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(self.sigma_position_m >= 0.0, "sigma_position_m must be >= 0")
        require(self.sigma_altitude_m >= 0.0, "sigma_altitude_m must be >= 0")
        require(self.sigma_euler_rad >= 0.0, "sigma_euler_rad must be >= 0")
        require(0.0 <= self.correlation_time_s <= 3600.0, "correlation_time_s must be in [0, 3600] s")

    @property
    def sigmas(self) -> tuple[float, float, float, float, float, float]:
        """Per-channel std (north, east, down [m], roll, pitch, yaw [rad])."""
        sp, se = self.sigma_position_m, self.sigma_euler_rad
        return (sp, sp, self.sigma_altitude_m, se, se, se)


class NavigationError:
    """The navigation error of aircraft ``aircraft_index`` (0-based), sampled on the world clock."""

    __slots__ = ("_e", "_pose", "_pose_state", "_rng", "_t_us", "aircraft_index", "config")

    def __init__(self, config: NavigationNoiseConfig, aircraft_index: int) -> None:
        require(aircraft_index >= 0, "aircraft_index must be >= 0")
        self.config = config
        self.aircraft_index = aircraft_index
        # A stream distinct from the cameras' and the gusts' (integer-seeded) for the same seed; a str
        # seed is hashed with SHA-512, so it is reproducible across runs and platforms.
        self._rng = random.Random(f"autopilot_sim.navigation/{config.seed}/{aircraft_index}")
        g = self._rng.gauss
        self._e = [s * g(0.0, 1.0) for s in config.sigmas]  # stationary start
        self._t_us = 0
        self._pose: NavigationPose | None = None
        self._pose_state: AircraftState | None = None

    def error_at(self, time_us: int) -> tuple[float, ...]:
        """Error (north, east, down [m], roll, pitch, yaw [rad]) at world time ``time_us`` [us].

        Times must not decrease; a query at the instant of the previous one returns the same sample.
        """
        dt_us = time_us - self._t_us
        if dt_us < 0:
            raise ValueError(f"navigation error queried back in time ({time_us} < {self._t_us} us)")
        if dt_us > 0:
            tau = self.config.correlation_time_s
            a = math.exp(-dt_us * 1e-6 / tau) if tau > 0.0 else 0.0
            b = math.sqrt(1.0 - a * a)
            g = self._rng.gauss
            self._e = [a * e + b * s * g(0.0, 1.0) for e, s in zip(self._e, self.config.sigmas, strict=True)]
            self._t_us = time_us
            self._pose = None
        return tuple(self._e)

    def pose(self, state: AircraftState, time_us: int) -> NavigationPose:
        """The reported pose of ``state`` at world time ``time_us`` (truth + the error of that instant)."""
        if self._pose is not None and time_us == self._t_us and state is self._pose_state:
            return self._pose
        en, ee, ed, er, ep, ey = self.error_at(time_us)
        yaw = state.yaw_rad + ey
        if yaw > math.pi:
            yaw -= 2.0 * math.pi
        elif yaw <= -math.pi:
            yaw += 2.0 * math.pi
        pose = NavigationPose(
            state.north_m + en,
            state.east_m + ee,
            state.down_m + ed,
            state.roll_rad + er,
            state.pitch_rad + ep,
            yaw,
        )
        self._pose, self._pose_state = pose, state
        return pose


def true_pose(state: AircraftState) -> NavigationPose:
    """The exact pose of ``state`` (what is reported with navigation noise off)."""
    return NavigationPose(
        state.north_m, state.east_m, state.down_m, state.roll_rad, state.pitch_rad, state.yaw_rad
    )
