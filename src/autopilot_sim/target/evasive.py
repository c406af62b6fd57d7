"""Evasive target: applies the acceleration commanded to it (e.g. the planner's worst case d*_k,
paper section 0.4.2), holding the last command until a new one arrives; limited to Table 1's set D.
Frames: local NED [m, m/s, m/s^2].
"""

from __future__ import annotations

from dataclasses import dataclass, field

from autopilot_sim._validate import require_finite_fields
from autopilot_sim.messages import TargetState
from autopilot_sim.target.limits import LimitedDoubleIntegrator, TargetLimits

__all__ = ["EvasiveConfig", "EvasiveTarget"]


@dataclass(frozen=True, slots=True)
class EvasiveConfig:
    """Attributes: initial position [m] and velocity [m/s] (NED); limits: Table 1 bounds."""

    north_m: float = 0.0
    east_m: float = 0.0
    v_north_mps: float = 0.0
    v_east_mps: float = 0.0
    limits: TargetLimits = field(default_factory=TargetLimits)

    def __post_init__(self) -> None:
        require_finite_fields(self)


class EvasiveTarget:
    """Double integrator driven by the last commanded acceleration."""

    __slots__ = ("_a_cmd", "_body", "config")

    def __init__(self, config: EvasiveConfig) -> None:
        self.config = config
        self._body = LimitedDoubleIntegrator(
            config.limits, config.north_m, config.east_m, config.v_north_mps, config.v_east_mps
        )
        self._a_cmd = (0.0, 0.0)

    def command_acceleration(self, a_north_mps2: float, a_east_mps2: float) -> None:
        """Set the acceleration to apply from now on (held) [m/s^2, NED]; limits apply per step."""
        self._a_cmd = (float(a_north_mps2), float(a_east_mps2))

    @property
    def commanded_acceleration(self) -> tuple[float, float]:
        """The held acceleration command (before limiting) [m/s^2, NED]."""
        return self._a_cmd

    @property
    def state(self) -> TargetState:
        """Current truth state."""
        return self._body.state

    def step(self, dt_s: float) -> TargetState:
        """Advance by ``dt_s`` [s] with the held command (limited to D)."""
        return self._body.step(dt_s, *self._a_cmd)
