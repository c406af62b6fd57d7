"""The interface every ground-target behaviour implements."""

from __future__ import annotations

from typing import Protocol

from autopilot_sim.messages import TargetState

__all__ = ["TargetBehaviour"]


class TargetBehaviour(Protocol):
    """A ground vehicle: ``step(dt_s) -> TargetState`` advances it; ``state`` is the current truth."""

    @property
    def state(self) -> TargetState: ...

    def step(self, dt_s: float) -> TargetState: ...
