"""The ground target of a :class:`~autopilot_sim.config.TargetConfig`: which behaviour, where it
starts, when it starts moving, and the input of the evasive one (used by the emulator's world and by
the SITL payload)."""

from __future__ import annotations

import math
from collections.abc import Callable

from autopilot_sim.config import TargetConfig
from autopilot_sim.mavlink.geo import Origin
from autopilot_sim.messages import TargetState
from autopilot_sim.target import (
    CasualDriverConfig,
    CasualDriverTarget,
    ConstantVelocityConfig,
    ConstantVelocityTarget,
    EvasiveConfig,
    EvasiveTarget,
    ReplayConfig,
    ReplayTarget,
    TargetBehaviour,
)

__all__ = ["make_target_behaviour"]


def make_target_behaviour(
    t: TargetConfig, origin: Origin, seed: int
) -> tuple[TargetBehaviour, Callable[[float, float], None] | None]:
    """The ground vehicle of ``t`` (a replay translated to start at its start point about ``origin``;
    the casual driver seeded with ``seed``) and, for the evasive one, its acceleration input.

    Its clock starts at 0: step it by the world's time (the emulator's clock, or the SITL payload's
    reference clock)."""
    if t.behaviour == "constant-velocity":
        h = math.radians(t.heading_deg)
        cv = ConstantVelocityTarget(
            ConstantVelocityConfig(
                north_m=t.north_m,
                east_m=t.east_m,
                v_north_mps=t.speed_mps * math.cos(h),
                v_east_mps=t.speed_mps * math.sin(h),
                start_time_s=t.start_time_s,
            )
        )
        return cv, None
    if t.behaviour == "evasive":
        ev = EvasiveTarget(EvasiveConfig(north_m=t.north_m, east_m=t.east_m))
        return ev, ev.command_acceleration
    return _make_recorded_target(t, origin, seed), None


class _DelayedStart:
    """A behaviour held at rest at its start until ``start_time_s``, then released (private)."""

    __slots__ = ("_inner", "_start_s", "_state", "_t")

    def __init__(self, inner: TargetBehaviour, start_time_s: float) -> None:
        self._inner = inner
        self._start_s = start_time_s
        s0 = inner.state
        self._state = TargetState(0.0, s0.north_m, s0.east_m, 0.0, 0.0) if start_time_s > 0.0 else s0
        self._t = 0.0

    @property
    def state(self) -> TargetState:
        return self._state

    def step(self, dt_s: float) -> TargetState:
        t0, t1 = self._t, self._t + dt_s
        self._t = t1
        if t1 <= self._start_s + 1e-12:
            s = self._state
            self._state = TargetState(t1, s.north_m, s.east_m, 0.0, 0.0)
            return self._state
        inner = self._inner.step(t1 - max(t0, self._start_s))
        self._state = TargetState(
            t1,
            inner.north_m,
            inner.east_m,
            inner.v_north_mps,
            inner.v_east_mps,
            inner.a_north_mps2,
            inner.a_east_mps2,
        )
        return self._state


def _make_recorded_target(t: TargetConfig, origin: Origin, seed: int) -> TargetBehaviour:
    """Replay (a recorded drive translated to start at the target's start) or the casual driver."""
    inner: TargetBehaviour
    if t.behaviour == "replay":
        assert t.log_path is not None
        inner = ReplayTarget(
            ReplayConfig(
                path=str(t.log_path),
                origin_lat_deg=origin.lat_deg,
                origin_lon_deg=origin.lon_deg,
                start_north_m=t.north_m,
                start_east_m=t.east_m,
            )
        )
    else:
        inner = CasualDriverTarget(
            CasualDriverConfig(seed=seed, north_m=t.north_m, east_m=t.east_m, initial_speed_mps=0.0)
        )
    return _DelayedStart(inner, t.start_time_s)


