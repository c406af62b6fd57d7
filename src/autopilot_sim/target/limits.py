"""Target limits of Table 1 and the limited double integrator every behaviour moves with.

The paper's target set (section 0.2.2): D = {d : ||v + d Ts|| <= v_max, ||d||_inf <= d_max}, with
v_max = 10 m/s and d_max = 3/sqrt(2) m/s^2. Every behaviour passes its desired acceleration through
:func:`limit_acceleration`, which returns an acceleration in D for the step about to be taken:

1. clip each component to +-d_max;
2. if the speed after the step would exceed v_max, project the new velocity onto the speed circle
   (this keeps turning possible at top speed) and clip again;
3. if the speed would still exceed v_max, scale the acceleration by the largest t in [0, 1] that
   satisfies the speed bound (t = 0 always does, since |v| <= v_max).

Motion over a step is exact for a held acceleration (eq. 4): p+ = p + v dt + a dt^2 / 2, v+ = v + a dt.
Frames: local NED about the run's origin [m, m/s, m/s^2].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.messages import TargetState

__all__ = ["LimitedDoubleIntegrator", "TargetLimits", "limit_acceleration"]


@dataclass(frozen=True, slots=True)
class TargetLimits:
    """Table 1's target bounds.

    Attributes:
        max_speed_mps: v_max [m/s].
        max_accel_mps2: d_max, bound on each of the North and East acceleration components [m/s^2].
    """

    max_speed_mps: float = 10.0
    max_accel_mps2: float = 3.0 / math.sqrt(2.0)

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(self.max_speed_mps > 0.0, "max_speed_mps must be positive")
        require(self.max_accel_mps2 > 0.0, "max_accel_mps2 must be positive")


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


def limit_acceleration(
    v_north_mps: float,
    v_east_mps: float,
    a_north_mps2: float,
    a_east_mps2: float,
    dt_s: float,
    limits: TargetLimits,
) -> tuple[float, float]:
    """The acceleration actually applied over ``dt_s``: the desired one brought into D (see module)."""
    dmax = limits.max_accel_mps2
    vmax = limits.max_speed_mps
    an = _clip(a_north_mps2, dmax)
    ae = _clip(a_east_mps2, dmax)
    vn, ve = v_north_mps + an * dt_s, v_east_mps + ae * dt_s
    sp = math.hypot(vn, ve)
    if sp <= vmax:
        return an, ae
    # Project the new velocity onto the speed circle, then clip the implied acceleration.
    an = _clip((vn * vmax / sp - v_north_mps) / dt_s, dmax)
    ae = _clip((ve * vmax / sp - v_east_mps) / dt_s, dmax)
    vn, ve = v_north_mps + an * dt_s, v_east_mps + ae * dt_s
    if vn * vn + ve * ve <= vmax * vmax * (1.0 + 1e-12):
        return an, ae
    # Largest t in [0, 1] with |v + t a dt| <= vmax (quadratic in t; t = 0 is feasible).
    bn, be = an * dt_s, ae * dt_s
    qa = bn * bn + be * be
    qb = 2.0 * (v_north_mps * bn + v_east_mps * be)
    qc = v_north_mps**2 + v_east_mps**2 - vmax * vmax
    disc = max(qb * qb - 4.0 * qa * qc, 0.0)
    t = max(0.0, min(1.0, (-qb + math.sqrt(disc)) / (2.0 * qa))) * (1.0 - 1e-12)
    return an * t, ae * t


class LimitedDoubleIntegrator:
    """Ground vehicle as the paper's double integrator (eq. 4) with Table 1's limits enforced.

    If the initial speed exceeds v_max the velocity is scaled down to v_max.
    """

    __slots__ = ("a_east", "a_north", "east", "limits", "north", "time_s", "v_east", "v_north")

    def __init__(
        self,
        limits: TargetLimits,
        north_m: float = 0.0,
        east_m: float = 0.0,
        v_north_mps: float = 0.0,
        v_east_mps: float = 0.0,
        time_s: float = 0.0,
    ) -> None:
        self.limits = limits
        sp = math.hypot(v_north_mps, v_east_mps)
        scale = min(1.0, limits.max_speed_mps / sp) if sp > 0.0 else 1.0
        self.north, self.east = north_m, east_m
        self.v_north, self.v_east = v_north_mps * scale, v_east_mps * scale
        self.a_north = self.a_east = 0.0
        self.time_s = time_s

    @property
    def state(self) -> TargetState:
        """Current state (acceleration = the one applied over the last step)."""
        return TargetState(
            self.time_s, self.north, self.east, self.v_north, self.v_east, self.a_north, self.a_east
        )

    def step(self, dt_s: float, a_north_mps2: float, a_east_mps2: float) -> TargetState:
        """Apply the desired acceleration (limited) for ``dt_s`` [s]; return the new state."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        an, ae = limit_acceleration(self.v_north, self.v_east, a_north_mps2, a_east_mps2, dt_s, self.limits)
        half = 0.5 * dt_s * dt_s
        self.north += self.v_north * dt_s + an * half
        self.east += self.v_east * dt_s + ae * half
        self.v_north += an * dt_s
        self.v_east += ae * dt_s
        self.a_north, self.a_east = an, ae
        self.time_s += dt_s
        return self.state
