"""Constant-velocity target (the paper's first scenario, section 0.4.1).

The target can wait at rest until ``start_time_s`` (the warm-up, when the UAVs circle a stationary
target) and then accelerates to its velocity within the Table 1 acceleration bound before holding it.
Frames: local NED [m, m/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.messages import TargetState
from autopilot_sim.target.limits import LimitedDoubleIntegrator, TargetLimits

__all__ = ["ConstantVelocityConfig", "ConstantVelocityTarget"]


@dataclass(frozen=True, slots=True)
class ConstantVelocityConfig:
    """Attributes:
    north_m, east_m: initial position [m]. v_north_mps, v_east_mps: cruise velocity [m/s]
    (speed <= limits.max_speed_mps). start_time_s: the target is at rest before this time [s]
    (0 = moving from the start, at the cruise velocity). limits: Table 1 bounds.
    """

    north_m: float = 0.0
    east_m: float = 0.0
    v_north_mps: float = 0.0
    v_east_mps: float = 7.5
    start_time_s: float = 0.0
    limits: TargetLimits = field(default_factory=TargetLimits)

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(
            math.hypot(self.v_north_mps, self.v_east_mps) <= self.limits.max_speed_mps + 1e-12,
            "constant-velocity target speed exceeds limits.max_speed_mps",
        )
        require(self.start_time_s >= 0.0, "start_time_s must be >= 0")


class ConstantVelocityTarget:
    """Holds its velocity (after an acceleration-limited start if ``start_time_s`` > 0)."""

    __slots__ = ("_body", "config")

    def __init__(self, config: ConstantVelocityConfig) -> None:
        self.config = config
        moving = config.start_time_s <= 0.0
        self._body = LimitedDoubleIntegrator(
            config.limits,
            config.north_m,
            config.east_m,
            config.v_north_mps if moving else 0.0,
            config.v_east_mps if moving else 0.0,
        )

    @property
    def state(self) -> TargetState:
        """Current truth state."""
        return self._body.state

    def step(self, dt_s: float) -> TargetState:
        """Advance by ``dt_s`` [s]."""
        b = self._body
        c = self.config
        if b.time_s + 1e-12 < c.start_time_s:
            # Waiting; if the wait ends inside this step, split it so the start is exact.
            wait = min(dt_s, c.start_time_s - b.time_s)
            b.step(wait, 0.0, 0.0)
            if wait >= dt_s:
                return b.state
            dt_s -= wait
        # Drive toward the cruise velocity with the largest admissible acceleration (deadbeat).
        an = (c.v_north_mps - b.v_north) / dt_s
        ae = (c.v_east_mps - b.v_east) / dt_s
        return b.step(dt_s, an, ae)
