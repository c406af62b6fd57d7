"""Replay of a recorded drive (CSV or GPX), interpolated, with Table 1's limits enforced.

Input formats:

- CSV (``#`` lines are comments): a time column ``t`` (or ``t_s``, ``time_s``) [s], and either
  ``lat``, ``lon`` (or ``lat_deg``, ``lon_deg``) [deg, WGS-84] or ``east``, ``north`` (or
  ``east_m``, ``north_m``) [m, local].
- GPX 1.0/1.1: every ``trkpt`` (lat, lon attributes, ``time`` child in ISO 8601), read with the
  standard library's ``xml.etree``.

Geodetic points are converted to local NED with pymap3d about ``origin_lat_deg/lon_deg`` (default: the
first point). The log can be translated so that it starts at ``start_north_m/east_m``.

The log is resampled on a 0.1 s grid (linear interpolation of position), its velocity and
acceleration taken by central differences. The target then TRACKS that reference as a limited double
integrator: a = a_ref + k_p (p_ref - p) + k_d (v_ref - v) (critically damped, 1 rad/s), brought into
Table 1's set D each step (:mod:`autopilot_sim.target.limits`). A log within the limits is reproduced
closely; a log that violates them (GPS jumps, too fast) is followed as closely as the limits allow,
so every emitted state obeys them. After the end of the log the target brakes to rest and stays
(or, with ``loop``, restarts from the beginning). Frames: local NED [m].
"""

from __future__ import annotations

import bisect
import csv
import itertools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import pymap3d

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.errors import DriveLogError
from autopilot_sim.messages import TargetState
from autopilot_sim.target.limits import LimitedDoubleIntegrator, TargetLimits

__all__ = ["DriveLog", "ReplayConfig", "ReplayTarget", "load_drive_log"]

_GRID_S = 0.1
_KP = 1.0
_KD = 2.0


@dataclass(frozen=True, slots=True)
class DriveLog:
    """A recorded drive in the local frame: times [s] from 0, north and east [m]."""

    times_s: tuple[float, ...]
    north_m: tuple[float, ...]
    east_m: tuple[float, ...]


def _col(header: list[str], *names: str) -> int | None:
    low = [h.strip().lower() for h in header]
    for n in names:
        if n in low:
            return low.index(n)
    return None


def _parse_time(text: str) -> float:
    t = text.strip()
    if t.endswith("Z"):
        t = t[:-1] + "+00:00"
    return datetime.fromisoformat(t).timestamp()


