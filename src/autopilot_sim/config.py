"""The emulator's configuration: the run, its ground target and its UDP endpoints (frozen, validated;
flags are parsed only in :mod:`autopilot_sim.cli`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.errors import InvalidConfigError
from autopilot_sim.mavlink.geo import DEFAULT_ORIGIN, Origin
from autopilot_sim.mavlink.vehicle import DEFAULT_UNIX_TIME_AT_START_US
from autopilot_sim.modes import Profile
from autopilot_sim.target import TargetLimits
from autopilot_sim.wind import WindConfig
from mavlink_io import Address

__all__ = ["EmulatorConfig", "NavNoiseKind", "NetworkConfig", "TargetConfig", "TargetKind",
           "wind_from_speed_direction"]

TargetKind = Literal["constant-velocity", "evasive", "replay", "casual"]
NavNoiseKind = Literal["paper", "none"]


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
            (:mod:`autopilot_sim.world`, "Acknowledged lockstep"); the unheld cap then never applies.
        unheld_real_time_factor: in lockstep, the cap on simulated seconds per wall second while the GCS
            does not hold the clock (:meth:`autopilot_sim.world.World.gcs_holds_clock`: some aircraft
            not yet in GUIDED/OFFBOARD, or an input-taking target without its first input; and from the
            tick at which an aircraft entered GUIDED to the next, while the GCS confirms it), None = use
            ``real_time_factor`` throughout. Until the GCS holds the clock, nothing waits for its mode
            commands, so a world run free would take them at host-speed-dependent instants; capping only
            that phase keeps runs reproducible while the held phase runs as fast as the GCS answers.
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


