"""Wind: a constant air-mass velocity plus optional Dryden turbulence (Beard & McLain ch. 4.4).

``Wind.step(dt_s, airspeed_mps, yaw_rad)`` returns the wind at the aircraft [m/s, NED]: the steady
part plus gusts generated in the aircraft's along-heading / cross-heading / down axes and rotated
into NED by the yaw (the usual approximation of the body axes for level flight). Each aircraft owns its
own :class:`Wind` (independent gusts, same steady wind).

Dryden spectra (B&M 2012 eq. 4.14, MIL-F-8785C form), Va the airspeed:

    H_u(s) = sigma_u sqrt(2 Va / (pi L_u)) / (s + Va / L_u)
    H_v(s) = sigma_v sqrt(3 Va / (pi L_v)) (s + Va / (sqrt(3) L_v)) / (s + Va / L_v)^2
    H_w(s) = likewise with L_w, sigma_w

driven by unit-intensity white noise these have stationary variance sigma^2 / pi (B&M's
normalisation); we scale them by sqrt(pi) so that the gust standard deviations equal sigma_u,
sigma_v, sigma_w, which is what the gust intensities mean. Defaults: light turbulence at low
altitude, L_u = L_v = 200 m, L_w = 50 m, sigma_u = sigma_v = 1.06 m/s, sigma_w = 0.7 m/s.
The u filter is discretised exactly (first-order Gauss-Markov); v and w by Euler-Maruyama with
sub-steps of at most 10 ms (their time constants are seconds). The filters start at rest. Seeded.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass

from autopilot_sim._validate import require, require_finite_fields

__all__ = ["Wind", "WindConfig"]

_INV_SQRT3 = 1.0 / math.sqrt(3.0)


@dataclass(frozen=True, slots=True)
class WindConfig:
    """Steady wind and Dryden gust parameters.

    Attributes:
        steady_ned_mps: constant wind (air-mass velocity), NED [m/s].
        gusts: enable Dryden turbulence.
        length_u_m, length_v_m, length_w_m: turbulence scale lengths [m].
        sigma_u_mps, sigma_v_mps, sigma_w_mps: gust intensities (standard deviations) [m/s].
        seed: seed of the gust generator (combine with the aircraft index for independent gusts).
    """

    steady_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gusts: bool = False
    length_u_m: float = 200.0
    length_v_m: float = 200.0
    length_w_m: float = 50.0
    sigma_u_mps: float = 1.06
    sigma_v_mps: float = 1.06
    sigma_w_mps: float = 0.7
    seed: int = 0

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(len(self.steady_ned_mps) == 3, "steady_ned_mps must have three components")
        for name in ("length_u_m", "length_v_m", "length_w_m"):
            require(getattr(self, name) > 0.0, f"WindConfig.{name} must be positive")
        for name in ("sigma_u_mps", "sigma_v_mps", "sigma_w_mps"):
            require(getattr(self, name) >= 0.0, f"WindConfig.{name} must be >= 0")


class Wind:
    """Wind seen by one aircraft; ``stream`` selects an independent gust realisation."""

    __slots__ = ("_rng", "_u", "_v", "_w", "config", "last_gust_body_mps")

    def __init__(self, config: WindConfig, stream: int = 0) -> None:
        self.config = config
        self._rng = random.Random(config.seed * 1_000_003 + 104_729 * stream + 17)
        self._u = 0.0
        self._v = [0.0, 0.0]
        self._w = [0.0, 0.0]
        self.last_gust_body_mps = (0.0, 0.0, 0.0)

    @property
    def gusty(self) -> bool:
        """Whether :meth:`step` adds Dryden gusts (else it returns ``config.steady_ned_mps``)."""
        return self.config.gusts

    @staticmethod
    def _second_order(
        x: list[float],
        dt: float,
        va: float,
        length: float,
        sigma: float,
        gauss: Callable[[float, float], float],
    ) -> float:
        """Advance one Dryden v/w filter (controllable canonical form) and return its output [m/s]."""
        a = va / length
        b = a * _INV_SQRT3
        k = sigma * math.sqrt(3.0 * a)  # B&M gain times sqrt(pi)
        a2, two_a = a * a, 2.0 * a
        n = 1 if dt <= 0.01 else math.ceil(dt / 0.01 - 1e-9)
        h = dt / n
        sq = math.sqrt(h)
        x1, x2 = x
        for _ in range(n):
            x1, x2 = x1 + h * x2, x2 - h * (a2 * x1 + two_a * x2) + sq * gauss(0.0, 1.0)
        x[0], x[1] = x1, x2
        return k * (b * x1 + x2)

    def step(self, dt_s: float, airspeed_mps: float, yaw_rad: float) -> tuple[float, float, float]:
        """Advance the gust filters by ``dt_s`` [s]; return the total wind [m/s, NED]."""
        sn, se, sd = self.config.steady_ned_mps
        c = self.config
        if not c.gusts:
            return sn, se, sd
        va = max(airspeed_mps, 1.0)
        phi = math.exp(-va / c.length_u_m * dt_s)
        self._u = phi * self._u + c.sigma_u_mps * math.sqrt(1.0 - phi * phi) * self._rng.gauss(0.0, 1.0)
        gauss = self._rng.gauss
        gv = self._second_order(self._v, dt_s, va, c.length_v_m, c.sigma_v_mps, gauss)
        gw = self._second_order(self._w, dt_s, va, c.length_w_m, c.sigma_w_mps, gauss)
        gu = self._u
        self.last_gust_body_mps = (gu, gv, gw)
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        return sn + cy * gu - sy * gv, se + sy * gu + cy * gv, sd + gw
