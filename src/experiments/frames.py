"""Reconciling the truth log's frame (NED about the emulator origin) with the run log's (ENU about the
daemon origin).

By INTERFACES.md s.1 both origins are normally the same point (the daemon takes the first aircraft's
HOME_POSITION, which is the emulator's world origin); then ENU = (east, north, -down) exactly. When a
user gives the daemon a different origin, points are carried through geodetic coordinates with
pymap3d (no hand-written geodesy, docs/DESIGN.md section 2). :func:`check_origins` refuses origins
further apart than a tolerance unless the caller allows the conversion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pymap3d

from experiments.errors import FrameMismatchError
from experiments.logs import Origin

__all__ = ["OriginCheck", "check_origins", "ned_to_enu"]

FloatArray = npt.NDArray[np.float64]

#: Origins closer than this (horizontal and vertical) are the same frame.
SAME_ORIGIN_TOLERANCE_M = 0.01


@dataclass(frozen=True, slots=True)
class OriginCheck:
    """Offset of the daemon's origin from the emulator's, in the emulator's ENU frame [m]."""

    offset_enu_m: tuple[float, float, float]

    @property
    def distance_m(self) -> float:
        return math.sqrt(sum(v * v for v in self.offset_enu_m))

    @property
    def same(self) -> bool:
        return self.distance_m <= SAME_ORIGIN_TOLERANCE_M


def check_origins(
    truth: Origin, daemon: Origin, max_offset_m: float = SAME_ORIGIN_TOLERANCE_M
) -> OriginCheck:
    """Compare the two origins; raise FrameMismatchError if they are more than ``max_offset_m`` apart."""
    check = OriginCheck(_offset(truth, daemon))
    if check.distance_m > max_offset_m:
        raise FrameMismatchError(
            f"the daemon's origin {daemon} is {check.distance_m:.2f} m from the emulator's {truth} "
            f"(tolerance {max_offset_m} m)"
        )
    return check


def ned_to_enu(
    north_m: npt.ArrayLike,
    east_m: npt.ArrayLike,
    down_m: npt.ArrayLike,
    truth: Origin,
    daemon: Origin,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Points given NED about ``truth`` expressed ENU about ``daemon`` [m] (arrays of equal shape)."""
    n = np.asarray(north_m, dtype=np.float64)
    e = np.asarray(east_m, dtype=np.float64)
    d = np.asarray(down_m, dtype=np.float64)
    if OriginCheck(_offset(truth, daemon)).same:
        return e.copy(), n.copy(), -d
    lat, lon, alt = pymap3d.ned2geodetic(n, e, d, truth.lat_deg, truth.lon_deg, truth.alt_m)
    ee, nn, uu = pymap3d.geodetic2enu(lat, lon, alt, daemon.lat_deg, daemon.lon_deg, daemon.alt_m)
    return (np.asarray(ee, dtype=np.float64), np.asarray(nn, dtype=np.float64),
            np.asarray(uu, dtype=np.float64))


def _offset(truth: Origin, daemon: Origin) -> tuple[float, float, float]:
    e, n, u = pymap3d.geodetic2enu(
        daemon.lat_deg, daemon.lon_deg, daemon.alt_m, truth.lat_deg, truth.lon_deg, truth.alt_m
    )
    return float(e), float(n), float(u)
