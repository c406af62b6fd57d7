"""Signals passed between the emulator's blocks, with units and frames on every field.

Frames: the emulator's truth is kept in a local North-East-Down frame (metres) about the run's origin,
as is usual for flight dynamics (Beard & McLain); MAVLink conversion to lat/lon happens only in the
vehicle endpoint. Euler angles are 3-2-1 (yaw, pitch, roll), aerospace convention: yaw from North,
clockwise positive; positive roll = right wing down. Angles in radians, times in seconds of
simulation time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "AircraftState",
    "Detection",
    "LoopTargets",
    "TargetState",
]


@dataclass(frozen=True, slots=True)
class AircraftState:
    """True state of one aircraft at ``time_s``.

    Attributes:
        time_s: simulation time [s].
        north_m, east_m, down_m: position in the local NED frame [m] (altitude above origin = -down_m).
        v_north_mps, v_east_mps, v_down_mps: inertial (ground) velocity, NED [m/s].
        u_mps, v_mps, w_mps: body-frame velocity relative to the air mass [m/s].
        roll_rad, pitch_rad, yaw_rad: 3-2-1 Euler angles (NED, aerospace convention) [rad].
        p_radps, q_radps, r_radps: body angular rates [rad/s].
        airspeed_mps: true airspeed [m/s].
        alpha_rad, beta_rad: angle of attack and sideslip [rad].
        throttle: throttle command in force, 0..1.
    """

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    v_north_mps: float
    v_east_mps: float
    v_down_mps: float
    u_mps: float
    v_mps: float
    w_mps: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_radps: float
    q_radps: float
    r_radps: float
    airspeed_mps: float
    alpha_rad: float
    beta_rad: float
    throttle: float

    @property
    def altitude_m(self) -> float:
        """Height above the origin's ground plane [m]."""
        return -self.down_m

    @property
    def course_rad(self) -> float:
        """Course over ground, from North clockwise [rad]."""
        return math.atan2(self.v_east_mps, self.v_north_mps)

    @property
    def groundspeed_mps(self) -> float:
        """Horizontal ground speed [m/s]."""
        return math.hypot(self.v_north_mps, self.v_east_mps)


@dataclass(frozen=True, slots=True)
class LoopTargets:
    """What the autopilot's loops track this instant; produced by the flight mode logic.

    Lateral: exactly one of ``roll_rad`` (forced roll, e.g. GUIDED attitude target) or ``course_rad``
    (course hold, e.g. from loiter guidance) is set. Longitudinal: ``pitch_rad`` forces pitch (else
    the altitude loop computes it from ``altitude_m``); ``throttle`` forces throttle (else the airspeed
    loop computes it from ``airspeed_mps``).

    Attributes:
        roll_rad: forced roll angle [rad] (clamped to the roll limit by the autopilot), or None.
        course_rad: commanded course from North clockwise [rad], or None.
        altitude_m: commanded altitude above the origin [m].
        airspeed_mps: commanded airspeed [m/s].
        pitch_rad: forced pitch angle [rad], or None.
        throttle: forced throttle 0..1, or None.
        roll_feedforward_rad: roll feed-forward added to the course loop's output (orbit curvature).
    """

    roll_rad: float | None
    course_rad: float | None
    altitude_m: float
    airspeed_mps: float
    pitch_rad: float | None = None
    throttle: float | None = None
    roll_feedforward_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class TargetState:
    """True state of the ground vehicle (on the ground plane, down = 0).

    Attributes:
        time_s: simulation time [s].
        north_m, east_m: position, local NED [m].
        v_north_mps, v_east_mps: velocity [m/s].
        a_north_mps2, a_east_mps2: acceleration applied over the last step [m/s^2].
    """

    time_s: float
    north_m: float
    east_m: float
    v_north_mps: float
    v_east_mps: float
    a_north_mps2: float = 0.0
    a_east_mps2: float = 0.0


@dataclass(frozen=True, slots=True)
class Detection:
    """One camera geolocation of the target, as the camera computes it, plus its true error.

    The measurement comes from intersecting the camera's line of sight with the ground plane using
    the aircraft's NOISY position, altitude and Euler angles (paper eq. 6); the noise enters through
    the geometry.

    Attributes:
        time_s: simulation time of the measurement [s].
        aircraft_index: index of the aircraft carrying the camera (0-based).
        north_m, east_m, down_m: measured target position, local NED [m].
        error_north_m, error_east_m: measured minus true target position [m] (truth log only).
        range_m: true 3-D distance from the camera to the target [m].
    """

    time_s: float
    aircraft_index: int
    north_m: float
    east_m: float
    down_m: float
    error_north_m: float
    error_east_m: float
    range_m: float
