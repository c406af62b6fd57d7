"""Scalar PI and PID building blocks with saturation and anti-windup (Beard & McLain, ch. 6.5).

Anti-windup is by conditional integration (integrator clamping): the integrator is not advanced when
the output is saturated and the error would drive it further into saturation. Derivative action, where
used, takes a measured rate (e.g. body rate p for the roll loop) instead of differentiating the error,
so there is no derivative kick on setpoint steps.
"""

from __future__ import annotations

__all__ = ["PIController", "saturate"]


def saturate(value: float, low: float, high: float) -> float:
    """Clamp ``value`` to ``[low, high]``."""
    if value > high:
        return high
    if value < low:
        return low
    return value


class PIController:
    """u = kp e + ki integral(e) [+ offset], saturated to [low, high], with integrator clamping.

    Units are those of the loop that uses it (the docstring of each loop states them).
    """

    __slots__ = ("high", "integral", "ki", "kp", "low")

    def __init__(self, kp: float, ki: float, low: float, high: float) -> None:
        self.kp = kp
        self.ki = ki
        self.low = low
        self.high = high
        self.integral = 0.0

    def reset(self, integral: float = 0.0) -> None:
        """Set the integrator state (e.g. to start in trim)."""
        self.integral = integral

    def update(self, error: float, dt_s: float, offset: float = 0.0) -> float:
        """Advance the integrator by ``dt_s`` and return the saturated output."""
        unsat = self.kp * error + self.ki * self.integral + offset
        # Conditional integration: integrate unless saturated and the error pushes further out.
        pushing_out = (unsat >= self.high and error * self.ki > 0.0) or (
            unsat <= self.low and error * self.ki < 0.0
        )
        if not pushing_out:
            self.integral += error * dt_s
            unsat = self.kp * error + self.ki * self.integral + offset
        return saturate(unsat, self.low, self.high)
