"""Gimbaled camera: ideal target-centred pointing and flat-earth geolocation with the paper's noise.

The gimbal keeps the target in the centre of the image (paper 0.2, "kept in the center of the camera's
field of view by onboard software"), so the camera's line of sight (LOS) is the true direction from the
aircraft to the target. The camera knows that LOS in the body frame (gimbal angles are exact); it
geolocates the target (paper eq. 6, after Barber et al. 2006 and Beard & McLain ch. 13) by rotating
the LOS to NED with the aircraft's NOISY Euler angles and intersecting it with the ground plane
(down = 0) from the aircraft's NOISY position:

    l_b     = R_nb(theta)^T (p_target - p_aircraft) / r          (truth, r = 3-D range)
    l_hat   = R_nb(theta + n_theta) l_b,  n_theta ~ N(0, sigma_theta^2 I_3)   (roll, pitch, yaw)
    s_hat   = p_aircraft + n_s,  n_s ~ N(0, diag(sigma_p^2, sigma_p^2, sigma_a^2))   (N, E, D)
    o_hat   = s_hat + (-s_hat_down / l_hat_down) l_hat

Table 1: sigma_p = 2.5 m, sigma_a = 4 m, sigma_theta = 3 deg.

Where the noisy pose comes from: in the emulator (``autopilot_sim.world``) with navigation noise on
(the default), it is the aircraft's navigation estimate of that instant
(:class:`autopilot_sim.navigation.NavigationError`, passed as ``pose``), the same one its telemetry
reports, so detections and telemetry are consistent as on a real aircraft, and the camera adds no
error of its own (ideal gimbal: the paper takes the camera's attitude error to be the aircraft's).
Without a ``pose`` (navigation noise off, or this block used alone) the camera draws the n_s and
n_theta above itself, independently per frame, from :class:`CameraConfig`. The error is the outcome of that
geometry, not a draw from a covariance; its covariance is, to first order, the model of
Barber et al. 2006 (tested by Monte Carlo). Frames: NED about the origin, 3-2-1 Euler
angles, aerospace convention. Noise draws come from a seeded ``random.Random`` per camera.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.messages import AircraftState, Detection, TargetState
from autopilot_sim.navigation import SIGMA_ALTITUDE_M, SIGMA_EULER_RAD, SIGMA_POSITION_M, NavigationPose

__all__ = ["CameraConfig", "GimbalCamera", "geolocate", "rotation_body_to_ned"]


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Noise of the camera's geolocation inputs (paper eq. 6, Table 1) and its seed.

    The sigmas are used only when :meth:`GimbalCamera.measure` is not given the aircraft's
    navigation pose (see the module docstring).

    Attributes:
        sigma_position_m: std of the aircraft's North and East position estimate [m].
        sigma_altitude_m: std of the aircraft's altitude estimate [m].
        sigma_euler_rad: std of each of the Euler angles (roll, pitch, yaw) [rad].
        seed: base seed; each camera draws from its own stream derived from (seed, aircraft_index).
        max_range_m: detections beyond this true 3-D range are not produced [m].
    """

    sigma_position_m: float = SIGMA_POSITION_M
    sigma_altitude_m: float = SIGMA_ALTITUDE_M
    sigma_euler_rad: float = SIGMA_EULER_RAD
    seed: int = 0
    max_range_m: float = 1.0e4

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(self.sigma_position_m >= 0.0, "sigma_position_m must be >= 0")
        require(self.sigma_altitude_m >= 0.0, "sigma_altitude_m must be >= 0")
        require(self.sigma_euler_rad >= 0.0, "sigma_euler_rad must be >= 0")
        require(self.max_range_m > 0.0, "max_range_m must be positive")


