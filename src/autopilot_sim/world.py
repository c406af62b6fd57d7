"""The emulator's world: one clock, physics stepping, telemetry scheduling, lockstep.

The emulator has two layers, as everywhere in this project:

* :class:`World` (this module) is the synchronous core. It owns the aircraft
  (``autopilot_sim.Aircraft``), their mode logic, cameras and MAVLink endpoints, the ground target
  and its endpoint, and the world clock, an integer count of microseconds since the emulator
  started; every aircraft's ``time_boot_ms`` is that clock in ms plus its boot offset
  (``EmulatorConfig.boot_offsets_s``, default 0: one clock for all, as before). :meth:`World.step`
  advances everything by one physics step (1 / ``physics_rate_hz``, >= 100 Hz) and returns the
  datagrams' worth of messages due at the new instant; :meth:`World.deliver` feeds one received
  message to the addressed endpoint. No I/O, no wall clock: a run is a pure function of the config,
  the seed and the inputs delivered at each instant.
* :class:`autopilot_sim.emulator.Emulator` is the asyncio shell (sockets, receive tasks, the clock
  task). Its configuration is :mod:`autopilot_sim.config`, the ground target comes from
  :mod:`autopilot_sim.target_factory`, each UDP endpoint is an :mod:`autopilot_sim.link`.

Navigation noise (``EmulatorConfig.nav_noise``, default ``paper``): each aircraft reports truth plus
its navigation error (paper eq. 5-6, :mod:`autopilot_sim.navigation`) in ATTITUDE, GLOBAL_POSITION_INT,
GPS_RAW_INT and VFR_HUD, and its camera geolocates with that same pose of the same instant; the
autopilot's loops and the truth log's true fields use the truth (the log adds the reported pose as
``nav_*`` fields).

Boot clocks (``EmulatorConfig.boot_offsets_s``): aircraft j's clock reads world time + its offset,
as if it had booted that long before the emulator started (two SITL instances started seconds
apart, two real autopilots). Every time stamp it sends is on that clock (ATTITUDE,
GLOBAL_POSITION_INT, SYSTEM_TIME, GPS_RAW_INT, HOME_POSITION; its camera's detections have no time
field and come right after its GLOBAL_POSITION_INT of the same instant). SYSTEM_TIME's Unix time is
the world's one GPS clock. Telemetry streams keep the world's phase (every aircraft samples at the
same world instants).

Lockstep: control ticks are at multiples of ``control_period_s`` on the *lockstep clock*, the clock
of aircraft 1 (world time + its boot offset; the world clock itself without offsets), which is also
the daemon's reference timeline (docs/INTERFACES.md section 2). Arriving at tick k the world has
already sent the telemetry and detections of that instant; it then holds until every aircraft in
GUIDED/OFFBOARD has taken a SET_ATTITUDE_TARGET stamped at or after that instant on its own clock
(time_boot_ms >= k Ts 1000 + its offset relative to aircraft 1) and, if the target is evasive and has
ever received an input, the target has taken a SET_POSITION_TARGET_LOCAL_NED with time_boot_ms >= k
Ts 1000 (the target reports no time: its input is stamped on the lockstep clock), or until
``lockstep_timeout_s`` of wall time passes. To make runs
independent of host speed, every message received between ticks is queued and applied at the next
tick instant (in arrival order), and setpoints older than the latest one taken are dropped.

Acknowledged lockstep (``EmulatorConfig.lockstep_acks``): every tick after instant 0 is held until the
GCS has acknowledged it on every aircraft's link (a NAMED_VALUE_INT named ``LOCKSTEP`` whose
time_boot_ms is the tick's instant on that aircraft's clock, or later), and on the target's link once
the GCS has acknowledged a tick there; whatever the modes. Every message is queued; at the tick, each
link's messages up to its acknowledgement are applied in arrival order and the later ones wait for the
next tick. What a message acts on is then fixed by the order the GCS sent it in, not by when it arrived,
so the whole run, warm-up included, is a function of the seed at any host speed. Every aircraft then
also streams SYSTEM_TIME at 1 Hz from instant 0, so that the GCS has GPS time for its boot-clock offsets
before its first tick (:class:`autopilot_sim.emulator.Emulator` holds the ticks).
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autopilot_sim.aircraft import ROLL_TIME_CONSTANT_S, Aircraft, AircraftConfig
from autopilot_sim.camera import CameraConfig, GimbalCamera
from autopilot_sim.config import EmulatorConfig, NetworkConfig, TargetConfig, wind_from_speed_direction
from autopilot_sim.errors import EmulatorStartError
from autopilot_sim.mavlink.geo import LocalGeodetic
from autopilot_sim.mavlink.params import ParameterTable
from autopilot_sim.mavlink.streams import StreamScheduler
from autopilot_sim.mavlink.target import TargetEndpoint
from autopilot_sim.mavlink.vehicle import (
    DEFAULT_STREAM_INTERVALS_US,
    ID_ATTITUDE,
    ID_GLOBAL_POSITION_INT,
    ID_SYSTEM_TIME,
    AircraftEndpoint,
)
from autopilot_sim.messages import AircraftState, LoopTargets, TargetState
from autopilot_sim.modes import ModeLogic, ModeParams, Orbit
from autopilot_sim.navigation import (
    SIGMA_ALTITUDE_M,
    SIGMA_EULER_RAD,
    SIGMA_POSITION_M,
    NavigationError,
    NavigationNoiseConfig,
    true_pose,
)
from autopilot_sim.target_factory import make_target_behaviour
from autopilot_sim.truthlog import TruthLog
from autopilot_sim.wind import Wind
from mavlink_io import MavlinkMessage

if TYPE_CHECKING:  # the asyncio shell, importable from here as before the split (see __getattr__)
    from autopilot_sim.emulator import Emulator, run_emulator

__all__ = [
    "Emulator",
    "EmulatorConfig",
    "EmulatorStartError",
    "NetworkConfig",
    "TargetConfig",
    "World",
    "WorldOutput",
    "make_target_behaviour",
    "run_emulator",
    "wind_from_speed_direction",
]

_log = logging.getLogger("autopilot_sim.world")

_TRUTH_PERIOD_US = 100_000
#: The mode logic / navigation (orbit guidance) runs at 50 Hz, like ArduPlane's attitude-target
#: update; the autopilot's inner loops run every physics step. Input re-runs it at the next step.
_NAV_PERIOD_US = 20_000
_TARGET_MAX_STEP_US = 100_000


class _AircraftSlot:
    """Everything of one aircraft inside the world (private)."""

    __slots__ = (
        "aircraft",
        "camera",
        "endpoint",
        "index",
        "modes",
        "navigation",
        "sysid",
        "targets",
        "wind",
    )

    def __init__(
        self,
        index: int,
        aircraft: Aircraft,
        modes: ModeLogic,
        endpoint: AircraftEndpoint,
        camera: GimbalCamera,
        wind: Wind,
        navigation: NavigationError | None,
    ) -> None:
        self.navigation = navigation
        self.wind = wind
        self.index = index
        self.sysid = index + 1
        self.aircraft = aircraft
        self.modes = modes
        self.endpoint = endpoint
        self.camera = camera
        self.targets: LoopTargets | None = None

    @property
    def state(self) -> AircraftState:
        """The aircraft's truth state at the world clock (built on demand)."""
        return self.aircraft.state


