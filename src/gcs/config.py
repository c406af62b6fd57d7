"""Frozen, validated configuration of the daemon.

One TOML file with one table per section (``[link]``, ``[engagement]``, ``[planner]``, ``[safety]``,
``[setpoints]``, ``[mqtt]``, ``[recorder]``, ``[origin]``, ``[web]``); every option is also a CLI flag
``--<section>-<option>`` (underscores as dashes), see :mod:`gcs.cli`. The defaults fly the bundled
emulator on loopback with no file at all. Parsing happens only at the entry points; everything else
receives a :class:`GcsConfig`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.authority import parse_pin
from gcs.errors import ConfigError
from planner.params import (
    DAEMON_LAMBDA_D,
    DAEMON_LAMBDA_D_ONE_AIRCRAFT,
    DAEMON_MHE_RESIDUAL_WEIGHTS,
    FIRST_ORDER_POLICIES,
    MHE_RESIDUAL_WEIGHTS,
    RESTART_RULES,
)

__all__ = [
    "SECTIONS",
    "EngagementConfig",
    "GcsConfig",
    "LinkConfig",
    "MqttConfig",
    "OriginConfig",
    "PlannerConfig",
    "RecorderConfig",
    "SafetyConfig",
    "SetpointConfig",
    "WebConfig",
    "load_config",
]


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


def _check_address(text: str, what: str) -> None:
    host, sep, port = text.rpartition(":")
    _check(
        bool(sep and host and port.isdigit() and 0 <= int(port) <= 65535),
        f"{what}: {text!r} is not host:port",
    )


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """MAVLink links.

    Attributes:
        listen: local UDP addresses to bind and listen on (udpin); vehicles are learnt from packets.
        connect: remote UDP addresses to send to first (udpout), from an ephemeral local port.
        gcs_sysid, gcs_compid: our MAVLink identity (QGC convention 255/190).
        heartbeat_period_s: period of the GCS HEARTBEAT [s].
        link_timeout_s: silence after which an aircraft counts as lost [s] (wall clock).
        command_timeout_s: wait for a COMMAND_ACK before a retry [s].
        command_retries: retries after the first attempt (confirmation incremented each time).
        mode_confirm_timeout_s: wait for a HEARTBEAT reporting a requested mode [s].
        request_streams: send SET_MESSAGE_INTERVAL for the telemetry we use.
        telemetry_rate_hz: requested rate of ATTITUDE and GLOBAL_POSITION_INT [Hz].
        signing_passphrase: MAVLink 2 signing secret as a MAVProxy passphrase (SHA-256); empty = off.
        signing_key_hex: the 32-byte signing secret as 64 hex digits (overrides the passphrase).
        signing_link_id: link id of our signatures.
        signing_required: refuse unsigned incoming packets (badly signed and replayed ones are
            refused whenever a key is set).
        pinned_addresses: ``"sysid=host:port"`` (or ``"sysid/compid=host:port"`` for one component):
            packets claiming that sysid (component) from any other address are refused, whatever
            their signature. Empty: routes are learnt (docs/SAFETY.md).
        receive_buffer_bytes: SO_RCVBUF asked for each UDP socket (the kernel may cap it at
            net.core.rmem_max; the granted size is in the statistics); 0 keeps the system default.
        lockstep_acks: acknowledge each tick to every aircraft (and to an evasive target once driven)
            with a NAMED_VALUE_INT ``LOCKSTEP`` after the tick's setpoints, so that an emulator in
            acknowledged lockstep holds every tick for us, warm-up included (docs/INTERFACES.md
            section 2). Off for real aircraft.
    """

    listen: tuple[str, ...] = ("127.0.0.1:14550",)
    connect: tuple[str, ...] = ()
    gcs_sysid: int = 255
    gcs_compid: int = 190
    heartbeat_period_s: float = 1.0
    link_timeout_s: float = 3.0
    command_timeout_s: float = 0.5
    command_retries: int = 3
    mode_confirm_timeout_s: float = 3.0
    request_streams: bool = True
    telemetry_rate_hz: float = 10.0
    signing_passphrase: str = ""
    signing_key_hex: str = ""
    signing_link_id: int = 0
    signing_required: bool = False
    pinned_addresses: tuple[str, ...] = ()
    receive_buffer_bytes: int = 4 * 1024 * 1024
    lockstep_acks: bool = False

    def __post_init__(self) -> None:
        _check(bool(self.listen or self.connect), "link: need at least one listen or connect address")
        for pin in self.pinned_addresses:
            try:
                parse_pin(pin)
            except ValueError as exc:
                raise ConfigError(f"link.pinned_addresses: {exc}") from None
        _check(0 <= self.receive_buffer_bytes <= 1 << 30, "link.receive_buffer_bytes must be in 0..2**30")
        for a in self.listen:
            _check_address(a, "link.listen")
        for a in self.connect:
            _check_address(a, "link.connect")
        _check(1 <= self.gcs_sysid <= 255 and 0 <= self.gcs_compid <= 255, "link: bad gcs sysid/compid")
        for name in (
            "heartbeat_period_s",
            "link_timeout_s",
            "command_timeout_s",
            "mode_confirm_timeout_s",
            "telemetry_rate_hz",
        ):
            _check(getattr(self, name) > 0.0, f"link.{name} must be > 0")
        _check(0 <= self.command_retries <= 20, "link.command_retries must be in 0..20")
        _check(0 <= self.signing_link_id <= 255, "link.signing_link_id must be in 0..255")
        if self.signing_key_hex:
            try:
                key = bytes.fromhex(self.signing_key_hex)
            except ValueError:
                raise ConfigError("link.signing_key_hex is not hexadecimal") from None
            _check(len(key) == 32, "link.signing_key_hex must be 32 bytes (64 hex digits)")
        _check(not self.signing_required or self.signing_enabled, "link.signing_required needs a signing key")

    @property
    def signing_enabled(self) -> bool:
        return bool(self.signing_key_hex or self.signing_passphrase)


@dataclass(frozen=True, slots=True)
class EngagementConfig:
    """Which aircraft and how to engage them.

    Attributes:
        sysids: MAVLink system ids of the tracking aircraft (all must be connected to engage).
        target_sysid: system id of the emulated ground target (evasive input only).
        auto_engage: engage as soon as every aircraft is connected and flying and the target is seen;
            otherwise wait for an operator ``engage`` command (MQTT).
        profile: ``ardupilot`` (GUIDED, roll-only SET_ATTITUDE_TARGET) or ``px4`` (OFFBOARD, roll +
            pitch + thrust with a pre-stream).
        require_armed: "flying" includes the armed flag of the HEARTBEAT.
        lost_aircraft_policy: ``continue`` (plan for the others) or ``disengage`` (stop commanding all).
        detection_wait_s: after a tick's telemetry, wait at most this long (wall) for the detections of
            the same instant from cameras that reported at the previous tick [s].
        evasive_target: EXPERIMENTS ONLY: send the planner's worst-case target acceleration to the
            emulated target (SET_POSITION_TARGET_LOCAL_NED).
        tick_wait_s: when some aircraft have reported a tick's instant and others have not, plan anyway
            this long (wall) after the first did, with the laggards' latest states [s].
    """

    sysids: tuple[int, ...] = (1, 2)
    target_sysid: int = 50
    auto_engage: bool = True
    profile: str = "ardupilot"
    require_armed: bool = True
    lost_aircraft_policy: str = "continue"
    evasive_target: bool = False
    detection_wait_s: float = 0.05
    tick_wait_s: float = 0.25

    def __post_init__(self) -> None:
        _check(len(self.sysids) >= 1, "engagement.sysids must not be empty")
        _check(len(set(self.sysids)) == len(self.sysids), "engagement.sysids must be distinct")
        _check(all(1 <= s <= 254 for s in self.sysids), "engagement.sysids must be in 1..254")
        _check(
            1 <= self.target_sysid <= 254 and self.target_sysid not in self.sysids,
            "engagement.target_sysid must be in 1..254 and not an aircraft",
        )
        _check(self.profile in ("ardupilot", "px4"), "engagement.profile must be 'ardupilot' or 'px4'")
        _check(
            self.lost_aircraft_policy in ("continue", "disengage"),
            "engagement.lost_aircraft_policy must be 'continue' or 'disengage'",
        )
        _check(0.0 <= self.detection_wait_s <= 0.5, "engagement.detection_wait_s must be in [0, 0.5]")
        _check(0.0 <= self.tick_wait_s <= 1.0, "engagement.tick_wait_s must be in [0, 1]")


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """The planner and the TrackingParams fed to it.

    Attributes:
        kind: ``minmax`` (MpcMhe, eq. 11) or ``standoff`` (baseline).
        sample_period_s: T_s, the control tick on vehicle time [s].
        airspeeds_mps: s_j per aircraft; empty = 15 m/s each (Table 1); one value = same for all.
        altitudes_m: h_j above the ground per aircraft; empty = from telemetry at the first tick.
        roll_bandwidth_per_s: alpha_phi of eq. (2) [1/s], the same for all aircraft. The default is
            1 / 0.46 s, the roll time constant identified from the bundled emulator's step response
            (``autopilot_sim.ROLL_TIME_CONSTANT_S``); identify your own aircraft's and set it.
        heading_rate_gain_mps2: alpha_g of eq. (2), the heading rate per unit roll and inverse
            airspeed, psi_dot = (alpha_g / s) phi [m/s^2]. The paper takes gravity (9.81, the default):
            a coordinated turn in the small-angle approximation. An autopilot whose aircraft turns
            more slowly at a given bank (sideslip, a loose turn coordination) flies wider than
            planned: identify it from flight (the course rate against roll, docs/SITL.md) and set it.
        max_roll_deg: u_bar [deg], also the hard clamp on every command sent.
        beta1, beta2: weights of the stage cost g(x), eq. (9) (Table 1).
        lambda_u, lambda_n: weights of eq. (10) (Table 1).
        lambda_d: target-acceleration weight of eq. (10). Default 55, not Table 1's 10: with 10 the
            max player's problem is not concave where the target's constraints are inactive and only
            about half of the steps reach a genuine local min-max point (the rest fall back to the
            previous plan); of the values tried, 55 is the smallest that converges on nearly every step
            of every case and seed (``planner-bench --lambda-d 55 --seeds 3``; figures in
            docs/RESULTS.md and docs/SOLVER.md). Set 10, with mhe_residual_weights = "paper", to fly
            the paper's formulation.
        lambda_d_one_aircraft: lambda_d when the plan is for one aircraft (one configured, or the
            only one left of a team): a lone aircraft's stage cost g = (beta1 + beta2) r^2 is about
            twice as convex in the target's position as a pair's, so the target's problem needs more
            concavity: with 55 a lone aircraft's steps converge markedly less often, with 80 on all of
            them (``planner-bench --aircraft 1 --mhe-residual-weights noise --seeds 3 --lambda-d 80``;
            figures in docs/SOLVER.md, "The lone aircraft's weight").
        mhe_residual_weights: ``noise`` (default) weighs each aircraft's heading and roll residual in
            eq. (10)'s measurement term by (sigma_position / sigma_euler)^2, so that the estimator
            cannot trade an initial-heading error for a crosswind; ``paper`` is the plain norm of eq.
            (10). ``noise`` gives a markedly better wind estimate (docs/SOLVER.md, "noise-weighted MHE
            residuals"). ``noise`` needs both sigmas > 0.
        past_horizon, future_horizon: L and K.
        max_iterations, max_attempts, time_budget_s, seed: solver options.
        first_order_policy: ``fallback`` (default) flies only verified local min-max points and the
            previous plan's next input otherwise; ``apply`` stops each attempt at its first
            first-order stationary point and applies it even when it is not verified (the paper's
            "% converge" read as a first-order test). See planner.params.SolverOptions, docs/SOLVER.md.
        restart_rule: ``daemon`` (default: capped attempts, cold and boundary starts, time_budget_s)
            or ``paper`` (140 iterations for every attempt, random restarts, T_s of wall time; for
            reproducing the paper, not for live flight, where a step may then take up to T_s).
        sigma_position_m, sigma_altitude_m, sigma_euler_deg: geolocation noise of eq. (6).
        worker: ``process`` (a separate process: a crash or a long solve cannot stall the event loop)
            or ``thread``.
    """

    kind: str = "minmax"
    sample_period_s: float = 1.0
    airspeeds_mps: tuple[float, ...] = ()
    altitudes_m: tuple[float, ...] = ()
    roll_bandwidth_per_s: float = 1.0 / 0.46
    heading_rate_gain_mps2: float = 9.81
    max_roll_deg: float = 35.0
    beta1: float = 0.04
    beta2: float = 0.002
    lambda_u: float = 5.0
    lambda_d: float = DAEMON_LAMBDA_D
    lambda_d_one_aircraft: float = DAEMON_LAMBDA_D_ONE_AIRCRAFT
    lambda_n: float = 40.0
    mhe_residual_weights: str = DAEMON_MHE_RESIDUAL_WEIGHTS
    past_horizon: int = 8
    future_horizon: int = 10
    max_iterations: int = 140
    max_attempts: int = 5
    time_budget_s: float = 0.5
    seed: int = 0
    first_order_policy: str = "fallback"
    restart_rule: str = "daemon"
    sigma_position_m: float = 2.5
    sigma_altitude_m: float = 4.0
    sigma_euler_deg: float = 3.0
    worker: str = "process"

    def __post_init__(self) -> None:
        _check(self.worker in ("process", "thread"), "planner.worker must be 'process' or 'thread'")
        _check(self.kind in ("minmax", "standoff"), "planner.kind must be 'minmax' or 'standoff'")
        _check(self.mhe_residual_weights in MHE_RESIDUAL_WEIGHTS,
               f"planner.mhe_residual_weights must be one of {', '.join(MHE_RESIDUAL_WEIGHTS)}")
        _check(self.mhe_residual_weights == "paper" or min(self.sigma_position_m, self.sigma_euler_deg) > 0.0,
               'planner.mhe_residual_weights = "noise" weighs residuals by the noise: it needs '
               'sigma_position_m > 0 and sigma_euler_deg > 0 (or set "paper")')
        _check(self.first_order_policy in FIRST_ORDER_POLICIES,
               f"planner.first_order_policy must be one of {', '.join(FIRST_ORDER_POLICIES)}")
        _check(self.restart_rule in RESTART_RULES,
               f"planner.restart_rule must be one of {', '.join(RESTART_RULES)}")
        _check(self.sample_period_s > 0.0, "planner.sample_period_s must be > 0")
        _check(all(s > 0.0 for s in self.airspeeds_mps), "planner.airspeeds_mps must be > 0")
        _check(all(h > 0.0 for h in self.altitudes_m), "planner.altitudes_m must be > 0")
        _check(self.roll_bandwidth_per_s > 0.0, "planner.roll_bandwidth_per_s must be > 0")
        _check(0.0 < self.heading_rate_gain_mps2 <= 50.0, "planner.heading_rate_gain_mps2 must be in (0, 50]")
        _check(0.0 < self.max_roll_deg < 89.0, "planner.max_roll_deg must be in (0, 89)")
        for name in ("beta1", "beta2", "lambda_u", "lambda_d", "lambda_d_one_aircraft", "lambda_n"):
            _check(getattr(self, name) > 0.0, f"planner.{name} must be > 0")
        _check(self.past_horizon >= 1 and self.future_horizon >= 1, "planner horizons must be >= 1")
        _check(self.max_iterations >= 1 and self.max_attempts >= 1, "planner iterations/attempts >= 1")
        _check(0.0 < self.time_budget_s < self.sample_period_s, "planner.time_budget_s must be in (0, T_s)")
        _check(
            min(self.sigma_position_m, self.sigma_altitude_m, self.sigma_euler_deg) >= 0.0,
            "planner sigmas must be >= 0",
        )

    @property
    def max_roll_rad(self) -> float:
        return math.radians(self.max_roll_deg)


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Failsafes.

    Attributes:
        max_detection_age_s: a camera detection older than this (vehicle time) is not used; with none
            left, commanding stops and the aircraft fall back to their own loiter.
        max_state_age_s: an aircraft whose latest telemetry is older than this (vehicle time) at a tick
            is left out of the plan for that tick (a team change) and not commanded.
        max_consecutive_failures: planner steps in a row without a flown solve (CONVERGED, or STATIONARY
            under first_order_policy = "apply") before disengaging.
        disengage_mode: after a disengagement: ``none`` (leave the mode; the autopilot loiters when
            setpoints stop), ``loiter`` or ``rtl`` (command that mode).
        resume_on_control_mode: an aircraft whose mode someone else changed (commanding stopped at
            once) is commanded again when its HEARTBEAT shows the control mode (GUIDED / OFFBOARD)
            again, set by someone else; off: only an operator ``engage`` brings it back.
        reengage_after_reboot: a rebooted aircraft (a new boot session) is a new aircraft: acquired,
            warmed up and engaged again like at start-up (under ``auto_engage``); off: left alone
            until an operator ``engage``.
    """

    max_detection_age_s: float = 2.5
    max_state_age_s: float = 1.0
    max_consecutive_failures: int = 5
    disengage_mode: str = "none"
    resume_on_control_mode: bool = False
    reengage_after_reboot: bool = True

    def __post_init__(self) -> None:
        _check(self.max_detection_age_s > 0.0, "safety.max_detection_age_s must be > 0")
        _check(self.max_state_age_s > 0.0, "safety.max_state_age_s must be > 0")
        _check(self.max_consecutive_failures >= 1, "safety.max_consecutive_failures must be >= 1")
        _check(self.disengage_mode in ("none", "loiter", "rtl"), "safety.disengage_mode: none|loiter|rtl")


@dataclass(frozen=True, slots=True)
class SetpointConfig:
    """Setpoint streaming.

    Attributes:
        rate_hz: SET_ATTITUDE_TARGET repetition rate on vehicle time [Hz] (ArduPlane holds 3 s).
        px4_pitch_deg, px4_thrust: the pitch and thrust sent with roll in the PX4 profile.
        px4_prestream_s: PX4 needs setpoints streaming this long before OFFBOARD is accepted [s].
    """

    rate_hz: float = 5.0
    px4_pitch_deg: float = 2.0
    px4_thrust: float = 0.55
    px4_prestream_s: float = 1.5

    def __post_init__(self) -> None:
        _check(0.5 <= self.rate_hz <= 50.0, "setpoints.rate_hz must be in [0.5, 50]")
        _check(abs(self.px4_pitch_deg) < 30.0, "setpoints.px4_pitch_deg must be within +-30")
        _check(0.0 <= self.px4_thrust <= 1.0, "setpoints.px4_thrust must be in [0, 1]")
        _check(self.px4_prestream_s >= 1.0, "setpoints.px4_prestream_s must be >= 1 (PX4 rule)")


@dataclass(frozen=True, slots=True)
class MqttConfig:
    """Optional MQTT bridge (schema: docs/MQTT.md).

    Attributes:
        enabled: connect to the broker.
        host, port: broker address.
        topic_prefix: every topic starts with it (``<prefix>/detections``, ``<prefix>/state``...).
        client_id: MQTT client identifier (empty: generated).
        username, password: credentials (empty: anonymous).
        tls: use TLS; ca_file, cert_file, key_file: PEM paths (empty: system defaults / none).
        keepalive_s: MQTT keepalive [s]; reconnect_s: wait between connection attempts [s].
    """

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 1883
    topic_prefix: str = "gcs"
    client_id: str = ""
    username: str = ""
    password: str = ""
    tls: bool = False
    ca_file: str = ""
    cert_file: str = ""
    key_file: str = ""
    keepalive_s: int = 30
    reconnect_s: float = 2.0

    def __post_init__(self) -> None:
        _check(1 <= self.port <= 65535, "mqtt.port must be in 1..65535")
        _check(
            bool(self.topic_prefix) and not any(c in self.topic_prefix for c in "#+"),
            "mqtt.topic_prefix must be non-empty without wildcards",
        )
        _check(self.keepalive_s >= 1 and self.reconnect_s > 0.0, "mqtt keepalive/reconnect must be > 0")
        _check(bool(self.cert_file) == bool(self.key_file), "mqtt.cert_file and key_file go together")


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    """Recordings and logs.

    Attributes:
        tlog: path of the .tlog of all MAVLink traffic (empty: none).
        run_log: path of the JSON Lines run log (docs/INTERFACES.md section 4; empty: none).
        log_level: DEBUG, INFO, WARNING or ERROR.
        log_json: structured (JSON) log lines on stderr instead of plain text.
    """

    tlog: str = ""
    run_log: str = ""
    log_level: str = "INFO"
    log_json: bool = False

    def __post_init__(self) -> None:
        _check(self.log_level in ("DEBUG", "INFO", "WARNING", "ERROR"), "recorder.log_level is invalid")


@dataclass(frozen=True, slots=True)
class OriginConfig:
    """Local ENU origin; NaN (the default) = the first aircraft's HOME_POSITION.

    Attributes:
        lat_deg, lon_deg: WGS-84 [deg]; alt_m: AMSL [m].
    """

    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan

    def __post_init__(self) -> None:
        given = [math.isfinite(v) for v in (self.lat_deg, self.lon_deg, self.alt_m)]
        _check(all(given) or not any(given), "origin: give lat_deg, lon_deg and alt_m together or none")
        if all(given):
            _check(-90 <= self.lat_deg <= 90 and -180 <= self.lon_deg <= 180, "origin out of range")

    @property
    def is_set(self) -> bool:
        return math.isfinite(self.lat_deg)


_LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True, slots=True)
class WebConfig:
    """The operator's live view in a browser (:mod:`gcs.web`, docs/WEB.md), off by default.

    Attributes:
        enabled: serve the view from the daemon (``gcs run --web HOST:PORT`` sets all three).
        bind, port: HTTP address (port 0: ephemeral). Only loopback unless a token is configured:
            the page can engage and disengage the aircraft.
        token: the secret an engage/disengage request must carry (empty: a random one, printed on
            stderr at start).
        aircraft_rate_hz: aircraft positions are pushed at the telemetry rate, throttled to this [Hz].
    """

    enabled: bool = False
    bind: str = "127.0.0.1"
    port: int = 8080
    token: str = ""
    aircraft_rate_hz: float = 5.0

    def __post_init__(self) -> None:
        _check(0 <= self.port <= 65535, "web.port must be in 0..65535")
        _check(bool(self.bind), "web.bind must not be empty")
        _check(
            self.bind in _LOOPBACK_HOSTS or len(self.token) >= 16,
            "web.bind off loopback needs a configured web.token of at least 16 characters",
        )
        _check(0.2 <= self.aircraft_rate_hz <= 50.0, "web.aircraft_rate_hz must be in [0.2, 50]")