def rotation_body_to_ned(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
    """R_nb = Rz(yaw) Ry(pitch) Rx(roll): body-frame vector -> NED (rows of the matrix)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        (cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy),
        (cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy),
        (-sp, sr * cp, cr * cp),
    )


def geolocate(
    north_m: float,
    east_m: float,
    down_m: float,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    los_body: tuple[float, float, float],
) -> tuple[float, float] | None:
    """Intersect a body-frame LOS with the ground plane (down = 0) from a camera pose.

    Returns the (north, east) ground point [m], or None if the LOS does not reach the ground
    (pointing at or above the horizon, or the camera at or below the ground).
    """
    r = rotation_body_to_ned(roll_rad, pitch_rad, yaw_rad)
    lx, ly, lz = los_body
    ln = r[0][0] * lx + r[0][1] * ly + r[0][2] * lz
    le = r[1][0] * lx + r[1][1] * ly + r[1][2] * lz
    ld = r[2][0] * lx + r[2][1] * ly + r[2][2] * lz
    if ld <= 1e-9 or down_m >= 0.0:
        return None
    t = -down_m / ld
    return north_m + t * ln, east_m + t * le


class GimbalCamera:
    """The camera of aircraft ``aircraft_index`` (0-based): one :meth:`measure` per frame."""

    __slots__ = ("_rng", "aircraft_index", "config")

    def __init__(self, config: CameraConfig, aircraft_index: int) -> None:
        require(aircraft_index >= 0, "aircraft_index must be >= 0")
        self.config = config
        self.aircraft_index = aircraft_index
        # A distinct, reproducible stream per (seed, camera).
        self._rng = random.Random(config.seed * 1_000_003 + 7919 * aircraft_index + 1)

    def measure(
        self,
        aircraft: AircraftState,
        target: TargetState,
        time_s: float | None = None,
        pose: NavigationPose | None = None,
    ) -> Detection | None:
        """Geolocate ``target`` from ``aircraft`` (truth states); None if no ground intersection.

        ``time_s`` defaults to the aircraft state's time. ``pose`` is the aircraft's noisy
        navigation pose of this instant (NED [m], Euler [rad]); None draws the pose noise from
        :class:`CameraConfig` instead.
        """
        dn = target.north_m - aircraft.north_m
        de = target.east_m - aircraft.east_m
        dd = 0.0 - aircraft.down_m
        rng_m = math.sqrt(dn * dn + de * de + dd * dd)
        if rng_m <= 1e-9 or rng_m > self.config.max_range_m:
            return None
        # Ideal gimbal: the true LOS, expressed in the body frame with the true attitude.
        r = rotation_body_to_ned(aircraft.roll_rad, aircraft.pitch_rad, aircraft.yaw_rad)
        ln, le, ld = dn / rng_m, de / rng_m, dd / rng_m
        los_b = (
            r[0][0] * ln + r[1][0] * le + r[2][0] * ld,
            r[0][1] * ln + r[1][1] * le + r[2][1] * ld,
            r[0][2] * ln + r[1][2] * le + r[2][2] * ld,
        )
        if pose is None:
            c = self.config
            g = self._rng.gauss
            pose = NavigationPose(
                aircraft.north_m + g(0.0, c.sigma_position_m),
                aircraft.east_m + g(0.0, c.sigma_position_m),
                aircraft.down_m + g(0.0, c.sigma_altitude_m),
                aircraft.roll_rad + g(0.0, c.sigma_euler_rad),
                aircraft.pitch_rad + g(0.0, c.sigma_euler_rad),
                aircraft.yaw_rad + g(0.0, c.sigma_euler_rad),
            )
        hit = geolocate(*pose, los_b)
        if hit is None:
            return None
        n_hat, e_hat = hit
        return Detection(
            time_s=aircraft.time_s if time_s is None else time_s,
            aircraft_index=self.aircraft_index,
            north_m=n_hat,
            east_m=e_hat,
            down_m=0.0,
            error_north_m=n_hat - target.north_m,
            error_east_m=e_hat - target.east_m,
            range_m=rng_m,
        )
