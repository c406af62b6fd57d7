"""Failsafe rules as pure functions and small state holders (issue 4, "Safety").

- Never command beyond the roll limit: :func:`safe_roll_command` clamps and refuses non-finite values.
- Never command an aircraft not in the mode the daemon put it in: :class:`Authority`.
- Stale detections: :func:`fresh_detections` (by vehicle-time age).
- Solver failures: :class:`FailureCounter` (disengage after N consecutive non-converged steps).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass

from gcs.detections import Detection

__all__ = ["Authority", "FailureCounter", "fresh_detections", "may_command", "safe_roll_command"]


def safe_roll_command(roll_rad: float, limit_rad: float) -> float | None:
    """``roll_rad`` clamped to [-limit, limit]; None when it is not finite (send nothing)."""
    if not math.isfinite(roll_rad):
        return None
    return max(-limit_rad, min(limit_rad, roll_rad))


def fresh_detections(detections: Iterable[Detection], tick_time_ms: int, max_age_s: float) -> list[Detection]:
    """The detections no older than ``max_age_s`` of vehicle time at the tick (and not from the future
    by more than one second, which would be a clock mismatch)."""
    out = []
    for d in detections:
        age_s = (tick_time_ms - d.time_boot_ms) * 1e-3
        if -1.0 <= age_s <= max_age_s:
            out.append(d)
    return out


class Authority(enum.Enum):
    """Who flies an aircraft, from the daemon's point of view."""

    #: not under our control (its own mode); we may request control.
    STANDBY = "standby"
    #: a mode change to our control mode is in flight.
    REQUESTING = "requesting"
    #: its HEARTBEAT confirms the mode we put it in: we may command it.
    CONTROLLED = "controlled"
    #: someone else changed its mode after we took it: hands off until an operator engage command
    #: (or, by policy, its return to the control mode or a reboot: gcs.authority).
    OVERRIDDEN = "overridden"


def may_command(
    authority: Authority | None, in_control_mode: bool, prestreaming: bool, conflicted: bool
) -> bool:
    """Whether a setpoint may go to an aircraft now: never while its MAVLink sources conflict; while
    a PX4 OFFBOARD request pre-streams (``prestreaming``); otherwise only when controlled and its
    latest verified HEARTBEAT shows the control mode."""
    if conflicted:
        return False
    if authority is Authority.REQUESTING and prestreaming:
        return True
    return authority is Authority.CONTROLLED and in_control_mode


@dataclass(slots=True)
class FailureCounter:
    """Counts planner steps in a row that did not converge."""

    limit: int
    consecutive: int = 0

    def record(self, converged: bool) -> bool:
        """Record one step; True when the limit has just been reached (disengage)."""
        self.consecutive = 0 if converged else self.consecutive + 1
        return self.consecutive == self.limit

    def reset(self) -> None:
        self.consecutive = 0