@dataclass(frozen=True, slots=True)
class GcsConfig:
    """The whole daemon configuration."""

    link: LinkConfig = field(default_factory=LinkConfig)
    engagement: EngagementConfig = field(default_factory=EngagementConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    setpoints: SetpointConfig = field(default_factory=SetpointConfig)
    mqtt: MqttConfig = field(default_factory=MqttConfig)
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    origin: OriginConfig = field(default_factory=OriginConfig)
    web: WebConfig = field(default_factory=WebConfig)

    def __post_init__(self) -> None:
        n = len(self.engagement.sysids)
        for name in ("airspeeds_mps", "altitudes_m"):
            values = getattr(self.planner, name)
            _check(len(values) in (0, 1, n), f"planner.{name} needs 0, 1 or {n} values")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> GcsConfig:
        """Build from a nested mapping (a parsed TOML document); unknown keys are errors."""
        unknown = set(data) - set(SECTIONS)
        _check(not unknown, f"unknown config section(s): {sorted(unknown)}")
        sections: dict[str, Any] = {}
        for name, section_type in SECTIONS.items():
            raw = data.get(name, {})
            _check(isinstance(raw, Mapping), f"config section [{name}] must be a table")
            sections[name] = _build_section(section_type, name, raw)
        return cls(**sections)

    def with_overrides(self, overrides: Mapping[str, Mapping[str, Any]]) -> GcsConfig:
        """A copy with ``{section: {option: value}}`` replaced (values already typed)."""
        sections = {name: getattr(self, name) for name in SECTIONS}
        for name, values in overrides.items():
            if values:
                _check(name in SECTIONS, f"unknown config section {name!r}")
                sections[name] = _build_section(SECTIONS[name], name, {**_as_dict(sections[name]), **values})
        return GcsConfig(**sections)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        return {name: _as_dict(getattr(self, name)) for name in SECTIONS}

    def as_toml(self) -> str:
        """The configuration as a TOML document that :func:`load_config` reads back unchanged."""
        return "\n".join(
            f"[{name}]\n" + "".join(f"{key} = {_toml_value(value)}\n" for key, value in options.items())
            for name, options in self.as_dict().items()
        )


SECTIONS: dict[str, type[Any]] = {
    "link": LinkConfig,
    "engagement": EngagementConfig,
    "planner": PlannerConfig,
    "safety": SafetyConfig,
    "setpoints": SetpointConfig,
    "mqtt": MqttConfig,
    "recorder": RecorderConfig,
    "origin": OriginConfig,
    "web": WebConfig,
}


def _toml_value(value: Any) -> str:
    """One option's value in TOML syntax (the option types of :func:`coerce`: bool, int, float, str
    and tuples of them)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        # a JSON string with raw UTF-8 is a TOML basic string, once DEL (legal in JSON) is escaped
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError(f"cannot write {value!r} as TOML")


def _as_dict(section: Any) -> dict[str, Any]:
    return {f.name: getattr(section, f.name) for f in dataclasses.fields(section)}


def field_types(section_type: type[Any]) -> dict[str, Any]:
    """Resolved type of each option of a section (for the CLI and the TOML coercion)."""
    hints = typing.get_type_hints(section_type)
    return {f.name: hints[f.name] for f in dataclasses.fields(section_type)}


def coerce(value: Any, kind: Any, where: str) -> Any:
    """Convert a TOML or CLI value to the option's type, with a ConfigError naming the option."""
    origin = typing.get_origin(kind)
    if origin is tuple:
        (item_kind, _) = typing.get_args(kind)
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        _check(isinstance(value, list | tuple), f"{where} must be a list")
        return tuple(coerce(v, item_kind, where) for v in value)
    if origin in (typing.Union, types.UnionType):
        return value
    try:
        if kind is bool:
            if isinstance(value, str):
                low = value.strip().lower()
                _check(
                    low in ("1", "0", "true", "false", "yes", "no", "on", "off"), f"{where} must be a bool"
                )
                return low in ("1", "true", "yes", "on")
            _check(isinstance(value, bool), f"{where} must be a bool")
            return value
        if kind is int:
            _check(
                not isinstance(value, bool) and not isinstance(value, float), f"{where} must be an integer"
            )
            return int(value)
        if kind is float:
            _check(not isinstance(value, bool), f"{where} must be a number")
            return float(value)
        if kind is str:
            _check(isinstance(value, str), f"{where} must be a string")
            return value
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: cannot convert {value!r} to {kind.__name__}") from None
    raise ConfigError(f"{where}: unsupported option type {kind!r}")


def _build_section(section_type: type[Any], name: str, raw: Mapping[str, Any]) -> Any:
    kinds = field_types(section_type)
    unknown = set(raw) - set(kinds)
    _check(not unknown, f"unknown option(s) in [{name}]: {sorted(unknown)}")
    values = {key: coerce(value, kinds[key], f"{name}.{key}") for key, value in raw.items()}
    return section_type(**values)


def load_config(
    path: str | Path | None = None, overrides: Mapping[str, Mapping[str, Any]] | None = None
) -> GcsConfig:
    """Read a TOML file (None: defaults only) and apply typed CLI overrides."""
    config = GcsConfig()
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"cannot read config {path}: {exc.strerror or exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config {path} is not valid TOML: {exc}") from exc
        config = GcsConfig.from_mapping(data)
    if overrides:
        config = config.with_overrides(overrides)
    return config
