"""The one place where MAVLink's frames meet the planner's (docs/DESIGN.md section 2).

MAVLink: positions geodetic (lat/lon degE7, altitude AMSL mm) or NED; yaw from North, clockwise
positive; positive roll = right wing down = right turn. Planner (paper, eq. 2-8): East-North-Up [m]
about the run's origin; heading psi from East, counter-clockwise positive; roll phi positive for a left
(counter-clockwise) turn. Hence::

    psi_paper = pi/2 - yaw_mav        phi_paper = -roll_mav        u_paper = -roll_cmd_mav

Geodetic <-> ENU goes through pymap3d. Nothing else in gcs converts frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import NDArray

__all__ = [
    "GeodeticOrigin",
    "LocalFrame",
    "enu_accel_to_ned",
    "mav_roll_from_paper",
    "mav_yaw_from_paper",
    "paper_heading_from_mav_yaw",
    "paper_roll_from_mav",
    "quaternion_from_euler",
    "unwrap_angle",
    "wrap_pi",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GeodeticOrigin:
    """Origin of the run's local frame: WGS-84 latitude/longitude [deg] and altitude AMSL [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.lat_deg, self.lon_deg, self.alt_m)):
            raise ValueError("origin must be finite")
        if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"origin lat/lon out of range: {self.lat_deg}, {self.lon_deg}")

    def as_dict(self) -> dict[str, float]:
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "alt_m": self.alt_m}


class LocalFrame:
    """East-North-Up [m] about a geodetic origin (WGS-84, via pymap3d)."""

    def __init__(self, origin: GeodeticOrigin) -> None:
        self.origin = origin

    def enu_from_geodetic(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(east, north, up) [m] of a point given in degrees and metres AMSL."""
        o = self.origin
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, o.lat_deg, o.lon_deg, o.alt_m)
        return float(e), float(n), float(u)

    def geodetic_from_enu(self, east_m: float, north_m: float, up_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of a local ENU point."""
        o = self.origin
        lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, o.lat_deg, o.lon_deg, o.alt_m)
        return float(lat), float(lon), float(alt)

    def enu_from_global_position_int(
        self, lat_e7: int, lon_e7: int, alt_mm: int
    ) -> tuple[float, float, float]:
        """ENU of a GLOBAL_POSITION_INT's (lat, lon degE7; alt mm AMSL)."""
        return self.enu_from_geodetic(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)


def wrap_pi(angle_rad: float) -> float:
    """The angle wrapped into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def unwrap_angle(previous_rad: float | None, new_rad: float) -> float:
    """``new_rad`` shifted by a multiple of 2 pi to lie within pi of ``previous_rad``.

    Keeps the heading continuous from tick to tick so the estimator (eq. 11) never sees a 2 pi jump.
    """
    if previous_rad is None or not math.isfinite(previous_rad):
        return new_rad
    return previous_rad + wrap_pi(new_rad - previous_rad)


def paper_heading_from_mav_yaw(yaw_mav_rad: float) -> float:
    """psi (from East, CCW) of a MAVLink yaw (from North, CW), wrapped to [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - yaw_mav_rad)


def mav_yaw_from_paper(psi_rad: float) -> float:
    """MAVLink yaw (from North, CW) of a paper heading psi, wrapped to [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - psi_rad)


def paper_roll_from_mav(roll_mav_rad: float) -> float:
    """phi (positive = left turn) of a MAVLink roll (positive = right wing down). Also u from a command."""
    return -roll_mav_rad


def mav_roll_from_paper(phi_rad: float) -> float:
    """MAVLink roll (command) of a paper roll phi (command u)."""
    return -phi_rad


def enu_accel_to_ned(accel_en_mps2: FloatArray) -> tuple[float, float]:
    """(north, east) components of an East-North vector (e.g. the worst-case target acceleration)."""
    a = np.asarray(accel_en_mps2, dtype=np.float64)
    return float(a[1]), float(a[0])


def quaternion_from_euler(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """MAVLink attitude quaternion (w, x, y, z) of 3-2-1 Euler angles in the NED/FRD convention."""
    cr, sr = math.cos(roll_rad / 2.0), math.sin(roll_rad / 2.0)
    cp, sp = math.cos(pitch_rad / 2.0), math.sin(pitch_rad / 2.0)
    cy, sy = math.cos(yaw_rad / 2.0), math.sin(yaw_rad / 2.0)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