#: (link index, source component, message). Links 0..n-1 are the aircraft, link n the target.
WorldOutput = tuple[int, int, MavlinkMessage]


class World:
    """The synchronous emulator core (see module docstring)."""

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        self.time_us = 0
        #: lockstep clock (aircraft 1's boot clock) minus world clock [us]
        self._lockstep_offset_us = config.boot_offset_us(0)
        self._step_us = config.step_us
        self._control_period_us = config.control_period_us
        self._dt_s = config.step_us * 1e-6
        self.geodetic = LocalGeodetic(config.origin)
        self.events: list[tuple[float, str]] = []
        self.truth: TruthLog | None = None
        target, apply = make_target_behaviour(config.target, config.origin, config.seed)
        self.target = target
        self.target_state: TargetState = target.state
        self.target_endpoint = TargetEndpoint(config.target.sysid, apply)
        self.target_index = config.n_aircraft
        mode_params = ModeParams(
            roll_limit_rad=math.radians(config.roll_limit_deg),
            loiter_radius_m=config.loiter_radius_m,
            cruise_airspeed_mps=config.airspeed_mps,
        )
        cam_cfg = CameraConfig(seed=config.seed)
        nav_cfg = NavigationNoiseConfig(correlation_time_s=config.nav_noise_tau_s, seed=config.seed)
        wind = config.wind.steady_ned_mps
        wind_cfg = replace(config.wind, seed=config.seed)
        cn, ce = self.target_state.north_m, self.target_state.east_m
        self.slots: list[_AircraftSlot] = []
        n = config.n_aircraft
        for i in range(n):
            bearing = 2.0 * math.pi * i / n  # separated phases on the warm-up circle
            alt = config.altitude_m(i)
            ac = Aircraft(
                AircraftConfig(
                    airframe=config.airframe,
                    north_m=cn + config.loiter_radius_m * math.cos(bearing),
                    east_m=ce + config.loiter_radius_m * math.sin(bearing),
                    altitude_m=alt,
                    airspeed_mps=config.airspeed_mps,
                    roll_limit_rad=math.radians(config.roll_limit_deg),
                    physics_rate_hz=config.physics_rate_hz,
                )
            )
            ac.start_circling((cn, ce), config.loiter_radius_m, True, alt, wind)
            orbit = Orbit(cn, ce, config.loiter_radius_m, True, alt)
            modes = ModeLogic(config.profile, mode_params, orbit)
            if config.initial_mode == "guided":
                modes.start_guided(orbit)
            params = ParameterTable(config.profile, i + 1, mode_params, config.camera_rate_hz)
            sysid = i + 1
            navigation = NavigationError(nav_cfg, i) if config.nav_noise == "paper" else None
            endpoint = AircraftEndpoint(
                sysid,
                config.profile,
                modes,
                params,
                self.geodetic,
                camera_interval_us=round(1e6 / config.camera_rate_hz),
                reject_stale_setpoints=config.lockstep,
                on_event=functools.partial(self._aircraft_event, sysid),
                navigation=navigation,
                boot_offset_us=config.boot_offset_us(i),
                unix_time_at_start_us=round(config.unix_time_at_start_s * 1e6),
            )
            if config.lockstep and config.lockstep_acks:
                # GPS time from instant 0 (ArduPlane's SRn_EXTRA3 default): the GCS's boot-clock
                # offsets come from it, not from arrival times, which in lockstep say nothing
                endpoint.streams = StreamScheduler({**DEFAULT_STREAM_INTERVALS_US, ID_SYSTEM_TIME: 1_000_000})
            self.slots.append(
                _AircraftSlot(
                    i, ac, modes, endpoint, GimbalCamera(cam_cfg, i), Wind(wind_cfg, stream=i), navigation
                )
            )
        self.roll_time_constant_s = ROLL_TIME_CONSTANT_S
        self._target_hb_next_us = 0
        self._next_nav_us = 0
        # Constant-velocity and evasive targets move exactly for a held acceleration whatever the
        # step (while Table 1's speed bound is not active; at the bound its projection acts once per
        # lazy step, <= 100 ms, instead of per physics step), so they are advanced lazily (when
        # observed, on input, at least every 100 ms); replay and casual drivers run their own
        # feedback at the physics rate.
        self._target_lazy = config.target.behaviour in ("constant-velocity", "evasive")
        self._target_pending_us = 0
        self.detections_sent = 0

    # -- truth log -------------------------------------------------------------------------------
    def open_truth_log(self, path: Path) -> None:
        c = self.config
        self.truth = TruthLog(
            path,
            {
                "origin": {"lat_deg": c.origin.lat_deg, "lon_deg": c.origin.lon_deg, "alt_m": c.origin.alt_m},
                "n_aircraft": c.n_aircraft,
                "wind_ned_mps": list(c.wind.steady_ned_mps),
                "gusts": c.wind.gusts,
                "target_behaviour": c.target.behaviour,
                "seed": c.seed,
                "airframe": c.airframe,
                "lockstep": c.lockstep,
                "roll_time_constant_s": self.roll_time_constant_s,
                "profile": c.profile.value,
                "target_sysid": c.target.sysid,
                "control_period_s": c.control_period_s,
                "nav_noise": c.nav_noise,
                "nav_noise_tau_s": c.nav_noise_tau_s,
                "boot_offsets_s": [c.boot_offset_us(i) / 1e6 for i in range(c.n_aircraft)],
                "nav_sigmas": {
                    "position_m": SIGMA_POSITION_M,
                    "altitude_m": SIGMA_ALTITUDE_M,
                    "euler_deg": math.degrees(SIGMA_EULER_RAD),
                }
                if c.nav_noise == "paper"
                else None,
            },
        )

    def close_truth_log(self) -> None:
        if self.truth is not None:
            self.truth.close()

    def _aircraft_event(self, sysid: int, text: str) -> None:
        self.record_event(f"aircraft {sysid}: {text}")

    def record_event(self, text: str) -> None:
        """Note an event at the current instant: kept in :attr:`events` (last 100), logged at INFO,
        and written to the truth log as an ``event`` record."""
        t = self.time_s
        self.events.append((t, text))
        del self.events[:-100]
        _log.info("t=%.2f s %s", t, text)
        if self.truth is not None:
            self.truth.event(t, text)

    # -- clock -----------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.time_us * 1e-6

    @property
    def time_boot_ms(self) -> int:
        return self.time_us // 1000

    @property
    def lockstep_time_us(self) -> int:
        """The lockstep clock (aircraft 1's boot clock; the world clock without offsets) [us]."""
        return self.time_us + self._lockstep_offset_us

    def is_tick(self) -> bool:
        """Whether the clock stands on a control tick (a multiple of Ts on the lockstep clock)."""
        return self.lockstep_time_us % self._control_period_us == 0

    @property
    def tick_index(self) -> int:
        return self.lockstep_time_us // self._control_period_us

    def initial_output(self) -> list[WorldOutput]:
        """Messages of instant 0 (call once before the first step)."""
        return self._emit()

    def step(self) -> list[WorldOutput]:
        """Advance by one physics step; returns the messages due at the new instant."""
        now_s = self.time_s
        dt = self._dt_s
        nav = self.time_us >= self._next_nav_us
        if nav:
            self._next_nav_us = (self.time_us // _NAV_PERIOD_US + 1) * _NAV_PERIOD_US
        for s in self.slots:
            ac = s.aircraft
            modes = s.modes
            if modes.has_timed_transitions:
                event = modes.update(ac.state, now_s)
                if event is not None:
                    s.endpoint.report_event(event)
                    s.targets = None
            targets = s.targets
            if nav or targets is None:
                targets = s.targets = modes.loop_targets(ac.state, now_s)
            wind = s.wind
            if wind.gusty:
                st = ac.state
                ac.advance(dt, targets, wind.step(dt, st.airspeed_mps, st.yaw_rad))
            else:
                ac.advance(dt, targets, wind.config.steady_ned_mps)
        self.time_us += self._step_us
        if self._target_lazy:
            self._target_pending_us += self._step_us
            if self._target_pending_us >= _TARGET_MAX_STEP_US:
                self._sync_target()
        else:
            self.target_state = self.target.step(dt)
        return self._emit()

    def _sync_target(self) -> None:
        """Bring a lazily stepped target up to the world clock (exact for a held acceleration)."""
        if self._target_pending_us:
            self.target_state = self.target.step(self._target_pending_us * 1e-6)
            self._target_pending_us = 0

    def _emit(self) -> list[WorldOutput]:
        now = self.time_us
        tick = self.is_tick()
        if not tick and (self.truth is None or now % _TRUTH_PERIOD_US != 0):
            # Fast path: most physics steps carry no telemetry instant.
            due = self._target_hb_next_us
            for s in self.slots:
                ep = s.endpoint
                due = min(due, ep.streams.next_due_us, ep.camera_streams.next_due_us)
            if now < due:
                return []
        out: list[WorldOutput] = []
        force = (ID_ATTITUDE, ID_GLOBAL_POSITION_INT) if tick and self.config.lockstep else ()
        truth = self.truth if now % _TRUTH_PERIOD_US == 0 or tick else None
        t_s = self.time_s
        self._sync_target()
        target_state = self.target_state
        for s in self.slots:
            ep = s.endpoint
            cam_hb, det_due = ep.camera_due(now)
            nav = s.navigation
            detection = (
                s.camera.measure(s.state, target_state, t_s, None if nav is None else nav.pose(s.state, now))
                if det_due
                else None
            )
            msgs = ep.telemetry(now, s.state, force=(*force, ID_GLOBAL_POSITION_INT) if detection else force)
            # GLOBAL_POSITION_INT (and ATTITUDE) first, then the detection of the same instant.
            out.extend((s.index, comp, m) for comp, m in msgs)
            if cam_hb:
                out.append((s.index, 100, ep.camera_heartbeat()))
            if detection is not None:
                out.append((s.index, 100, ep.tracking_status(detection)))
                self.detections_sent += 1
                if self.truth is not None:
                    self.truth.detection(t_s, s.sysid, detection)
            if truth is not None:
                nav_pose = true_pose(s.state) if nav is None else nav.pose(s.state, now)
                truth.aircraft(t_s, s.sysid, s.state, s.modes.mode_name, nav_pose)
        if truth is not None:
            truth.target(t_s, target_state)
        if now >= self._target_hb_next_us:
            out.append((self.target_index, 1, self.target_endpoint.heartbeat()))
            self._target_hb_next_us = (now // 1_000_000 + 1) * 1_000_000
        return out

    # -- inbound ---------------------------------------------------------------------------------
    def deliver(self, link: int, msg: MavlinkMessage) -> list[WorldOutput]:
        """Hand one decoded message received on ``link`` to its endpoint at the current instant."""
        if link == self.target_index:
            self._sync_target()  # a new acceleration acts from this instant on
            return [(link, c, m) for c, m in self.target_endpoint.handle(msg, self.time_us)]
        s = self.slots[link]
        s.targets = None  # input may change what the loops track: recompute at the next step
        return [(link, c, m) for c, m in s.endpoint.handle(msg, self.time_us, s.state)]

    def gcs_holds_clock(self) -> bool:
        """Lockstep: does the GCS pace every tick (every aircraft externally steered and an
        input-taking target already driven)? Before that, nothing waits for the GCS."""
        te = self.target_endpoint
        if te.takes_input and te.last_input_time_boot_ms is None:
            return False
        return all(s.modes.is_externally_steered for s in self.slots)

    def tick_satisfied(self, exempt: frozenset[int] = frozenset()) -> bool:
        """Lockstep: has the GCS answered the current tick (docs/INTERFACES.md section 2)?

        Aircraft (slot indices) in ``exempt`` do not hold this tick: those that entered GUIDED/OFFBOARD
        with the input applied at this very instant, whose HEARTBEAT reporting the mode has not been
        sent yet, so the GCS (which takes control only once it has seen that mode) cannot answer.
        """
        need_ms = self.lockstep_time_us // 1000
        for s in self.slots:
            if s.modes.is_externally_steered and s.index not in exempt:
                # this instant on the aircraft's own clock (what the GCS must have stamped)
                last = s.endpoint.last_setpoint_time_boot_ms
                if last is None or last < s.endpoint.boot_time_ms(self.time_us):
                    return False
        te = self.target_endpoint
        return not (
            te.takes_input and te.last_input_time_boot_ms is not None and te.last_input_time_boot_ms < need_ms
        )


def __getattr__(name: str) -> Any:
    # the asyncio shell at its import path from before the split (it imports this module)
    if name in ("Emulator", "run_emulator"):
        from autopilot_sim import emulator

        return getattr(emulator, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
