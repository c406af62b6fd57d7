"""Orbit (loiter) guidance: the vector-field orbit follower of Beard & McLain, ch. 10.2.

Frames: local NED [m]; course chi and the returned course command measured from North, clockwise
positive [rad]; ``clockwise`` means clockwise seen from above (a right-hand, positive-roll turn).

The commanded course (B&M eq. 10.13, written here for NED)

    chi_c = gamma + lambda * (pi/2 + atan(k_orbit * (d - R) / R)),

with gamma the bearing of the aircraft from the centre (unwrapped to within pi of the current course),
d the horizontal distance to the centre, R the radius and lambda = +1 clockwise / -1 counter-clockwise,
turns the aircraft onto the circle from any position; on the circle it is the tangent. The roll
feed-forward is the coordinated-turn bank for the circle's curvature at the current groundspeed,
``lambda * atan(Vg^2 / (g R cos(chi - psi)))`` (B&M ch. 10, wind-corrected), faded out away from the
circle so that it never fights the vector field.
"""

from __future__ import annotations

import math

from autopilot_sim.messages import AircraftState, LoopTargets

__all__ = ["GRAVITY_MPS2", "orbit_course_command", "orbit_loop_targets", "orbit_roll_feedforward", "wrap_pi"]

#: Gravitational acceleration used throughout the emulator [m/s^2] (B&M's value).
GRAVITY_MPS2 = 9.81

_TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi) [rad]."""
    return (angle_rad + math.pi) % _TWO_PI - math.pi


def orbit_course_command(
    north_m: float,
    east_m: float,
    course_rad: float,
    center_north_m: float,
    center_east_m: float,
    radius_m: float,
    clockwise: bool,
    k_orbit: float = 2.5,
) -> float:
    """Commanded course to converge to and follow a circle (B&M eq. 10.13) [rad, from North, CW].

    The result is unwrapped to within pi of ``course_rad`` so a course loop can use ``chi_c - chi``
    directly.
    """
    dn = north_m - center_north_m
    de = east_m - center_east_m
    d = math.hypot(dn, de)
    lam = 1.0 if clockwise else -1.0
    gamma = math.atan2(de, dn)
    gamma = course_rad + wrap_pi(gamma - course_rad)
    return gamma + lam * (0.5 * math.pi + math.atan(k_orbit * (d - radius_m) / radius_m))


def orbit_roll_feedforward(
    north_m: float,
    east_m: float,
    groundspeed_mps: float,
    course_rad: float,
    yaw_rad: float,
    center_north_m: float,
    center_east_m: float,
    radius_m: float,
    clockwise: bool,
) -> float:
    """Bank angle that holds the circle's curvature at the current groundspeed [rad, + = right].

    Faded linearly to zero as the distance from the circle grows to one radius.
    """
    d = math.hypot(north_m - center_north_m, east_m - center_east_m)
    weight = 1.0 - abs(d - radius_m) / radius_m
    if weight <= 0.0:
        return 0.0
    crab = max(math.cos(course_rad - yaw_rad), 0.5)
    lam = 1.0 if clockwise else -1.0
    return weight * lam * math.atan(groundspeed_mps**2 / (GRAVITY_MPS2 * radius_m * crab))


def orbit_loop_targets(
    state: AircraftState,
    center_north_m: float,
    center_east_m: float,
    radius_m: float,
    clockwise: bool,
    altitude_m: float,
    airspeed_mps: float,
    k_orbit: float = 2.5,
) -> LoopTargets:
    """LoopTargets that make the autopilot circle a centre (LOITER / CIRCLE / guided loiter).

    Args:
        state: current aircraft state (NED).
        center_north_m, center_east_m: circle centre, local NED [m].
        radius_m: circle radius [m] (> 0).
        clockwise: True for a clockwise orbit seen from above (right turn).
        altitude_m: altitude to hold [m above origin].
        airspeed_mps: airspeed to hold [m/s].
        k_orbit: vector-field gain (dimensionless): larger converges more sharply onto the circle.

    Returns:
        Course-hold targets with the orbit's roll feed-forward.
    """
    if radius_m <= 0.0:
        raise ValueError(f"orbit radius must be positive, got {radius_m}")
    chi = state.course_rad
    chi_c = orbit_course_command(
        state.north_m, state.east_m, chi, center_north_m, center_east_m, radius_m, clockwise, k_orbit
    )
    ff = orbit_roll_feedforward(
        state.north_m,
        state.east_m,
        state.groundspeed_mps,
        chi,
        state.yaw_rad,
        center_north_m,
        center_east_m,
        radius_m,
        clockwise,
    )
    return LoopTargets(
        roll_rad=None,
        course_rad=chi_c,
        altitude_m=altitude_m,
        airspeed_mps=airspeed_mps,
        roll_feedforward_rad=ff,
    )
