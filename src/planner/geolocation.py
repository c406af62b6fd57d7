"""Camera geolocation: the exact flat-earth geometry, its error covariance P_j (eq. 6) and the BLUE
fusion of several cameras (eq. 7).

Frames and conventions:

- Positions are in the run's local East-North-Up frame [m]; the ground is the plane
  ``up = ground_height_m`` (the paper's h_0, zero by default).
- Aircraft attitudes are the 3-2-1 Euler angles ``(roll, pitch, yaw)`` [rad] of the body
  (Forward-Right-Down) frame with respect to North-East-Down, i.e. the MAVLink/aerospace
  convention (yaw from North, clockwise; positive roll = right wing down). The paper's planner
  angles convert as ``roll_ned = -phi`` and ``yaw_ned = pi/2 - psi`` (docs/DESIGN.md section 2).
- A line of sight is expressed in the body frame: the gimbal angles relative to the body are
  taken as exact, so the camera's attitude error is the aircraft's attitude error (paper, 0.2.3).

The geolocation of eq. (6) is ``o_hat = s_hat + r_hat T(theta_hat) u``: the line of sight from
the (noisy) aircraft position ``s_hat`` rotated by the (noisy) attitude ``theta_hat`` and
intersected with the ground plane. Its first-order error covariance (Barber, Redding, McLain, Beard &
Taylor 2006; Beard & McLain ch. 13) has three independent contributions::

    P = sigma_p^2 I_2                                  (GPS North/East error, added directly)
      + sigma_a^2 (l_h / l_d)(l_h / l_d)^T             (altitude error scales the ground range)
      + J_w G Sigma_theta G^T J_w^T                    (attitude error rotates the line of sight)

where ``l = (l_h, l_d)`` is the line of sight (horizontal part, downward part), ``G`` maps the
Euler-angle errors to a small rotation vector and ``J_w`` is the sensitivity of the ground
intersection to that rotation. In level flight (pitch 0) ``G G^T = I`` and this reduces to the
closed form of Barber et al. 2006: variance ``sigma_theta^2 rho^4 / h^2`` along the range and
``sigma_theta^2 rho^2`` across it, with ``rho^2 = r^2 + h^2``.

Accuracy: the first-order model is what the paper uses and what the planner and the simulation use.
It underestimates the along-range variance where the line of sight is shallow (long range at low
altitude), because the ground range h cot(elevation) is strongly convex in the elevation error there;
``geolocation_covariance_quadrature`` (Gauss-Hermite quadrature of the exact geometry) does not. Both
against a Monte Carlo: docs/SOLVER.md, "Geolocation covariance accuracy" (tests/planner/test_geolocation.py).
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import InvalidMeasurementError
from planner.params import GeolocationNoise

__all__ = [
    "body_line_of_sight",
    "camera_geolocation_covariance",
    "euler_321_to_dcm",
    "fuse_geolocations",
    "geolocate_flat_earth",
    "geolocation_covariance_quadrature",
]

FloatArray = NDArray[np.float64]

#: a covariance is rejected when its condition number exceeds this (numerically singular).
_MAX_CONDITION_NUMBER = 1e12


def euler_321_to_dcm(attitude_ned_rad: ArrayLike) -> FloatArray:
    """Rotation matrix R_nb (body FRD -> NED) of 3-2-1 Euler angles ``(roll, pitch, yaw)`` [rad].

    Accepts (..., 3) and returns (..., 3, 3): ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
    """
    att = np.asarray(attitude_ned_rad, dtype=np.float64)
    if att.shape[-1:] != (3,):
        raise InvalidMeasurementError(f"attitude must have shape (..., 3), got {att.shape}")
    cr, sr = np.cos(att[..., 0]), np.sin(att[..., 0])
    cp, sp = np.cos(att[..., 1]), np.sin(att[..., 1])
    cy, sy = np.cos(att[..., 2]), np.sin(att[..., 2])
    r = np.empty((*att.shape[:-1], 3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def _enu_to_ned(v: FloatArray) -> FloatArray:
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def body_line_of_sight(
    aircraft_position_enu_m: ArrayLike,
    aircraft_attitude_ned_rad: ArrayLike,
    target_position_enu_m: ArrayLike,
) -> FloatArray:
    """Unit line of sight from the aircraft to the target in the body (FRD) frame.

    This is what a gimbal that keeps the target centred reports (``u`` of eq. 6 rotated into the
    body frame by the exactly known gimbal angles). Broadcasts over leading dimensions.

    Args:
        aircraft_position_enu_m: (..., 3) aircraft position, East-North-Up [m].
        aircraft_attitude_ned_rad: (..., 3) aircraft (roll, pitch, yaw) w.r.t. NED [rad].
        target_position_enu_m: (..., 3) target position, East-North-Up [m].
    """
    s = np.asarray(aircraft_position_enu_m, dtype=np.float64)
    o = np.asarray(target_position_enu_m, dtype=np.float64)
    los_ned = _enu_to_ned(o - s)
    los_ned = los_ned / np.linalg.norm(los_ned, axis=-1, keepdims=True)
    r_nb = euler_321_to_dcm(aircraft_attitude_ned_rad)
    # body = R_nb^T ned
    los_body: FloatArray = np.einsum("...ji,...j->...i", r_nb, los_ned)
    return los_body


def geolocate_flat_earth(
    aircraft_position_enu_m: ArrayLike,
    aircraft_attitude_ned_rad: ArrayLike,
    line_of_sight_body_frd: ArrayLike,
    ground_height_m: float = 0.0,
) -> FloatArray:
    """Exact flat-earth geolocation (eq. 6): intersect the line of sight with the ground plane.

    ``o = s + r u`` with ``u = R_nb(attitude) u_body`` in ENU and ``r = (h_0 - s_up) / u_up``.
    Broadcasts over leading dimensions, so a Monte Carlo can pass arrays of noisy inputs.

    Args:
        aircraft_position_enu_m: (..., 3) (estimated) aircraft position, East-North-Up [m].
        aircraft_attitude_ned_rad: (..., 3) (estimated) aircraft (roll, pitch, yaw) w.r.t. NED [rad].
        line_of_sight_body_frd: (..., 3) line of sight in the body frame (any positive length).
        ground_height_m: height h_0 of the ground plane in the ENU frame [m].

    Returns:
        (..., 2) East-North ground point [m]; nan where the ray does not point below the horizon
        or the aircraft is not above the ground.
    """
    s = np.asarray(aircraft_position_enu_m, dtype=np.float64)
    r_nb = euler_321_to_dcm(aircraft_attitude_ned_rad)
    u_body = np.asarray(line_of_sight_body_frd, dtype=np.float64)
    u_ned = np.einsum("...ij,...j->...i", r_nb, u_body)
    down = u_ned[..., 2]
    height = s[..., 2] - ground_height_m
    hits = (down > 0.0) & (height > 0.0)
    scale = np.where(hits, height / np.where(hits, down, 1.0), np.nan)
    east = s[..., 0] + scale * u_ned[..., 1]
    north = s[..., 1] + scale * u_ned[..., 0]
    return np.stack([east, north], axis=-1)


def camera_geolocation_covariance(
    aircraft_position_enu_m: ArrayLike,
    target_position_en_m: ArrayLike,
    noise: GeolocationNoise,
    *,
    aircraft_attitude_ned_rad: ArrayLike | None = None,
    ground_height_m: float = 0.0,
) -> FloatArray:
    """First-order covariance P_j [m^2] of one camera's East-North geolocation error (eq. 6).

    ``P = sigma_p^2 I + sigma_a^2 (l_h/l_d)(l_h/l_d)^T + J_w G Sigma_theta G^T J_w^T`` (module
    docstring; Barber et al. 2006). It grows like rho^4 / h^2 along
    the viewing direction and like rho^2 across it, and is circular (sigma_p^2 + sigma_theta^2 h^2)
    directly overhead.

    Args:
        aircraft_position_enu_m: (3,) aircraft position, East-North-Up [m]; must be above the ground.
        target_position_en_m: (2,) target ground position, East-North [m].
        noise: standard deviations of eq. (6) (Table 1).
        aircraft_attitude_ned_rad: optional (3,) aircraft (roll, pitch, yaw) w.r.t. NED [rad]. Only
            the pitch (and, when pitched, the yaw) changes the result; None means level flight, the
            paper's assumption.
        ground_height_m: height h_0 of the ground plane [m].

    Returns:
        (2, 2) symmetric positive-definite covariance in East-North coordinates [m^2].

    Raises:
        InvalidMeasurementError: wrong shapes, non-finite input, or aircraft not above the ground.
    """
    s = np.asarray(aircraft_position_enu_m, dtype=np.float64)
    t = np.asarray(target_position_en_m, dtype=np.float64)
    if s.shape != (3,) or t.shape != (2,):
        raise InvalidMeasurementError(
            f"expected aircraft position (3,) and target position (2,), got {s.shape} and {t.shape}"
        )
    att = (
        np.zeros(3)
        if aircraft_attitude_ned_rad is None
        else np.asarray(aircraft_attitude_ned_rad, dtype=np.float64)
    )
    if att.shape != (3,):
        raise InvalidMeasurementError(f"aircraft attitude must have shape (3,), got {att.shape}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(t)) and np.all(np.isfinite(att))):
        raise InvalidMeasurementError("geolocation geometry contains non-finite values")
    height = float(s[2] - ground_height_m)
    if height <= 0.0:
        raise InvalidMeasurementError(f"aircraft must be above the ground plane, height = {height} m")

    # Everything below is in NED (North, East, Down); converted to East-North at the end.
    los = np.array([t[1] - s[1], t[0] - s[0], height])  # aircraft -> target, l_d = height
    horizontal = los[:2]
    # Sensitivity of the ground point s_h + h l_h / l_d to the line of sight l ...
    d_ground_d_los = (height / los[2] ** 2) * np.hstack([los[2] * np.eye(2), -horizontal[:, None]])
    # ... and of the line of sight to a small rotation w of the attitude: dl = w x l = -[l]x w.
    cross_l = np.array([[0.0, -los[2], los[1]], [los[2], 0.0, -los[0]], [-los[1], los[0], 0.0]])
    j_rot = d_ground_d_los @ (-cross_l)
    # Euler-angle errors (d_roll, d_pitch, d_yaw) -> rotation vector in NED (3-2-1 sequence):
    # w = d_yaw e3 + d_pitch Rz(yaw) e2 + d_roll Rz(yaw) Ry(pitch) e1.
    _, pitch, yaw = att
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    g_euler = np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])
    j_euler = j_rot @ g_euler
    range_ratio = horizontal / los[2]
    p_ned = (
        noise.sigma_position_m**2 * np.eye(2)
        + noise.sigma_altitude_m**2 * np.outer(range_ratio, range_ratio)
        + noise.sigma_euler_rad**2 * (j_euler @ j_euler.T)
    )
    swap = np.array([[0.0, 1.0], [1.0, 0.0]])
    p_en: FloatArray = swap @ p_ned @ swap
    return 0.5 * (p_en + p_en.T)


def geolocation_covariance_quadrature(
    aircraft_position_enu_m: ArrayLike,
    target_position_en_m: ArrayLike,
    noise: GeolocationNoise,
    *,
    aircraft_attitude_ned_rad: ArrayLike | None = None,
    ground_height_m: float = 0.0,
    points_per_axis: int = 5,
) -> FloatArray:
    """Covariance [m^2] of one camera's East-North geolocation error through the exact geometry.

    The Gaussian altitude and Euler-angle errors of eq. (6) are propagated through
    ``geolocate_flat_earth`` by tensor Gauss-Hermite quadrature (``points_per_axis ** 4`` nodes);
    the North/East GPS error enters linearly and is added as ``sigma_p^2 I``. The result is the
    covariance about the (biased) mean. Same arguments and frames as
    ``camera_geolocation_covariance``.

    Raises:
        InvalidMeasurementError: as ``camera_geolocation_covariance``, and when a quadrature node's
            line of sight does not reach the ground (geometry too shallow for this noise).
    """
    s = np.asarray(aircraft_position_enu_m, dtype=np.float64)
    t = np.asarray(target_position_en_m, dtype=np.float64)
    # validates shapes, finiteness and height exactly like the first-order model
    camera_geolocation_covariance(
        s, t, noise, aircraft_attitude_ned_rad=aircraft_attitude_ned_rad, ground_height_m=ground_height_m
    )
    if points_per_axis < 1:
        raise InvalidMeasurementError("points_per_axis must be >= 1")
    att = (
        np.zeros(3)
        if aircraft_attitude_ned_rad is None
        else np.asarray(aircraft_attitude_ned_rad, dtype=np.float64)
    )
    nodes, weights = np.polynomial.hermite_e.hermegauss(points_per_axis)  # probabilists' weight
    weights = weights / weights.sum()
    grid = np.array(list(itertools.product(nodes, repeat=4)))  # (d_alt, d_roll, d_pitch, d_yaw)
    grid_weights = np.prod(np.array(list(itertools.product(weights, repeat=4))), axis=1)
    target_enu = np.array([t[0], t[1], ground_height_m])
    los_body = body_line_of_sight(s, att, target_enu)
    positions = np.tile(s, (len(grid), 1))
    positions[:, 2] += noise.sigma_altitude_m * grid[:, 0]
    attitudes = att + noise.sigma_euler_rad * grid[:, 1:]
    points = geolocate_flat_earth(
        positions, attitudes, np.broadcast_to(los_body, positions.shape), ground_height_m
    )
    if not np.all(np.isfinite(points)):
        raise InvalidMeasurementError("a perturbed line of sight misses the ground: geometry too shallow")
    mean = grid_weights @ points
    centred = points - mean
    cov: FloatArray = (centred.T * grid_weights) @ centred + noise.sigma_position_m**2 * np.eye(2)
    return 0.5 * (cov + cov.T)


def fuse_geolocations(positions_en_m: ArrayLike, covariances_m2: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Best linear unbiased fusion of M >= 1 independent geolocations (eq. 7).

    ``P = (sum_j P_j^-1)^-1`` and ``y_g = P sum_j P_j^-1 p_j``.

    Args:
        positions_en_m: (M, 2) geolocations p_hat^(j), East-North [m].
        covariances_m2: (M, 2, 2) their covariances P_j (in practice the estimates P_hat_j) [m^2].

    Returns:
        (y_g, P): the fused (2,) position [m] and its (2, 2) covariance [m^2].

    Raises:
        InvalidMeasurementError: wrong shapes, M = 0, non-finite values, or a covariance that is
            not symmetric positive definite (numerically singular included).
    """
    p = np.asarray(positions_en_m, dtype=np.float64)
    c = np.asarray(covariances_m2, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
        raise InvalidMeasurementError(f"positions must have shape (M, 2) with M >= 1, got {p.shape}")
    if c.shape != (p.shape[0], 2, 2):
        raise InvalidMeasurementError(f"covariances must have shape ({p.shape[0]}, 2, 2), got {c.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(c))):
        raise InvalidMeasurementError("geolocations or covariances contain non-finite values")
    scale = np.abs(c).max(axis=(1, 2))
    if np.any(scale <= 0.0) or np.any(np.abs(c - np.swapaxes(c, 1, 2)).max(axis=(1, 2)) > 1e-9 * scale):
        raise InvalidMeasurementError("covariances must be symmetric and non-zero")
    eig = np.linalg.eigvalsh(c)
    if np.any(eig[:, 0] <= scale / _MAX_CONDITION_NUMBER):
        raise InvalidMeasurementError("a covariance is singular or not positive definite")
    information = np.linalg.inv(c)
    total_information = information.sum(axis=0)
    fused_cov = np.linalg.inv(total_information)
    fused_cov = 0.5 * (fused_cov + fused_cov.T)
    fused_pos: FloatArray = fused_cov @ np.einsum("mij,mj->i", information, p)
    return fused_pos, fused_cov
