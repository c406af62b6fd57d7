"""Seeded casual-driver generator: smooth driving with cruise-speed changes, turns and stops.

A stand-in for the paper's "human physically driving a vehicle casually yet unpredictably"
(section 0.4.3). The driver runs a random sequence of manoeuvres, each lasting a random time:

- cruise: change to a new speed drawn uniformly in [min_cruise, max_cruise];
- turn: change heading by a random angle of 30-150 deg either way (toward the start point when the
  vehicle has wandered beyond ``area_radius_m``);
- stop: brake to rest, wait 2-8 s, then pull away.

Longitudinal and lateral accelerations come from proportional speed/heading controllers limited to
``comfort_accel_mps2`` and are low-pass filtered (time constant ``smoothing_s``) so the motion is
smooth (bounded jerk); the result then goes through Table 1's set D like every behaviour.
Frames: local NED [m]; heading from North, clockwise.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.messages import TargetState
from autopilot_sim.target.limits import LimitedDoubleIntegrator, TargetLimits

__all__ = ["CasualDriverConfig", "CasualDriverTarget"]


@dataclass(frozen=True, slots=True)
class CasualDriverConfig:
    """Attributes:
    seed: random seed. north_m, east_m: start [m]. heading_rad: initial heading [rad].
    initial_speed_mps: [m/s]. min_cruise_mps, max_cruise_mps: cruise-speed range [m/s].
    min_manoeuvre_s, max_manoeuvre_s: manoeuvre duration range [s].
    stop_probability, turn_probability: manoeuvre probabilities (cruise otherwise).
    comfort_accel_mps2: limit of the driver's longitudinal and lateral accelerations [m/s^2].
    smoothing_s: low-pass time constant on the accelerations [s]. area_radius_m: soft area [m].
    limits: Table 1 bounds.
    """

    seed: int = 0
    north_m: float = 0.0
    east_m: float = 0.0
    heading_rad: float = 0.0
    initial_speed_mps: float = 5.0
    min_cruise_mps: float = 3.0
    max_cruise_mps: float = 9.5
    min_manoeuvre_s: float = 5.0
    max_manoeuvre_s: float = 20.0
    stop_probability: float = 0.15
    turn_probability: float = 0.4
    comfort_accel_mps2: float = 1.5
    smoothing_s: float = 1.0
    area_radius_m: float = 400.0
    limits: TargetLimits = field(default_factory=TargetLimits)

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(0.0 < self.min_cruise_mps <= self.max_cruise_mps, "need 0 < min_cruise_mps <= max_cruise_mps")
        require(self.max_cruise_mps <= self.limits.max_speed_mps, "max_cruise_mps exceeds the speed limit")
        require(0.0 <= self.initial_speed_mps <= self.limits.max_speed_mps, "initial_speed_mps out of range")
        require(0.0 < self.min_manoeuvre_s <= self.max_manoeuvre_s, "bad manoeuvre duration range")
        require(
            self.stop_probability >= 0.0
            and self.turn_probability >= 0.0
            and self.stop_probability + self.turn_probability <= 1.0,
            "manoeuvre probabilities must be >= 0 and sum to <= 1",
        )
        require(self.comfort_accel_mps2 > 0.0, "comfort_accel_mps2 must be positive")
        require(self.smoothing_s > 0.0, "smoothing_s must be positive")
        require(self.area_radius_m > 0.0, "area_radius_m must be positive")


class CasualDriverTarget:
    """The casual driver (see module docstring); deterministic for a seed and step sequence."""

    __slots__ = (
        "_a_filt",
        "_body",
        "_heading",
        "_heading_target",
        "_rng",
        "_segment_end_s",
        "_speed_target",
        "_stop_until_s",
        "config",
    )

    def __init__(self, config: CasualDriverConfig) -> None:
        self.config = config
        self._rng = random.Random(config.seed)
        s = config.initial_speed_mps
        h = config.heading_rad
        self._body = LimitedDoubleIntegrator(
            config.limits, config.north_m, config.east_m, s * math.cos(h), s * math.sin(h)
        )
        self._heading = h
        self._heading_target = h
        self._speed_target = s
        self._segment_end_s = 0.0
        self._stop_until_s = -1.0
        self._a_filt = (0.0, 0.0)

    @property
    def state(self) -> TargetState:
        """Current truth state."""
        return self._body.state

    def _new_manoeuvre(self, now: float) -> None:
        c, rng = self.config, self._rng
        self._segment_end_s = now + rng.uniform(c.min_manoeuvre_s, c.max_manoeuvre_s)
        x = rng.random()
        b = self._body
        if x < c.stop_probability:
            self._speed_target = 0.0
            self._stop_until_s = now + rng.uniform(2.0, 8.0)
            self._segment_end_s = max(self._segment_end_s, self._stop_until_s + 3.0)
        elif x < c.stop_probability + c.turn_probability:
            if math.hypot(b.north - c.north_m, b.east - c.east_m) > c.area_radius_m:
                home = math.atan2(c.east_m - b.east, c.north_m - b.north)
                self._heading_target = home + rng.uniform(-0.5, 0.5)
            else:
                self._heading_target = self._heading + rng.choice((-1.0, 1.0)) * math.radians(
                    rng.uniform(30, 150)
                )
            if self._speed_target < c.min_cruise_mps:
                self._speed_target = rng.uniform(c.min_cruise_mps, c.max_cruise_mps)
        else:
            self._speed_target = rng.uniform(c.min_cruise_mps, c.max_cruise_mps)

    def step(self, dt_s: float) -> TargetState:
        """Advance by ``dt_s`` [s]."""
        c = self.config
        b = self._body
        now = b.time_s
        if now >= self._segment_end_s:
            self._new_manoeuvre(now)
        if 0.0 <= self._stop_until_s <= now and self._speed_target == 0.0:
            self._speed_target = self._rng.uniform(c.min_cruise_mps, c.max_cruise_mps)
            self._stop_until_s = -1.0
        speed = math.hypot(b.v_north, b.v_east)
        if speed > 0.5:
            self._heading = math.atan2(b.v_east, b.v_north)
        amax = c.comfort_accel_mps2
        a_long = max(-amax, min(amax, 0.5 * (self._speed_target - speed)))
        err = (self._heading_target - self._heading + math.pi) % (2.0 * math.pi) - math.pi
        turn_rate = 0.3 * err
        a_lat = max(-amax, min(amax, speed * turn_rate))
        if speed <= 0.5:
            # Nearly at rest: steer the (virtual) heading directly, accelerate along it.
            self._heading += max(-0.3, min(0.3, turn_rate)) * dt_s
            a_lat = 0.0
        ch, sh = math.cos(self._heading), math.sin(self._heading)
        an = a_long * ch - a_lat * sh
        ae = a_long * sh + a_lat * ch
        k = 1.0 - math.exp(-dt_s / c.smoothing_s)
        fn, fe = self._a_filt
        fn += k * (an - fn)
        fe += k * (ae - fe)
        if self._speed_target == 0.0 and speed < 0.05:
            # Parked: no creeping (the filtered command would otherwise linger).
            fn, fe = -b.v_north / dt_s, -b.v_east / dt_s
        self._a_filt = (fn, fe)
        return b.step(dt_s, fn, fe)
