"""The emulator's world: one clock, physics stepping, telemetry scheduling, lockstep, the UDP shell.

Two layers, as everywhere in this project:

* :class:`World` is the synchronous core. It owns the aircraft (``autopilot_sim.Aircraft``), their
  mode logic, cameras and MAVLink endpoints, the ground target and its endpoint, and the world
  clock, an integer count of microseconds since the emulator started; every aircraft's
  ``time_boot_ms`` is that clock in ms plus its boot offset (``EmulatorConfig.boot_offsets_s``,
  default 0: one clock for all, as before). :meth:`World.step` advances everything by one physics step
  (1 / ``physics_rate_hz``, >= 100 Hz) and returns the datagrams' worth of messages due at the new
  instant; :meth:`World.deliver` feeds one received message to the addressed endpoint. No I/O, no
  wall clock: a run is a pure function of the config, the seed and the inputs delivered at each
  instant.
* :class:`Emulator` is the asyncio shell: one UDP socket per aircraft and one for the target
  (``mavlink_io.UdpTransport``), a receive task per socket and a clock task, all in one TaskGroup.
  The clock runs free at a requested real-time factor ("as fast as possible" when None) or in
  lockstep (docs/INTERFACES.md section 2).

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
before its first tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.aircraft import ROLL_TIME_CONSTANT_S, Aircraft, AircraftConfig
from autopilot_sim.camera import CameraConfig, GimbalCamera
from autopilot_sim.errors import EmulatorStartError, InvalidConfigError
from autopilot_sim.mavlink._ratelimit import RateLimitedLog
from autopilot_sim.mavlink.geo import DEFAULT_ORIGIN, LocalGeodetic, Origin
from autopilot_sim.mavlink.params import ParameterTable
from autopilot_sim.mavlink.streams import StreamScheduler
from autopilot_sim.mavlink.target import TargetEndpoint
from autopilot_sim.mavlink.vehicle import (
    DEFAULT_STREAM_INTERVALS_US,
    DEFAULT_UNIX_TIME_AT_START_US,
    ID_ATTITUDE,
    ID_GLOBAL_POSITION_INT,
    ID_SYSTEM_TIME,
    AircraftEndpoint,
)
from autopilot_sim.messages import AircraftState, LoopTargets, TargetState
from autopilot_sim.modes import ModeLogic, ModeParams, Orbit, Profile
from autopilot_sim.navigation import (
    SIGMA_ALTITUDE_M,
    SIGMA_EULER_RAD,
    SIGMA_POSITION_M,
    NavigationError,
    NavigationNoiseConfig,
    true_pose,
)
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
    TargetLimits,
)
from autopilot_sim.truthlog import TruthLog
from autopilot_sim.wind import Wind, WindConfig
from mavlink_io import (
    Address,
    DatagramTransport,
    MavlinkCodec,
    MavlinkMessage,
    SigningConfig,
    TransportClosedError,
    UdpTransport,
    signing_key_from_passphrase,
)

__all__ = [
    "Emulator",
    "EmulatorConfig",
    "EmulatorStartError",
    "NetworkConfig",
    "TargetConfig",
    "World",
    "make_target_behaviour",
    "run_emulator",
    "wind_from_speed_direction",
]

_log = logging.getLogger("autopilot_sim.world")

TargetKind = Literal["constant-velocity", "evasive", "replay", "casual"]
NavNoiseKind = Literal["paper", "none"]
_MAX_PEERS = 16
_TRUTH_PERIOD_US = 100_000
#: The mode logic / navigation (orbit guidance) runs at 50 Hz, like ArduPlane's attitude-target
#: update; the autopilot's inner loops run every physics step. Input re-runs it at the next step.
_NAV_PERIOD_US = 20_000
_TARGET_MAX_STEP_US = 100_000


def wind_from_speed_direction(speed_mps: float, from_deg: float, gusts: bool = False) -> WindConfig:
    """Wind of ``speed_mps`` [m/s] blowing FROM ``from_deg`` (meteorological, clockwise from North)."""
    to = math.radians(from_deg) + math.pi
    return WindConfig((speed_mps * math.cos(to), speed_mps * math.sin(to), 0.0), gusts)


@dataclass(frozen=True, slots=True)
class TargetConfig:
    """The ground vehicle.

    Attributes:
        behaviour: ``constant-velocity``, ``evasive`` (MAVLink acceleration input), ``replay`` (a
            recorded drive, ``log_path``) or ``casual`` (seeded random driver).
        north_m, east_m: start position, local NED [m] (the aircraft loiter about it at start).
        speed_mps, heading_deg: constant-velocity cruise speed [m/s] and course from North [deg].
        start_time_s: the target waits at rest until then (paper warm-up) [s].
        log_path: CSV/GPX drive for ``replay``.
        sysid: MAVLink system id of the target.
    """

    behaviour: TargetKind = "constant-velocity"
    north_m: float = 0.0
    east_m: float = 0.0
    speed_mps: float = 7.5
    heading_deg: float = 90.0
    start_time_s: float = 30.0
    log_path: Path | None = None
    sysid: int = 50

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(
            self.behaviour in ("constant-velocity", "evasive", "replay", "casual"),
            f"unknown target behaviour {self.behaviour!r}",
        )
        require(0.0 <= self.speed_mps <= TargetLimits().max_speed_mps, "target speed outside [0, 10] m/s")
        require(self.start_time_s >= 0.0, "target start time must be >= 0")
        require(1 <= self.sysid <= 255, "target sysid must be in 1..255")
        if self.behaviour == "replay":
            require(self.log_path is not None, "the replay target needs a drive log (CSV or GPX)")
            assert self.log_path is not None
            require(self.log_path.is_file(), f"target drive log {self.log_path} does not exist")


@dataclass(frozen=True, slots=True)
class NetworkConfig:
    """UDP endpoints (docs/INTERFACES.md section 1). Port 0 = ephemeral.

    Attributes:
        host: local address every socket binds.
        aircraft_base_port: aircraft j (1-based) binds base + j; 0 makes every aircraft ephemeral.
        target_port: the target's port (0 = ephemeral).
        gcs: where telemetry goes besides any peer that wrote to an endpoint; None = peers only.
    """

    host: str = "127.0.0.1"
    aircraft_base_port: int = 14580
    target_port: int = 14590
    gcs: Address | None = ("127.0.0.1", 14550)

    def __post_init__(self) -> None:
        require(0 <= self.aircraft_base_port <= 65000, "aircraft base port outside 0..65000")
        require(0 <= self.target_port <= 65535, "target port outside 0..65535")
        if self.gcs is not None:
            require(1 <= self.gcs[1] <= 65535, "GCS port outside 1..65535")

    def aircraft_port(self, sysid: int) -> int:
        return 0 if self.aircraft_base_port == 0 else self.aircraft_base_port + sysid


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Everything a run of the emulator depends on (validated; parse flags only in the CLI).

    Attributes:
        n_aircraft: number of camera aircraft (sysids 1..n).
        origin: world origin = every aircraft's HOME_POSITION.
        wind: constant wind and gusts.
        target: the ground vehicle.
        network: UDP endpoints.
        seed: seed of every random process (cameras, gusts, casual driver).
        airframe: ``6dof`` or ``kinematic``.
        duration_s: simulated seconds to run, None = until stopped.
        truth_log: JSON Lines truth log path, or None.
        real_time_factor: simulated seconds per wall second; None = as fast as possible.
        lockstep: hold the clock at each control tick for the GCS (docs/INTERFACES.md section 2).
        lockstep_timeout_s: wall-clock bound of each hold [s].
        lockstep_acks: in lockstep, hold every tick (warm-up included) until the GCS acknowledges it
            (module docstring, "Acknowledged lockstep"); the unheld cap then never applies.
        unheld_real_time_factor: in lockstep, the cap on simulated seconds per wall second while the
            GCS does not hold the clock (:meth:`World.gcs_holds_clock`: some aircraft not yet in
            GUIDED/OFFBOARD, or an input-taking target without its first input; and from the tick at
            which an aircraft entered GUIDED to the next, while the GCS confirms it), None = use
            ``real_time_factor`` throughout. Until the GCS holds the clock, nothing waits for its
            mode commands, so a world run free would take them at host-speed-dependent instants;
            capping only that phase keeps runs reproducible while the held phase runs as fast as the
            GCS answers.
        control_period_s: Ts, the control tick period [s].
        profile: ArduPlane or PX4 wire behaviour.
        signing_passphrase: MAVLink 2 signing passphrase (SHA-256 key); None = no signing.
        camera_rate_hz: CAMERA_TRACKING_GEO_STATUS rate [Hz].
        physics_rate_hz: world step rate [Hz] (>= 100; 1e6 / rate must be an integer of us).
        loiter_radius_m: WP_LOITER_RAD and the warm-up circle's radius [m].
        altitudes_m: altitude of each aircraft [m above origin]; shorter tuples repeat +5 m steps.
        airspeed_mps: cruise airspeed [m/s].
        roll_limit_deg: ROLL_LIMIT_DEG [deg].
        initial_mode: ``loiter`` (the paper's warm-up: LOITER / Hold about the target's start) or
            ``guided`` (ArduPlane only: GUIDED from t = 0, its own loiter on that same circle, so a
            lockstep run is held by the GCS from the first tick).
        nav_noise: ``paper`` (default, as in the paper's simulations): each aircraft's reported
            position, altitude and Euler angles carry the eq. (5)-(6) navigation error with the
            Table 1 sigmas (:mod:`autopilot_sim.navigation`), and its camera geolocates with that
            same noisy pose; ``none``: telemetry is the truth and the camera draws the Table 1
            pose noise itself, independently per frame (the emulator's behaviour before navigation
            noise existed).
        nav_noise_tau_s: correlation time of the navigation error [s] (0 = white).
        boot_offsets_s: per aircraft (index 0 = sysid 1), its boot clock minus the world clock [s],
            >= 0 and a whole number of ms (empty: all 0, one clock for all). In lockstep, aircraft
            1's offset must be a whole number of physics steps (its clock sets the tick instants).
        unix_time_at_start_s: GPS/UTC time at world time 0 [s since the Unix epoch] (SYSTEM_TIME).
    """

    n_aircraft: int = 2
    origin: Origin = DEFAULT_ORIGIN
    wind: WindConfig = field(default_factory=WindConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    seed: int = 0
    airframe: Literal["6dof", "kinematic"] = "6dof"
    duration_s: float | None = None
    truth_log: Path | None = None
    real_time_factor: float | None = 1.0
    lockstep: bool = False
    lockstep_timeout_s: float = 2.0
    lockstep_acks: bool = False
    unheld_real_time_factor: float | None = None
    control_period_s: float = 1.0
    profile: Profile = Profile.ARDUPILOT
    signing_passphrase: str | None = None
    camera_rate_hz: float = 5.0
    physics_rate_hz: float = 100.0
    loiter_radius_m: float = 60.0
    altitudes_m: tuple[float, ...] = (40.0, 45.0)
    airspeed_mps: float = 15.0
    roll_limit_deg: float = 35.0
    initial_mode: Literal["loiter", "guided"] = "loiter"
    nav_noise: NavNoiseKind = "paper"
    nav_noise_tau_s: float = 0.3
    boot_offsets_s: tuple[float, ...] = ()
    unix_time_at_start_s: float = DEFAULT_UNIX_TIME_AT_START_US * 1e-6

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(1 <= self.n_aircraft <= 20, "n_aircraft must be in 1..20")
        wn, we, wd = self.wind.steady_ned_mps
        require(
            math.hypot(wn, we) <= 20.0 and abs(wd) <= 5.0, "wind above 20 m/s horizontal or 5 m/s vertical"
        )
        require(
            self.airframe in ("6dof", "kinematic"),
            f"airframe must be 6dof or kinematic, not {self.airframe!r}",
        )
        require(self.duration_s is None or self.duration_s > 0.0, "duration must be positive")
        require(
            self.real_time_factor is None or 0.01 <= self.real_time_factor <= 10_000.0,
            "real-time factor must be in [0.01, 10000] (or None for as fast as possible)",
        )
        require(
            self.unheld_real_time_factor is None or 0.01 <= self.unheld_real_time_factor <= 10_000.0,
            "unheld real-time factor must be in [0.01, 10000] (or None for the real-time factor)",
        )
        require(0.05 <= self.lockstep_timeout_s <= 600.0, "lockstep timeout must be in [0.05, 600] s")
        require(0.01 <= self.control_period_s <= 60.0, "control period must be in [0.01, 60] s")
        require(0.1 <= self.camera_rate_hz <= 50.0, "camera rate must be in [0.1, 50] Hz")
        require(100.0 <= self.physics_rate_hz <= 2000.0, "physics rate must be in [100, 2000] Hz")
        step_us = 1e6 / self.physics_rate_hz
        require(abs(step_us - round(step_us)) < 1e-9, "1e6 / physics_rate_hz must be a whole number of us")
        ctl_us = self.control_period_s * 1e6
        require(
            abs(ctl_us - round(ctl_us)) < 1e-6 and round(ctl_us) % round(step_us) == 0,
            "the control period must be a whole number of physics steps",
        )
        require(self.loiter_radius_m >= 20.0, "loiter radius must be >= 20 m")
        require(
            len(self.altitudes_m) >= 1 and all(a > 5.0 for a in self.altitudes_m), "altitudes must be > 5 m"
        )
        require(8.0 <= self.airspeed_mps <= 40.0, "airspeed must be in [8, 40] m/s")
        require(5.0 <= self.roll_limit_deg <= 75.0, "roll limit must be in [5, 75] deg")
        require(self.initial_mode in ("loiter", "guided"), f"unknown initial mode {self.initial_mode!r}")
        require(
            self.initial_mode == "loiter" or self.profile is Profile.ARDUPILOT,
            "only the ArduPlane profile can start in GUIDED",
        )
        require(self.nav_noise in ("paper", "none"), f"unknown navigation noise {self.nav_noise!r}")
        require(0.0 <= self.nav_noise_tau_s <= 3600.0, "navigation noise tau must be in [0, 3600] s")
        if self.signing_passphrase is not None:
            require(len(self.signing_passphrase) > 0, "signing passphrase must not be empty")
        require(
            len(self.boot_offsets_s) in (0, self.n_aircraft),
            f"boot offsets: give one per aircraft ({self.n_aircraft}), got {len(self.boot_offsets_s)}",
        )
        for off in self.boot_offsets_s:
            require(0.0 <= off <= 1e6, f"boot offset {off!r} s outside [0, 1e6] s")
            require(abs(off * 1e3 - round(off * 1e3)) < 1e-6, f"boot offset {off!r} s is not a whole ms")
        if self.lockstep and self.boot_offsets_s:
            require(
                round(self.boot_offsets_s[0] * 1e6) % self.step_us == 0,
                "in lockstep, aircraft 1's boot offset must be a whole number of physics steps",
            )
        require(0.0 <= self.unix_time_at_start_s <= 4e9, "Unix start time outside [0, 4e9] s")
        if self.target.sysid <= self.n_aircraft:
            raise InvalidConfigError(f"target sysid {self.target.sysid} collides with an aircraft sysid")

    def altitude_m(self, index: int) -> float:
        """Altitude of aircraft ``index`` (0-based) [m]."""
        if index < len(self.altitudes_m):
            return self.altitudes_m[index]
        return self.altitudes_m[-1] + 5.0 * (index - len(self.altitudes_m) + 1)

    @property
    def step_us(self) -> int:
        return round(1e6 / self.physics_rate_hz)

    def boot_offset_us(self, index: int) -> int:
        """Boot clock minus world clock of aircraft ``index`` (0-based) [us]."""
        return round(self.boot_offsets_s[index] * 1e6) if self.boot_offsets_s else 0

    @property
    def control_period_us(self) -> int:
        return round(self.control_period_s * 1e6)


def _make_target(cfg: EmulatorConfig) -> tuple[TargetBehaviour, Callable[[float, float], None] | None]:
    return make_target_behaviour(cfg.target, cfg.origin, cfg.seed)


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
        target, apply = _make_target(config)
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


class _Link:
    """One UDP endpoint of the emulator: transport + codec + where to send (private)."""

    def __init__(
        self, name: str, transport: DatagramTransport, codec: MavlinkCodec, gcs: Address | None
    ) -> None:
        self.name = name
        self.transport = transport
        self.codec = codec
        self._gcs = gcs
        self._peers: dict[int, Address] = {}
        self._destinations: list[Address] = [] if gcs is None else [gcs]

    def note_peer(self, sysid: int, address: Address) -> None:
        if self._peers.get(sysid) == address:
            return
        if sysid not in self._peers and len(self._peers) >= _MAX_PEERS:
            self._peers.pop(next(iter(self._peers)))
        self._peers[sysid] = address
        dests = [] if self._gcs is None else [self._gcs]
        for a in self._peers.values():
            if a not in dests:
                dests.append(a)
        self._destinations = dests

    def send(self, component: int, message: MavlinkMessage) -> None:
        if not self._destinations:
            return
        data = self.codec.pack(message, source_component=component)
        for d in self._destinations:
            self.transport.send_to(data, d)


TransportFactory = Callable[[Address], "asyncio.Future[DatagramTransport] | Any"]


class Emulator:
    """The runnable emulator: sockets, receive tasks and the clock in one TaskGroup.

    Use as ``async with Emulator(config) as emu: await emu.wait_finished()`` or with
    :meth:`start` / :meth:`stop`. ``emu.addresses`` gives the bound (host, port) of each aircraft
    (index 0 = sysid 1) and ``emu.target_address`` the target's, useful with ephemeral ports.

    Args:
        config: the run.
        open_transport: async factory binding a datagram transport to an address (default
            ``UdpTransport.open``; tests may pass a ``MemoryNetwork``-backed one).
    """

    def __init__(
        self,
        config: EmulatorConfig,
        *,
        open_transport: Callable[[Address], Any] | None = None,
    ) -> None:
        self.config = config
        self.world = World(config)
        self._open_transport = open_transport or UdpTransport.open
        self._links: list[_Link] = []
        self._tg: asyncio.TaskGroup | None = None
        self._stop = asyncio.Event()
        self._finished = asyncio.Event()
        self._wake = asyncio.Event()
        self._pending: deque[tuple[int, MavlinkMessage]] = deque(maxlen=10_000)
        self.lockstep_timeouts = 0
        self._reject_log = RateLimitedLog(_log)
        self.wall_start: float | None = None
        self._signing = (
            None
            if config.signing_passphrase is None
            else SigningConfig(signing_key_from_passphrase(config.signing_passphrase), accept_unsigned=False)
        )

    # -- addresses -------------------------------------------------------------------------------
    @property
    def addresses(self) -> list[Address]:
        return [link.transport.local_address for link in self._links[: self.config.n_aircraft]]

    @property
    def target_address(self) -> Address:
        return self._links[self.config.n_aircraft].transport.local_address

    @property
    def links(self) -> list[_Link]:
        return self._links

    # -- lifecycle -------------------------------------------------------------------------------
    async def __aenter__(self) -> Emulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Bind the sockets, open the truth log and start the receive and clock tasks."""
        cfg = self.config
        net = cfg.network
        try:
            for s in self.world.slots:
                t = await self._open_transport((net.host, net.aircraft_port(s.sysid)))
                codec = MavlinkCodec(s.sysid, 1, signing=self._signing, on_rejected=self._rejected)
                self._links.append(_Link(f"aircraft {s.sysid}", t, codec, net.gcs))
            t = await self._open_transport((net.host, net.target_port))
            self._links.append(
                _Link(
                    "target",
                    t,
                    MavlinkCodec(cfg.target.sysid, 1, signing=self._signing, on_rejected=self._rejected),
                    net.gcs,
                )
            )
            if cfg.truth_log is not None:
                self.world.open_truth_log(cfg.truth_log)
        except (OSError, ValueError) as exc:
            self._close_links()
            raise EmulatorStartError(f"cannot start the emulator: {exc}") from exc
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()
        for i, link in enumerate(self._links):
            self._tg.create_task(self._receive_loop(i, link), name=f"autopilot-sim receive {link.name}")
        self._tg.create_task(self._clock_loop(), name="autopilot-sim clock")
        _log.info(
            "emulator started: %d aircraft at %s, target at %s:%d, GCS %s",
            cfg.n_aircraft,
            ", ".join(f"{h}:{p}" for h, p in self.addresses),
            *self.target_address,
            "none" if net.gcs is None else f"{net.gcs[0]}:{net.gcs[1]}",
        )

    def _rejected(self, peer: Hashable, reason: str) -> None:
        """Codec callback: a datagram (or part of it) was dropped (garbage, bad CRC, unsigned...)."""
        self._reject_log.warning(f"{peer}:{reason[:40]}", "dropped input from %s: %s", peer, reason)

    def request_stop(self) -> None:
        """Ask the clock to stop at the next step (safe from signal handlers)."""
        self._stop.set()
        self._wake.set()

    async def wait_finished(self) -> None:
        """Wait until the run ends (duration reached or stop requested)."""
        await self._finished.wait()

    async def stop(self) -> None:
        """Stop the clock, close the sockets, flush and close the truth log."""
        self.request_stop()
        tg, self._tg = self._tg, None
        try:
            if tg is not None:
                await self._finished.wait()
                self._close_links()
                await tg.__aexit__(None, None, None)
        finally:
            self._close_links()
            self.world.close_truth_log()

    def _close_links(self) -> None:
        for link in self._links:
            link.transport.close()

    # -- tasks -----------------------------------------------------------------------------------
    async def _receive_loop(self, index: int, link: _Link) -> None:
        while True:
            try:
                dgram = await link.transport.receive()
            except TransportClosedError:
                return
            for msg in link.codec.parse(dgram.data, dgram.source):
                link.note_peer(msg.get_srcSystem(), dgram.source)
                if self.config.lockstep_acks and self.config.lockstep:
                    self._pending.append((index, msg))
                    if _is_lockstep_ack(msg):
                        self._wake.set()
                elif self.config.lockstep and not self._holding:
                    self._pending.append((index, msg))
                else:
                    self._deliver(index, msg)

    _holding = False
    #: acknowledged lockstep: the target's link has had an acknowledgement (it holds ticks from then on)
    _target_acked = False
    #: aircraft (slot indices) that entered GUIDED/OFFBOARD at the latest tick (see _hold_at_tick)
    _switching: frozenset[int] = frozenset()

    def _deliver(self, index: int, msg: MavlinkMessage) -> None:
        for link_index, comp, m in self.world.deliver(index, msg):
            self._links[link_index].send(comp, m)
        self._wake.set()

    def _send(self, outputs: list[WorldOutput]) -> None:
        links = self._links
        for link_index, comp, m in outputs:
            links[link_index].send(comp, m)

    async def _clock_loop(self) -> None:
        try:
            await self._run_clock()
        except TransportClosedError:
            pass
        finally:
            self.world.close_truth_log()
            self._finished.set()

    async def _run_clock(self) -> None:
        cfg = self.config
        world = self.world
        end_us = None if cfg.duration_s is None else round(cfg.duration_s * 1e6)
        rtf = cfg.real_time_factor
        wall0 = time.monotonic()
        self.wall_start = wall0
        sim0_us = world.time_us
        self._send(world.initial_output())
        # acknowledged lockstep does not hold the first instant: what the GCS sends in answer to it
        # comes before its acknowledgement of the next tick, and acts there
        if cfg.lockstep and not cfg.lockstep_acks and world.is_tick():
            await self._hold_at_tick()
        while not self._stop.is_set():
            if end_us is not None and world.time_us >= end_us:
                break
            pace = self._pace_now()
            if pace != rtf:  # the pacing changed (GCS took or released the clock): restart its schedule
                rtf, wall0, sim0_us = pace, time.monotonic(), world.time_us
            # Free run yields to the event loop every `chunk` steps (about 10 ms of wall time).
            chunk_steps = max(1, round(0.01 * cfg.physics_rate_hz * (rtf if rtf is not None else 1.0)))
            if rtf is None:
                chunk_steps = max(1, round(0.1 * cfg.physics_rate_hz))  # 100 ms sim (~2 ms wall) per yield
            for _ in range(chunk_steps):
                self._send(world.step())
                if cfg.lockstep and world.is_tick():
                    break
                if end_us is not None and world.time_us >= end_us:
                    break
            at_end = end_us is not None and world.time_us >= end_us
            if cfg.lockstep and world.is_tick() and not at_end:
                await self._hold_at_tick()
            if rtf is not None:
                ahead_s = (world.time_us - sim0_us) * 1e-6 / rtf - (time.monotonic() - wall0)
                if ahead_s > 0.0:
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(ahead_s):
                            await self._stop.wait()
                    continue
            await asyncio.sleep(0)

    def _pace_now(self) -> float | None:
        """The real-time factor that applies now (EmulatorConfig.unheld_real_time_factor)."""
        cfg = self.config
        if cfg.lockstep and not cfg.lockstep_acks and cfg.unheld_real_time_factor is not None and (
            self._switching or not self.world.gcs_holds_clock()
        ):
            return cfg.unheld_real_time_factor
        return cfg.real_time_factor

    async def _hold_at_tick(self) -> None:
        """Lockstep: apply queued input, then hold until the tick is answered or the timeout passes."""
        if self.config.lockstep_acks:
            await self._hold_for_acks()
            return
        world = self.world
        self._holding = True
        try:
            steered = {s.index for s in world.slots if s.modes.is_externally_steered}
            while self._pending:
                self._deliver(*self._pending.popleft())
            # switched to GUIDED/OFFBOARD just now: the GCS has not seen the mode yet (tick_satisfied)
            exempt = frozenset(s.index for s in world.slots
                               if s.modes.is_externally_steered and s.index not in steered)
            # ... and until the next tick the GCS is still taking control: pace it as unheld
            self._switching = exempt
            await asyncio.sleep(0)  # let already-arrived datagrams in
            deadline = time.monotonic() + self.config.lockstep_timeout_s
            while not world.tick_satisfied(exempt) and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    self.lockstep_timeouts += 1
                    world.record_event(f"lockstep timeout at tick {world.tick_index}")
                    break
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(remaining):
                        await self._wake.wait()
        finally:
            self._holding = False

    async def _hold_for_acks(self) -> None:
        """Acknowledged lockstep: hold until every aircraft's link (and the target's, once it has had an
        acknowledgement) has one for this tick, then apply each link's messages up to it."""
        world = self.world
        n = self.config.n_aircraft
        need = [s.endpoint.boot_time_ms(world.time_us) for s in world.slots]
        need.append(world.lockstep_time_us // 1000)  # the target: the lockstep clock
        deadline = time.monotonic() + self.config.lockstep_timeout_s
        while True:
            links = set(range(n)) | ({n} if self._target_acked else set())
            done = {i for i, m in self._pending if _is_lockstep_ack(m) and int(m.time_boot_ms) >= need[i]}
            if links <= done or self._stop.is_set():
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self.lockstep_timeouts += 1
                world.record_event(f"lockstep timeout at tick {world.tick_index}")
                done = set(range(n + 1))  # apply everything that came
                break
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await self._wake.wait()
        # each link's messages up to its acknowledgement act now, the later ones at the next tick; a
        # target that does not acknowledge (yet) takes all that came, as in plain lockstep
        later: deque[tuple[int, MavlinkMessage]] = deque(maxlen=self._pending.maxlen)
        acked: set[int] = set()
        for i, m in self._pending:
            if i in acked or (i not in done and i != n):
                later.append((i, m))
            elif _is_lockstep_ack(m):
                self._target_acked = self._target_acked or i == n
                if i in done and int(m.time_boot_ms) >= need[i]:
                    acked.add(i)
            else:
                self._deliver(i, m)
        self._pending = later


def _is_lockstep_ack(msg: MavlinkMessage) -> bool:
    """A GCS's acknowledgement of a lockstep tick (docs/INTERFACES.md section 2)."""
    return bool(msg.get_type() == "NAMED_VALUE_INT" and msg.name == LOCKSTEP_ACK_NAME)


#: NAMED_VALUE_INT name of a GCS's tick acknowledgement (acknowledged lockstep).
LOCKSTEP_ACK_NAME = "LOCKSTEP"


async def run_emulator(
    config: EmulatorConfig, *, on_started: Callable[[Emulator], None] | None = None
) -> Emulator:
    """Run the emulator until its duration ends or it is cancelled; returns it (with its counters)."""
    emu = Emulator(config)
    async with emu:
        if on_started is not None:
            on_started(emu)
        await emu.wait_finished()
    return emu
