"""Local NED <-> geodetic conversion about the run's origin, via pymap3d.

pymap3d's exact transform costs ~0.3 ms per point in pure Python, too slow for 10 Hz telemetry of
several aircraft at 50x real time. :class:`LocalGeodetic` therefore fits, once per run, a quadratic
polynomial in (north, east, down) to pymap3d's own ``ned2geodetic`` over +-4 km horizontally and
-1000..+100 m vertically (fit residual about 1 mm, tested against pymap3d), and falls back to pymap3d
itself outside that box.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from autopilot_sim._validate import require, require_finite_fields

__all__ = ["DEFAULT_ORIGIN", "LocalGeodetic", "Origin"]

_FIT_HALF_WIDTH_M = 4000.0
_FIT_DOWN_MIN_M = -1000.0
_FIT_DOWN_MAX_M = 100.0


@dataclass(frozen=True, slots=True)
class Origin:
    """The world origin: WGS-84 latitude/longitude [deg] and altitude above mean sea level [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(-89.0 <= self.lat_deg <= 89.0, f"origin latitude {self.lat_deg} outside [-89, 89] deg")
        require(-180.0 <= self.lon_deg <= 180.0, f"origin longitude {self.lon_deg} outside [-180, 180] deg")
        require(-500.0 <= self.alt_m <= 9000.0, f"origin altitude {self.alt_m} outside [-500, 9000] m")


#: Camp Roberts, California (docs/INTERFACES.md section 1).
DEFAULT_ORIGIN = Origin(35.7185, -120.7623, 250.0)


def _features(n: float, e: float, d: float) -> tuple[float, ...]:
    return (1.0, n, e, d, n * n, n * e, n * d, e * e, e * d, d * d)


@functools.lru_cache(maxsize=16)
def _fit(origin: Origin) -> list[tuple[float, ...]]:
    """Quadratic coefficients (lat, lon, alt offsets) fitted to pymap3d about ``origin`` (cached)."""
    grid = np.linspace(-_FIT_HALF_WIDTH_M, _FIT_HALF_WIDTH_M, 17)
    downs = np.linspace(_FIT_DOWN_MIN_M, _FIT_DOWN_MAX_M, 6)
    pts = np.array(list(itertools.product(grid, grid, downs)))
    lat, lon, alt = pymap3d.ned2geodetic(
        pts[:, 0], pts[:, 1], pts[:, 2], origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    n, e, d = pts[:, 0], pts[:, 1], pts[:, 2]
    feats = np.stack([np.ones_like(n), n, e, d, n * n, n * e, n * d, e * e, e * d, d * d], axis=1)
    coef: list[tuple[float, ...]] = []
    for values, base in ((lat, origin.lat_deg), (lon, origin.lon_deg), (alt, origin.alt_m)):
        c, *_ = np.linalg.lstsq(feats, np.asarray(values) - base, rcond=None)
        coef.append(tuple(float(x) for x in c))
    return coef


class LocalGeodetic:
    """Fast NED [m] -> (lat [deg], lon [deg], alt AMSL [m]) about ``origin`` (pymap3d-fitted)."""

    def __init__(self, origin: Origin) -> None:
        self.origin = origin
        self._coef = _fit(origin)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Local NED [m] of a WGS-84 point (alt AMSL [m]); pymap3d's exact transform (commands, not
        telemetry: rare enough)."""
        o = self.origin
        n, e, d = pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, o.lat_deg, o.lon_deg, o.alt_m)
        return float(n), float(e), float(d)

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """WGS-84 (lat [deg], lon [deg], alt AMSL [m]) of a local NED point."""
        o = self.origin
        if (
            abs(north_m) > _FIT_HALF_WIDTH_M
            or abs(east_m) > _FIT_HALF_WIDTH_M
            or not _FIT_DOWN_MIN_M <= down_m <= _FIT_DOWN_MAX_M
        ):
            if not (math.isfinite(north_m) and math.isfinite(east_m) and math.isfinite(down_m)):
                return o.lat_deg, o.lon_deg, o.alt_m
            lat, lon, alt = pymap3d.ned2geodetic(north_m, east_m, down_m, o.lat_deg, o.lon_deg, o.alt_m)
            return float(lat), float(lon), float(alt)
        f = _features(north_m, east_m, down_m)
        cl, cn, ca = self._coef
        return o.lat_deg + _dot10(cl, f), o.lon_deg + _dot10(cn, f), o.alt_m + _dot10(ca, f)


def _dot10(c: tuple[float, ...], f: tuple[float, ...]) -> float:
    """c . f for the 10 quadratic features, written out (it runs for every position message)."""
    return (
        c[0] * f[0] + c[1] * f[1] + c[2] * f[2] + c[3] * f[3] + c[4] * f[4]
        + c[5] * f[5] + c[6] * f[6] + c[7] * f[7] + c[8] * f[8] + c[9] * f[9]
    )  # fmt: skip