def load_drive_log(
    path: str | Path, origin_lat_deg: float | None = None, origin_lon_deg: float | None = None
) -> DriveLog:
    """Read a CSV or GPX drive into the local NED frame (see module docstring).

    Raises:
        DriveLogError: unreadable file, missing columns, fewer than two points, or non-increasing time.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise DriveLogError(f"cannot read drive log {p}: {exc}") from exc
    times: list[float] = []
    a: list[float] = []
    b: list[float] = []
    geodetic = True
    if p.suffix.lower() == ".gpx":
        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise DriveLogError(f"malformed GPX {p}: {exc}") from exc
        for el in root.iter():
            if el.tag.rsplit("}", 1)[-1] != "trkpt":
                continue
            tnode = next((c for c in el if c.tag.rsplit("}", 1)[-1] == "time"), None)
            if tnode is None or tnode.text is None:
                raise DriveLogError(f"GPX point without time in {p}")
            try:
                times.append(_parse_time(tnode.text))
                a.append(float(el.attrib["lat"]))
                b.append(float(el.attrib["lon"]))
            except (KeyError, ValueError) as exc:
                raise DriveLogError(f"bad GPX point in {p}: {exc}") from exc
    else:
        rows = [
            r
            for r in csv.reader(line for line in text.splitlines() if not line.lstrip().startswith("#"))
            if r
        ]
        if not rows:
            raise DriveLogError(f"empty drive log {p}")
        header = rows[0]
        it = _col(header, "t", "t_s", "time_s")
        ilat, ilon = _col(header, "lat", "lat_deg"), _col(header, "lon", "lon_deg")
        ie, inn = _col(header, "east", "east_m"), _col(header, "north", "north_m")
        if it is None or not (
            (ilat is not None and ilon is not None) or (ie is not None and inn is not None)
        ):
            raise DriveLogError(f"{p}: need columns t and lat/lon or east/north, got {header}")
        geodetic = ilat is not None and ilon is not None
        pair = (ilat, ilon) if geodetic else (inn, ie)
        if pair[0] is None or pair[1] is None:
            raise DriveLogError(f"{p}: incomplete coordinate columns in {header}")
        i1, i2 = pair[0], pair[1]
        try:
            for r in rows[1:]:
                times.append(float(r[it]))
                a.append(float(r[i1]))
                b.append(float(r[i2]))
        except (IndexError, ValueError) as exc:
            raise DriveLogError(f"bad row in {p}: {exc}") from exc
    if len(times) < 2:
        raise DriveLogError(f"{p}: a drive log needs at least two points")
    if any(t1 <= t0 for t0, t1 in itertools.pairwise(times)):
        raise DriveLogError(f"{p}: times must increase strictly")
    if not all(math.isfinite(v) for v in (*times, *a, *b)):
        raise DriveLogError(f"{p}: non-finite values")
    t0 = times[0]
    if geodetic:
        lat0 = a[0] if origin_lat_deg is None else origin_lat_deg
        lon0 = b[0] if origin_lon_deg is None else origin_lon_deg
        north, east = [], []
        for lat, lon in zip(a, b, strict=True):
            n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, lat0, lon0, 0.0)
            north.append(float(n))
            east.append(float(e))
    else:
        north, east = a, b
    return DriveLog(tuple(t - t0 for t in times), tuple(north), tuple(east))


@dataclass(frozen=True, slots=True)
class ReplayConfig:
    """Attributes:
    path: CSV or GPX file. origin_lat_deg, origin_lon_deg: local origin for geodetic logs (None:
    first point). start_north_m, start_east_m: translate the log to start here (None: keep).
    loop: restart at the end instead of stopping. limits: Table 1 bounds.
    """

    path: str
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    start_north_m: float | None = None
    start_east_m: float | None = None
    loop: bool = False
    limits: TargetLimits = field(default_factory=TargetLimits)

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require((self.start_north_m is None) == (self.start_east_m is None), "give both start_* or neither")


class ReplayTarget:
    """Tracks a recorded drive within Table 1's limits (see module docstring)."""

    __slots__ = ("_a", "_body", "_duration", "_grid_t", "_p", "_v", "config", "log")

    def __init__(self, config: ReplayConfig, log: DriveLog | None = None) -> None:
        self.config = config
        log = (
            log
            if log is not None
            else load_drive_log(config.path, config.origin_lat_deg, config.origin_lon_deg)
        )
        if config.start_north_m is not None and config.start_east_m is not None:
            dn, de = config.start_north_m - log.north_m[0], config.start_east_m - log.east_m[0]
            log = DriveLog(log.times_s, tuple(n + dn for n in log.north_m), tuple(e + de for e in log.east_m))
        self.log = log
        self._duration = log.times_s[-1]
        n_grid = max(2, int(self._duration / _GRID_S) + 1)
        grid = [min(i * _GRID_S, self._duration) for i in range(n_grid)]
        pn = [_interp(log.times_s, log.north_m, t) for t in grid]
        pe = [_interp(log.times_s, log.east_m, t) for t in grid]
        vn, ve = _diff(grid, pn), _diff(grid, pe)
        self._grid_t = grid
        self._p = (pn, pe)
        self._v = (vn, ve)
        self._a = (_diff(grid, vn), _diff(grid, ve))
        self._body = LimitedDoubleIntegrator(config.limits, pn[0], pe[0], vn[0], ve[0])

    @property
    def state(self) -> TargetState:
        """Current truth state."""
        return self._body.state

    def _reference(self, t: float) -> tuple[float, float, float, float, float, float] | None:
        if self.config.loop:
            t = t % self._duration
        elif t > self._duration:
            return None
        g = self._grid_t
        return (
            _interp(g, self._p[0], t),
            _interp(g, self._p[1], t),
            _interp(g, self._v[0], t),
            _interp(g, self._v[1], t),
            _interp(g, self._a[0], t),
            _interp(g, self._a[1], t),
        )

    def step(self, dt_s: float) -> TargetState:
        """Advance by ``dt_s`` [s] tracking the log's reference at the end of the step."""
        b = self._body
        ref = self._reference(b.time_s + dt_s)
        if ref is None:  # after the end: brake to rest
            return b.step(dt_s, -b.v_north / dt_s, -b.v_east / dt_s)
        pn, pe, vn, ve, an, ae = ref
        # Feedback on the state predicted at the end of the step under the reference acceleration.
        cn = an + _KP * (pn - (b.north + b.v_north * dt_s)) + _KD * (vn - b.v_north)
        ce = ae + _KP * (pe - (b.east + b.v_east * dt_s)) + _KD * (ve - b.v_east)
        return b.step(dt_s, cn, ce)


def _interp(xs: list[float] | tuple[float, ...], ys: list[float] | tuple[float, ...], x: float) -> float:
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x) - 1
    x0, x1 = xs[i], xs[i + 1]
    if x1 <= x0:
        return ys[i]
    w = (x - x0) / (x1 - x0)
    return ys[i] + w * (ys[i + 1] - ys[i])


def _diff(ts: list[float], ys: list[float]) -> list[float]:
    n = len(ts)
    out = [0.0] * n
    for i in range(n):
        i0, i1 = max(i - 1, 0), min(i + 1, n - 1)
        dt = ts[i1] - ts[i0]
        out[i] = (ys[i1] - ys[i0]) / dt if dt > 0.0 else 0.0
    return out
