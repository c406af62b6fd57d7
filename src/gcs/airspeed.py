"""The airspeed s_j of eq. (2) measured from telemetry (sans I/O).

What eq. (2) needs is the aircraft's speed through the air mass, i.e. its still-air ground speed: its
*true* airspeed. Two measurements, the better available one wins:

1. **orbit** (preferred): the ground velocity v_g = s (cos psi, sin psi) + w of an aircraft flying at
   constant airspeed in a constant wind lies on a circle of radius s centred on the wind w. A least-
   squares circle fit (the algebraic fit: |v|^2 = 2 c . v + k, s^2 = k + |c|^2) to the ground
   velocities of GLOBAL_POSITION_INT over the last ticks gives s and w at once, without any sensor
   calibration, once the headings cover most of a turn (a loiter orbit, or the turns of tracking).
   Accepted when the samples cover at least :data:`MIN_COVERAGE_BINS` of 12 heading sectors and
   their radial scatter is below :data:`MAX_RELATIVE_SCATTER` of s.
2. **vfr_hud**: the median VFR_HUD airspeed times the EAS-to-TAS factor of the ISA atmosphere at the
   aircraft's altitude, sqrt(rho_0 / rho(h)) (ArduPilot reports equivalent airspeed in VFR_HUD: the
   airspeed sensor's, or the AHRS's EAS estimate). 3.1 % at 624 m. The real air's temperature is not
   known to the daemon: ArduPlane SITL at 584 m flies 6 % faster over the ground than its VFR_HUD
   airspeed in still air (its simulated air is warmer than ISA), so this is the fallback, used until
   an orbit is measured.

:class:`AirspeedEstimator` keeps one aircraft's samples (one per tick); the tracker decides when an
estimate is taken into the planner and holds it (see gcs.tracker.TrackerCore.airspeed_for).
"""

from __future__ import annotations

import collections
import math
import statistics
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAX_RELATIVE_SCATTER",
    "MIN_COVERAGE_BINS",
    "AirspeedEstimate",
    "AirspeedEstimator",
    "eas_to_tas_factor",
]

#: heading sectors (of 12, 30 deg each) the ground velocities must cover for an orbit fit.
MIN_COVERAGE_BINS = 10
#: largest RMS radial scatter of the velocities about the fitted circle, relative to its radius.
MAX_RELATIVE_SCATTER = 0.05
#: samples (ticks) kept per aircraft, and VFR_HUD values.
WINDOW = 60
#: below this ground speed a sample says nothing about the airspeed (on the ground) [m/s].
MIN_SPEED_MPS = 3.0
#: the orbit fit is redone after this many new ground-velocity samples (ticks), not at every one.
REFIT_EVERY = 5


def eas_to_tas_factor(altitude_amsl_m: float) -> float:
    """sqrt(rho_0 / rho(h)) of the ISA troposphere (dimensionless; 1 at sea level)."""
    h = min(max(altitude_amsl_m, -500.0), 11_000.0)
    density_ratio = (1.0 - 2.25577e-5 * h) ** 4.2559
    return 1.0 / math.sqrt(density_ratio)


@dataclass(frozen=True, slots=True)
class AirspeedEstimate:
    """A measured true airspeed [m/s], how (``orbit`` or ``vfr_hud``), and for an orbit fit the wind
    (East, North) [m/s] and the RMS radial scatter [m/s]."""

    airspeed_mps: float
    method: str
    wind_en_mps: tuple[float, float] | None = None
    scatter_mps: float = math.nan
    samples: int = 0


class AirspeedEstimator:
    """One aircraft's airspeed from its ground velocities and VFR_HUD (module docstring)."""

    def __init__(self, window: int = WINDOW) -> None:
        self._velocities: collections.deque[tuple[float, float]] = collections.deque(maxlen=window)
        self._hud: collections.deque[tuple[float, float]] = collections.deque(maxlen=window)
        #: samples added since the last orbit fit, and that fit's result
        self._new_samples = 0
        self._fit: AirspeedEstimate | None = None

    def clear(self) -> None:
        self._velocities.clear()
        self._hud.clear()
        self._new_samples = 0
        self._fit = None

    def observe_ground_velocity(self, v_east_mps: float, v_north_mps: float) -> None:
        finite = math.isfinite(v_east_mps) and math.isfinite(v_north_mps)
        if finite and math.hypot(v_east_mps, v_north_mps) >= MIN_SPEED_MPS:
            self._velocities.append((v_east_mps, v_north_mps))
            self._new_samples += 1

    def observe_vfr_hud(self, airspeed_mps: float, altitude_amsl_m: float) -> None:
        if math.isfinite(airspeed_mps) and airspeed_mps >= MIN_SPEED_MPS and math.isfinite(altitude_amsl_m):
            self._hud.append((airspeed_mps, altitude_amsl_m))

    def orbit(self) -> AirspeedEstimate | None:
        """The circle fit of the ground velocities, if they cover a turn (module docstring); redone
        every REFIT_EVERY new samples."""
        if self._new_samples >= REFIT_EVERY:
            self._new_samples = 0
            self._fit = self._fit_orbit()
        return self._fit

    def _fit_orbit(self) -> AirspeedEstimate | None:
        if len(self._velocities) < MIN_COVERAGE_BINS:
            return None
        v = np.array(self._velocities, dtype=np.float64)
        a = np.column_stack([2.0 * v, np.ones(len(v))])
        b = np.sum(v * v, axis=1)
        try:
            (ce, cn, k), *_ = np.linalg.lstsq(a, b, rcond=None)
        except np.linalg.LinAlgError:
            return None
        r2 = float(k + ce * ce + cn * cn)
        if not math.isfinite(r2) or r2 <= MIN_SPEED_MPS**2:
            return None
        radius = math.sqrt(r2)
        rel = v - np.array([ce, cn])
        scatter = float(np.sqrt(np.mean((np.hypot(rel[:, 0], rel[:, 1]) - radius) ** 2)))
        sectors = np.floor((np.arctan2(rel[:, 1], rel[:, 0]) + math.pi) / (2.0 * math.pi) * 12.0) % 12
        if len(np.unique(sectors)) < MIN_COVERAGE_BINS or scatter > MAX_RELATIVE_SCATTER * radius:
            return None
        return AirspeedEstimate(radius, "orbit", (float(ce), float(cn)), scatter, len(v))

    def vfr_hud(self) -> AirspeedEstimate | None:
        """The median VFR_HUD airspeed as true airspeed (ISA EAS-to-TAS at the median altitude)."""
        if len(self._hud) < 3:
            return None
        eas = statistics.median(s for s, _ in self._hud)
        alt = statistics.median(h for _, h in self._hud)
        return AirspeedEstimate(eas * eas_to_tas_factor(alt), "vfr_hud", samples=len(self._hud))

    def estimate(self) -> AirspeedEstimate | None:
        """The best estimate available: orbit, else VFR_HUD, else None."""
        return self.orbit() or self.vfr_hud()
