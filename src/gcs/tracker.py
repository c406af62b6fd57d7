"""The tracking core, sans I/O: tick detection on vehicle time, the eq. (8) measurement (aircraft
states, eq. 5, and the eq. (7) fusion of camera geolocations, each with the covariance of eq. (6)
computed from its own aircraft's telemetry), and the engagement state machine with its failsafes.

The daemon feeds it vehicle states and planner results and executes the actions it returns (mode
requests, commands, events) and writes the tick's record (:class:`gcs.tick_record.TickRecord`) it
builds; nothing here touches a socket, a clock or the planner worker.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import itertools
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs import frames
from gcs.airspeed import AirspeedEstimate, AirspeedEstimator
from gcs.authority import authority_on_heartbeat, authority_on_new_boot
from gcs.clock_sync import ClockSync
from gcs.config import GcsConfig
from gcs.detections import DUE_FRACTION, Detection, DetectionView, detection_due
from gcs.planning import PlannerSpec
from gcs.safety import Authority, FailureCounter, fresh_detections, may_command, safe_roll_command
from gcs.setpoints import AutopilotProfile, profile_named
from gcs.tick_record import TickRecord
from gcs.vehicle import REBOOT_JUMP_MS, RECENT_DETECTIONS, VehicleState
from gcs.window import MeasurementWindow, WindowEntry
from planner import (
    GeolocationNoise,
    InvalidMeasurementError,
    Measurement,
    PlanResult,
    PlanStatus,
    SolverOptions,
    TrackingParams,
)
from planner.geolocation import camera_geolocation_covariance, fuse_geolocations

__all__ = [
    "DISENGAGED",
    "DetectionView",
    "Event",
    "Phase",
    "TickActions",
    "TickClock",
    "TickInput",
    "TrackerCore",
    "ends_engagement",
    "telemetry_time_ms",
]

FloatArray = NDArray[np.float64]

#: ticks of telemetry averaged into each aircraft's planner altitude before planning starts, when the
#: altitudes are not configured.
MIN_HEIGHT_SAMPLES = 10
#: measured airspeeds are rounded to this [m/s]: while the airspeed is a constant of the compiled
#: planner problem, every distinct value is a build (about 1.5 min); 0.25 m/s is 1.7 % at 15 m/s.
AIRSPEED_QUANTUM_MPS = 0.5
#: a measured orbit replaces a held VFR_HUD-based airspeed when they differ by more than this.
AIRSPEED_UPGRADE_FRACTION = 0.02
#: the airspeed planned with while nothing is measured (Table 1) [m/s].
DEFAULT_AIRSPEED_MPS = 15.0


class TickClock:
    """Detects control ticks k (time k T_s) on the reference timeline (vehicle time).

    Tick k happens when every aircraft holding the clock has reported telemetry at or after k T_s, or,
    when some lag, ``wait_s`` of wall time after the first one did (a lost datagram or a silent
    aircraft must not stop the others from being served; the laggards' latest states are used, and an
    aircraft whose state is too old is left out of the plan by :meth:`TrackerCore.prepare_tick`).
    Each tick is reported once. A timeline that jumps back by more than ``restart_jump_ms`` (the
    reboot of a lone aircraft or of the emulator: the same bound that declares a reboot, 10 s, see
    gcs.vehicle.REBOOT_JUMP_MS) restarts the count at once (``restarts`` counts them), so ticks never
    wait for the new clock to catch up with the old one.

    Times given here must be on one timeline: each aircraft's ``time_boot_ms`` minus its boot-clock
    offset (:class:`gcs.clock_sync.ClockSync`; all offsets are 0 when the aircraft share one clock).
    ``by_telemetry`` and ``by_wall`` count the ticks found each way (``last_trigger`` the latest).
    """

    def __init__(
        self, sample_period_s: float, wait_s: float = 0.25, restart_jump_ms: int = REBOOT_JUMP_MS
    ) -> None:
        self.period_ms = sample_period_s * 1000.0
        self.wait_s = wait_s
        self.restart_jump_ms = restart_jump_ms
        self.restarts = 0
        self.last_k: int | None = None
        #: wall time at which some (not all) aircraft first reported the next tick, if pending.
        self.pending_since_s: float | None = None
        self.by_telemetry = 0
        self.by_wall = 0
        self.last_trigger = ""

    def update(
        self, times_ms: Sequence[int], now_s: float = 0.0, latest_ms: Sequence[int] = ()
    ) -> int | None:
        """The new tick, if any.

        Args:
            times_ms: per aircraft holding the clock, the time at which its whole state (ATTITUDE and
                GLOBAL_POSITION_INT) is known [ms].
            now_s: wall clock (time.monotonic) [s].
            latest_ms: per aircraft, its latest telemetry time of any kind [ms]: one message of the new
                instant is enough to start the wall-clock wait (default: ``times_ms``).
        """
        if not times_ms:
            return None
        k_all = int(min(times_ms) // self.period_ms)
        k_any = int(max(latest_ms or times_ms) // self.period_ms)
        last = self.last_k
        if last is not None and max(latest_ms or times_ms) < last * self.period_ms - self.restart_jump_ms:
            last = None  # the reference timeline went back: a reboot
            self.restarts += 1
        if last is None or k_all > last:
            self.last_k = k_all
            self.pending_since_s = None
            self.by_telemetry += 1
            self.last_trigger = "telemetry"
            return k_all
        if k_any > last:
            if self.pending_since_s is None:
                self.pending_since_s = now_s
            if now_s - self.pending_since_s >= self.wait_s:
                self.last_k = k_any
                self.pending_since_s = None
                self.by_wall += 1
                self.last_trigger = "wall"
                return k_any
        return None


def telemetry_time_ms(vs: VehicleState) -> int | None:
    """Time at which both ATTITUDE and GLOBAL_POSITION_INT are known (the older of the two)."""
    if vs.attitude is None or vs.position is None:
        return None
    return min(vs.attitude.time_boot_ms, vs.position.time_boot_ms)


def _on_timeline(clocks: ClockSync | None, sysid: int, vehicle_ms: int | None) -> int | None:
    """A time of ``sysid``'s clock on the reference timeline (None: unknown); ``clocks`` None is one
    shared clock."""
    if clocks is None or vehicle_ms is None:
        return vehicle_ms
    return clocks.to_reference(sysid, vehicle_ms)


def _tick_detection_limit_ms(t_ms: int, state_ms: int | None, interval_ms: int | None) -> float:
    """The latest reference time of a detection that belongs to the tick at ``t_ms`` planned from an
    aircraft state of ``state_ms`` (None: unknown): the tick's instant, or that state if later, plus
    the margin within which :meth:`TrackerCore.detections_awaited` waits for a due one (DUE_FRACTION
    of the camera's interval, none while it is unknown)."""
    start = t_ms if state_ms is None else max(t_ms, state_ms)
    return start + (DUE_FRACTION * interval_ms if interval_ms else 0.0)


def _telemetry_times(vs: VehicleState) -> tuple[int | None, int | None]:
    """The times of the ATTITUDE and GLOBAL_POSITION_INT the state holds (either moving is news)."""
    return (
        None if vs.attitude is None else vs.attitude.time_boot_ms,
        None if vs.position is None else vs.position.time_boot_ms,
    )


class Phase(enum.Enum):
    #: not engaged; engages when the conditions hold (auto) or on an operator command.
    IDLE = "idle"
    #: we want control of the aircraft and command them whenever the planner has commands.
    ENGAGED = "engaged"
    #: disengaged by a failsafe or by the operator; only an operator ``engage`` re-engages.
    LATCHED = "latched"


@dataclass(frozen=True, slots=True)
class Event:
    level: str
    what: str
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(slots=True)
class _Session:
    """One planner run over consecutive ticks for a fixed set of aircraft."""

    sysids: tuple[int, ...]
    spec: PlannerSpec
    last_k: int
    fed: int = 0


@dataclass(slots=True)
class TickInput:
    """What to hand to the planner for tick k (``measurement`` None: nothing to plan)."""

    k: int
    t_ms: int
    sysids: tuple[int, ...]
    uav_states: list[list[float]]
    detections: list[DetectionView]
    fused_en_m: FloatArray | None
    fused_cov_m2: FloatArray | None
    measurement: Measurement | None = None
    spec: PlannerSpec | None = None
    reset: bool = False
    events: list[Event] = field(default_factory=list)
    #: with ``reset``: the measurements of the ticks before k for the new session's team (oldest
    #: first, at most L), to be fed to the fresh planner before ``measurement`` (gcs.window).
    history: list[Measurement] = field(default_factory=list)
    #: False when no detection of this tick exists and the target output is the planner's own
    #: one-step prediction (a short detection gap, see prepare_tick).
    target_measured: bool = True


@dataclass(frozen=True, slots=True)
class TickActions:
    """What the daemon must do after planning tick k, and the tick's record."""

    #: the tick's record (its ``latency_s`` is the shell's to fill in, with dataclasses.replace).
    record: TickRecord
    commands_mav_rad: Mapping[int, float] = field(default_factory=dict)
    #: PX4: setpoints streamed to aircraft whose OFFBOARD request is in flight (not yet flown).
    prestream_mav_rad: Mapping[int, float] = field(default_factory=dict)
    mode_requests: tuple[int, ...] = ()
    release: tuple[int, ...] = ()
    #: the worst-case acceleration d* (North, East [m/s^2]) to send to an evasive target: this tick's,
    #: or, once one was sent, the last one again (the emulated target holds its clock once it has had
    #: an input, so it is answered every tick); None: nothing to send.
    evasive_accel_ned: tuple[float, float] | None = None
    events: tuple[Event, ...] = ()
    #: ArduPilot: the guided loiter point (lat [deg], lon [deg], alt AMSL [m]) of each commanded
    #: aircraft, on the target estimate (guided_loiter_points)
    loiter_points: Mapping[int, tuple[float, float, float]] = field(default_factory=dict)

    @property
    def disengaged(self) -> bool:
        """The tick ended the engagement: every stream stops and the fall-back mode is commanded."""
        return ends_engagement(self.events)


#: the ``what`` of the event that ends an engagement (TrackerCore._disengage).
DISENGAGED = "disengaged"


def ends_engagement(events: Sequence[Event]) -> bool:
    """Whether ``events`` include a disengagement (the daemon then releases every aircraft)."""
    return any(ev.what == DISENGAGED for ev in events)


class TrackerCore:
    """Engagement, measurement assembly and failsafes for the configured aircraft."""

    def __init__(self, config: GcsConfig) -> None:
        self.config = config
        self.sysids = tuple(config.engagement.sysids)
        self.profile: AutopilotProfile = profile_named(config.engagement.profile)
        self.frame: frames.LocalFrame | None = (
            frames.LocalFrame(
                frames.GeodeticOrigin(config.origin.lat_deg, config.origin.lon_deg, config.origin.alt_m)
            )
            if config.origin.is_set
            else None
        )
        self.phase = Phase.IDLE
        self.operator_engage = False
        #: aircraft an operator engage handed over whatever their mode (see _may_take_over).
        self.operator_granted: set[int] = set()
        self.authority: dict[int, Authority] = dict.fromkeys(self.sysids, Authority.STANDBY)
        #: per aircraft: its autopilot heard within link.link_timeout_s (on_heard, links_lost).
        self.connected: dict[int, bool] = dict.fromkeys(self.sysids, False)
        self.failures = FailureCounter(config.safety.max_consecutive_failures)
        self.session: _Session | None = None
        #: aircraft left out of the current plan because their telemetry was too old at the tick.
        self.stale: set[int] = set()
        #: heights above the detections' ground plane, one per tick per aircraft (planner altitudes
        #: when none are configured) and the altitude each aircraft was last planned with [m].
        self._height_samples: dict[int, collections.deque[float]] = {}
        self.altitudes_m: dict[int, float] = {}
        #: per aircraft: the latest RECENT_DETECTIONS detections its camera sent over MQTT, in
        #: arrival order (on_mqtt_detection); a tick takes the newest of its instant (mqtt_detection_at)
        self.mqtt_detections: dict[int, tuple[Detection, ...]] = {}
        #: the last worst-case acceleration d* sent to an evasive target (North, East) [m/s^2].
        self._evasive_accel_ned: tuple[float, float] | None = None
        p = config.planner
        self.noise = GeolocationNoise(p.sigma_position_m, p.sigma_altitude_m, math.radians(p.sigma_euler_deg))
        self.options = SolverOptions(
            max_iterations=p.max_iterations,
            max_attempts=p.max_attempts,
            time_budget_s=p.time_budget_s,
            seed=p.seed,
            first_order_policy=p.first_order_policy,
            restart_rule=p.restart_rule,
        )
        self.roll_limit_rad = p.max_roll_rad
        #: every tick's measurements, kept across planner sessions (team changes, missed ticks)
        self.window = MeasurementWindow(p.past_horizon + 2)
        #: per aircraft: its latest unwrapped heading, and the roll command applied since the last
        #: tick (paper convention; absent: it flew on its own autopilot, the measured roll is used)
        self._psi_prev: dict[int, float] = {}
        self._applied: dict[int, float] = {}
        #: the team of the last planned tick (kept when its session ends, for re-seeding)
        self._last_team: tuple[int, ...] = ()
        #: (k, target East-North [m]) predicted for tick k by the plan of tick k - 1
        self._predicted_target: tuple[int, FloatArray] | None = None
        #: per aircraft commanded in GUIDED: the altitude AMSL its guided loiter point holds [m]
        #: height of the detections' ground plane above the origin (the latest) [m]
        self._ground_up_m = 0.0
        #: per aircraft: its airspeed measurement (one sample per tick) and the estimate held for
        #: the planner (airspeed_for), when planner.airspeeds_mps is not configured
        self._airspeed_estimators = {s: AirspeedEstimator() for s in self.sysids}
        self.airspeeds: dict[int, AirspeedEstimate] = {}

    # -- origin ----------------------------------------------------------------------------------
    def learn_origin(self, vehicles: Mapping[int, VehicleState]) -> Event | None:
        """Take the first configured aircraft's HOME_POSITION as origin when none is configured."""
        if self.frame is not None:
            return None
        for s in self.sysids:
            home = vehicles[s].home if s in vehicles else None
            if home is not None:
                self.frame = frames.LocalFrame(frames.GeodeticOrigin(home.lat_deg, home.lon_deg, home.alt_m))
                return Event(
                    "info", "origin set from HOME_POSITION", {"sysid": s, **self.frame.origin.as_dict()}
                )
        return None

    # -- links and inputs ------------------------------------------------------------------------
    def on_heard(self, sysid: int, component: int) -> Event | None:
        """A message of aircraft ``sysid`` arrived from ``component``: its autopilot (component 1)
        heard while not connected makes it connected (the daemon then asks for its streams)."""
        if component != 1 or self.connected.get(sysid, True):
            return None
        self.connected[sysid] = True
        return Event("info", "aircraft connected", {"sysid": sysid})

    def links_lost(self, vehicles: Mapping[int, VehicleState], now_s: float) -> list[tuple[int, Event]]:
        """The connected aircraft not heard for link.link_timeout_s of wall time at ``now_s``, each with
        its event; they are no longer connected (their setpoints stop)."""
        timeout = self.config.link.link_timeout_s
        lost = []
        for s, vs in vehicles.items():
            if self.connected.get(s) and not vs.connected(now_s, timeout):
                self.connected[s] = False
                silence = now_s - vs.last_heard_s
                lost.append((s, Event("warning", "aircraft link lost", {"sysid": s, "silence_s": silence})))
        return lost

    def on_mqtt_detection(self, det: Detection) -> bool:
        """Keep a detection that arrived over MQTT for the next ticks; False (ignored) when it names
        an aircraft that is not configured."""
        if det.sysid not in self.sysids:
            return False
        kept = self.mqtt_detections.get(det.sysid, ())[1 - RECENT_DETECTIONS :]
        self.mqtt_detections[det.sysid] = (*kept, det)
        return True

    def mqtt_detection_at(
        self, sysid: int, vs: VehicleState | None, t_ms: int, clocks: ClockSync | None = None
    ) -> Detection | None:
        """The newest MQTT detection of ``sysid`` that belongs to the tick at ``t_ms`` (reference
        timeline), planned from its aircraft state ``vs``: taken no later than the tick's instant, or
        than that state if later, plus a fifth of that camera's interval (DUE_FRACTION), the bound
        :meth:`states_at_tick` puts on MAVLink detections. An MQTT detection carries the time of its
        picture, so one taken after the instant (the latest to arrive when the tick is planned late
        or the pictures come early: a loaded machine, SITL sped up) is known to be later, and would
        put a later target position at k."""
        recent = self.mqtt_detections.get(sysid, ())
        times = [_on_timeline(clocks, sysid, d.time_boot_ms) for d in recent]
        steps = [b - a for a, b in itertools.pairwise(sorted(t for t in times if t is not None))]
        interval = next((step for step in reversed(steps) if 0 < step <= REBOOT_JUMP_MS), None)
        state_ms = None if vs is None else _on_timeline(clocks, sysid, telemetry_time_ms(vs))
        limit = _tick_detection_limit_ms(t_ms, state_ms, interval)
        belonging = [(t, n) for n, t in enumerate(times) if t is not None and t <= limit]
        return recent[max(belonging)[1]] if belonging else None

    def detections_awaited(
        self, vehicles: Mapping[int, VehicleState], t_ms: int, clocks: ClockSync | None = None
    ) -> list[int]:
        """The aircraft whose camera's next detection is due at the tick at ``t_ms`` (reference
        timeline; gcs.detections.detection_due) and has not arrived yet: the tick waits for them, at
        most engagement.detection_wait_s. A free-running camera whose next one is not due is not
        waited for."""
        awaited = []
        for s, vs in vehicles.items():
            det = vs.detection
            if det is None:
                continue
            det_ms = _on_timeline(clocks, s, det.time_boot_ms)
            if det_ms is not None and det_ms < t_ms and detection_due(det_ms, vs.detection_interval_ms, t_ms):
                awaited.append(s)
        return awaited

    def states_at_tick(
        self,
        at_trigger: Mapping[int, VehicleState],
        latest: Mapping[int, VehicleState],
        t_ms: int,
        clocks: ClockSync | None = None,
    ) -> dict[int, VehicleState]:
        """The aircraft states tick k at ``t_ms`` (reference timeline) is planned from, given their
        states when the tick was found (``at_trigger``) and now (``latest``, after the wait for the
        tick's detections or a queue of ticks):

        - an aircraft whose telemetry (ATTITUDE and GLOBAL_POSITION_INT) has not moved since the
          trigger: its latest state (with the detections that came meanwhile: the tick waited for
          them);
        - one that had not reported the tick's instant at the trigger (heard right after the tick's
          first aircraft, or lagging): its latest, if that is still of the tick's period;
        - one whose telemetry ran on (an emulator not held at the tick at which an aircraft enters
          GUIDED, a busy daemon reading late): its state at the trigger, with the newest detection
          since that belongs to the tick: taken no later than the tick's instant, or than that
          state if later, plus the margin within which :meth:`detections_awaited` waits for a due
          one (gcs.detections.detection_due: a fifth of the camera's interval).

        y_k of eq. (5) is one instant: a later instant's state or detection is never put at k."""

        def on_timeline(sysid: int, vehicle_ms: int | None) -> int | None:
            return _on_timeline(clocks, sysid, vehicle_ms)

        period_ms = self.config.planner.sample_period_s * 1000.0
        out = dict(at_trigger)
        for s, now in latest.items():
            then = at_trigger.get(s)
            then_ms = None if then is None else on_timeline(s, telemetry_time_ms(then))
            if then is None or then_ms is None or then_ms < t_ms:
                now_ms = on_timeline(s, telemetry_time_ms(now))
                if now_ms is None or now_ms < t_ms + period_ms:
                    out[s] = now
                continue
            if _telemetry_times(now) == _telemetry_times(then):
                out[s] = now
                continue
            interval = now.detection_interval_ms
            limit = _tick_detection_limit_ms(t_ms, then_ms, interval)
            for n in range(len(now.recent_detections) - 1, -1, -1):
                det = now.recent_detections[n]
                if det is then.detection:
                    break  # the ones before it arrived before the trigger
                det_ms = on_timeline(s, det.time_boot_ms)
                if det_ms is not None and det_ms <= limit:
                    out[s] = dataclasses.replace(
                        then,
                        detection=det,
                        recent_detections=now.recent_detections[: n + 1],
                        detection_interval_ms=interval,
                        camera_heard_s=now.camera_heard_s,
                    )
                    break
        return out

    def may_command(self, sysid: int, vs: VehicleState | None, route_conflicted: bool) -> bool:
        """Whether a setpoint may go to aircraft ``sysid`` (latest state ``vs``) now (gcs.safety.
        may_command): controlled and in the control mode by its latest HEARTBEAT, or pre-streaming a
        PX4 OFFBOARD request; never while its MAVLink sources conflict (``route_conflicted``)."""
        hb = None if vs is None else vs.heartbeat
        return may_command(
            self.authority.get(sysid),
            hb is not None and self.profile.in_control_mode(hb.custom_mode),
            self.profile.needs_prestream,
            route_conflicted,
        )

    def fallback_mode(self) -> tuple[int, int] | None:
        """The mode (base, custom) commanded to every connected aircraft when the engagement ends
        (safety.disengage_mode), None when they are left in theirs."""
        name = self.config.safety.disengage_mode
        if name == "none":
            return None
        return self.profile.loiter_mode if name == "loiter" else self.profile.rtl_mode

    # -- authority -------------------------------------------------------------------------------
    def on_heartbeat(self, vs: VehicleState) -> Event | None:
        """Mode authority on a verified HEARTBEAT (gcs.authority.authority_on_heartbeat): a controlled
        aircraft that left the mode we put it in is no longer commanded, at once; an overridden one
        back in the control mode is commanded again when ``safety.resume_on_control_mode``."""
        s = vs.sysid
        hb = vs.heartbeat
        current = self.authority.get(s)
        if hb is None or current is None:
            return None
        in_mode = self.profile.in_control_mode(hb.custom_mode)
        new, why = authority_on_heartbeat(current, in_mode, self.config.safety.resume_on_control_mode)
        if why is None:
            return None
        self.authority[s] = new
        return Event("warning" if new is Authority.OVERRIDDEN else "info", why,
                     {"sysid": s, "custom_mode": hb.custom_mode})

    def on_new_boot_session(self, sysid: int) -> list[Event]:
        """The aircraft rebooted (its clock started again): under ``safety.reengage_after_reboot`` it
        is a new aircraft, acquired and warmed up again and re-engaged like at start-up; otherwise it
        is left alone until an operator ``engage``. The plan restarts (no window across a reboot)."""
        current = self.authority.get(sysid)
        if current is None:
            return []
        policy = self.config.safety.reengage_after_reboot
        self.authority[sysid] = authority_on_new_boot(current, policy)
        restarted = self.session is not None and sysid in self.session.sysids
        self.on_reboot(sysid)  # its window share goes (and the session it was in): nothing stitched
        return [Event(
            "warning",
            "aircraft rebooted (new boot session): "
            + ("acquired again, warm-up and engagement as at start-up" if policy
               else "left alone until an operator engage"),
            {"sysid": sysid, "authority": self.authority[sysid].value, "plan_restarted": restarted,
             "window_dropped": True},
        )]

    def mode_request_done(self, sysid: int, confirmed: bool) -> Event:
        if self.authority.get(sysid) is Authority.REQUESTING:
            self.authority[sysid] = Authority.CONTROLLED if confirmed else Authority.STANDBY
        if confirmed:
            return Event("info", "control mode confirmed by HEARTBEAT", {"sysid": sysid})
        return Event("warning", "control mode request failed", {"sysid": sysid})

    def operator_command(self, command: str) -> list[Event]:
        if command == "engage":
            self.operator_engage = True
            self.operator_granted = set(self.sysids)  # whatever mode they are in (may_take_over)
            if self.phase is Phase.LATCHED:
                self.phase = Phase.IDLE
            for s, a in self.authority.items():
                if a is Authority.OVERRIDDEN:
                    self.authority[s] = Authority.STANDBY
            self.failures.reset()
            return [Event("info", "operator engage")]
        if command == "disengage":
            self.operator_engage = False
            return [Event("info", "operator disengage"), *self._disengage("operator disengage", latch=True)]
        return [Event("warning", f"unknown operator command {command!r}")]

    def _disengage(self, why: str, latch: bool) -> list[Event]:
        self.phase = Phase.LATCHED if latch else Phase.IDLE
        for s, a in self.authority.items():
            if a in (Authority.CONTROLLED, Authority.REQUESTING):
                self.authority[s] = Authority.STANDBY
        self.session = None
        return [Event("warning", DISENGAGED, {"reason": why, "latched": latch})]

    def released(self) -> list[int]:
        return [s for s, a in self.authority.items() if a is not Authority.CONTROLLED]

    # -- measurements ----------------------------------------------------------------------------
    def _ground_up(self, det: Detection) -> float:
        assert self.frame is not None
        return det.alt_m - self.frame.origin.alt_m if math.isfinite(det.alt_m) else 0.0

    def _detection_view(
        self, det: Detection, vehicles: Mapping[int, VehicleState], t_ms: int
    ) -> DetectionView | None:
        assert self.frame is not None
        east, north, _ = self.frame.enu_from_geodetic(det.lat_deg, det.lon_deg, 0.0)
        ground = self._ground_up(det)
        cov = det.cov_en_m2
        if cov is None:
            vs = vehicles.get(det.sysid)
            if vs is None or vs.position is None or vs.attitude is None:
                return None
            pos = self.frame.enu_from_geodetic(vs.position.lat_deg, vs.position.lon_deg, vs.position.alt_m)
            att = vs.attitude
            try:
                cov = camera_geolocation_covariance(
                    np.array(pos),
                    np.array([east, north]),
                    self.noise,
                    aircraft_attitude_ned_rad=np.array([att.roll_rad, att.pitch_rad, att.yaw_rad]),
                    ground_height_m=ground,
                )
            except (InvalidMeasurementError, ValueError):
                return None
        return DetectionView(
            det.sysid,
            east,
            north,
            np.asarray(cov, dtype=np.float64),
            (t_ms - det.time_boot_ms) * 1e-3,
            det.source,
        )

    def _uav_paper_state(self, vs: VehicleState, psi_prev: float | None) -> tuple[list[float], float]:
        if self.frame is None or vs.position is None or vs.attitude is None:
            raise InvalidMeasurementError(f"aircraft {vs.sysid} has no position/attitude yet")
        e, n, u = self.frame.enu_from_geodetic(vs.position.lat_deg, vs.position.lon_deg, vs.position.alt_m)
        psi = frames.unwrap_angle(psi_prev, frames.paper_heading_from_mav_yaw(vs.attitude.yaw_rad))
        phi = frames.paper_roll_from_mav(vs.attitude.roll_rad)
        return [e, n, psi, phi], u

    def _may_take_over(self, sysid: int, vs: VehicleState | None) -> bool:
        """Whether control of ``sysid`` may be requested now: out of one of the autopilot's hand-over
        modes (its own navigation: never a take-off, a landing or a pilot's mode; see
        AutopilotProfile.handover_modes), or whatever its mode after an operator ``engage``."""
        if sysid in self.operator_granted:
            return True
        hb = None if vs is None else vs.heartbeat
        return hb is not None and self.profile.may_take_over(hb.custom_mode)

    def ready(self, vs: VehicleState | None, now_s: float) -> bool:
        """Connected and flying (for engagement and planning)."""
        return (
            vs is not None
            and vs.connected(now_s, self.config.link.link_timeout_s)
            and vs.flying(self.config.engagement.require_armed)
        )

    def _params_for(self, sysids: tuple[int, ...], heights: dict[int, float]) -> TrackingParams:
        p = self.config.planner
        idx = [self.sysids.index(s) for s in sysids]

        def pick(values: tuple[float, ...], default: list[float]) -> tuple[float, ...]:
            if len(values) == 0:
                return tuple(default)
            if len(values) == 1:
                return (values[0],) * len(sysids)
            return tuple(values[i] for i in idx)

        altitudes = pick(p.altitudes_m, [max(5.0, heights[s]) for s in sysids])
        return TrackingParams(
            airspeeds_mps=pick(p.airspeeds_mps, [self.airspeed_for(s) for s in sysids]),
            altitudes_m=altitudes,
            roll_bandwidth_per_s=(p.roll_bandwidth_per_s,) * len(sysids),
            gravity_mps2=p.heading_rate_gain_mps2,
            max_roll_rad=p.max_roll_rad,
            beta1=p.beta1,
            beta2=p.beta2,
            lambda_u=p.lambda_u,
            lambda_d=p.lambda_d_one_aircraft if len(sysids) == 1 else p.lambda_d,
            lambda_n=p.lambda_n,
            mhe_residual_weights=p.mhe_residual_weights,
            sample_period_s=p.sample_period_s,
            past_horizon=p.past_horizon,
            future_horizon=p.future_horizon,
            noise=self.noise,
        )

    def airspeed_for(self, sysid: int) -> float:
        """The airspeed s_j planned with when none is configured: the estimate held for the aircraft
        (rounded to AIRSPEED_QUANTUM_MPS), else Table 1's 15 m/s [m/s]."""
        held = self.airspeeds.get(sysid)
        if held is None:
            return DEFAULT_AIRSPEED_MPS
        q = AIRSPEED_QUANTUM_MPS
        return round(held.airspeed_mps / q) * q if q > 0.0 else held.airspeed_mps

    def _observe_airspeeds(self, vehicles: Mapping[int, VehicleState], sysids: Sequence[int]) -> None:
        """One sample per tick of each fresh aircraft's ground velocity and VFR_HUD (gcs.airspeed)."""
        for s in sysids:
            vs = vehicles.get(s)
            est = self._airspeed_estimators.get(s)
            if vs is None or est is None or vs.position is None:
                continue
            est.observe_ground_velocity(vs.position.v_east_mps, vs.position.v_north_mps)
            if vs.vfr_hud is not None:
                est.observe_vfr_hud(vs.vfr_hud.airspeed_mps, vs.position.alt_m)

    def _hold_airspeeds(self, team: Sequence[int]) -> list[Event]:
        """When the planner's airspeeds are fixed: the first estimate of an aircraft is taken when it
        first enters a plan (measured during the warm-up, from VFR_HUD or a loiter orbit) and held
        for the run, so the planner does not change every tick; a held VFR_HUD value is replaced once
        by an orbit fit that differs by more than AIRSPEED_UPGRADE_FRACTION (a new session, seeded
        from the window: no warm-up). Configured airspeeds always win."""
        if self.config.planner.airspeeds_mps:
            return []
        events = []
        for s in team:
            estimator = self._airspeed_estimators.get(s)
            new = None if estimator is None else estimator.estimate()
            held = self.airspeeds.get(s)
            if new is None:
                continue
            upgrade = (
                held is not None
                and held.method != "orbit"
                and new.method == "orbit"
                and abs(new.airspeed_mps - held.airspeed_mps) > AIRSPEED_UPGRADE_FRACTION * held.airspeed_mps
            )
            if held is None or upgrade:
                self.airspeeds[s] = new
                events.append(
                    Event(
                        "info",
                        "airspeed measured: held for the planner",
                        {
                            "sysid": s,
                            "airspeed_mps": new.airspeed_mps,
                            "planned_mps": self.airspeed_for(s),
                            "method": new.method,
                            "wind_en_mps": new.wind_en_mps,
                            "previous_mps": None if held is None else held.airspeed_mps,
                        },
                    )
                )
        return events

    def _altitude_estimate(self, sysid: int) -> float:
        """The planner altitude h_j of an aircraft when none is configured: the mean height above the
        ground plane over the last ticks (one GPS sample is off by metres), rounded to 1 m and kept
        until the mean moves by more than 3 m (the planner is re-parameterised when it moves: a
        runtime value of the compiled problem, no build)."""
        samples = self._height_samples.get(sysid)
        if not samples:
            return self.altitudes_m.get(sysid, 40.0)
        mean = float(np.mean(samples))
        old = self.altitudes_m.get(sysid)
        if old is None or abs(mean - old) > 3.0:
            self.altitudes_m[sysid] = float(round(mean))
        return self.altitudes_m[sysid]

    def full_team_spec(self) -> PlannerSpec:
        """The planner spec for every configured aircraft (altitudes from config, else Table 1)."""
        heights = {s: 40.0 + 5.0 * j for j, s in enumerate(self.sysids)}
        return PlannerSpec(self.config.planner.kind, self._params_for(self.sysids, heights), self.options)

    def prebuild_specs(self) -> list[PlannerSpec]:
        """The specs to build at start-up so that no build is ever needed on the tick path: one per
        team size the configuration can fly (the full team, then each size a loss can leave, largest
        first). The per-flight values (altitudes, airspeeds, weights) are runtime values of a build
        (gcs.planning.PlannerSpec.build_key), so one spec per size covers every team of that size
        and every value that telemetry later gives."""
        specs = [self.full_team_spec()]
        heights = {s: 40.0 + 5.0 * j for j, s in enumerate(self.sysids)}
        for size in range(len(self.sysids) - 1, 0, -1):
            team = self.sysids[:size]
            specs.append(PlannerSpec(self.config.planner.kind, self._params_for(team, heights), self.options))
        return specs

    @property
    def evasive_target_driven(self) -> bool:
        """An evasive target has been sent a worst-case acceleration d* (it now follows the daemon)."""
        return self._evasive_accel_ned is not None

    def prepare_tick(
        self,
        k: int,
        t_ms: int,
        vehicles: Mapping[int, VehicleState],
        now_s: float,
        clocks: ClockSync | None = None,
    ) -> TickInput:
        """Assemble the measurement of tick k (or say why there is none).

        ``t_ms`` is on the reference timeline; every aircraft's times (telemetry, detections, MQTT
        detections: all on that aircraft's own clock) are mapped onto it with ``clocks`` (None: one
        shared clock). An aircraft whose clock offset is not known yet is left out like a stale one.
        """
        events: list[Event] = []
        tick = TickInput(k, t_ms, (), [], [], None, None, events=events)
        if self.frame is None:
            return tick

        def on_timeline(sysid: int, vehicle_ms: int | None) -> int | None:
            return _on_timeline(clocks, sysid, vehicle_ms)

        ready = {s: self.ready(vehicles.get(s), now_s) for s in self.sysids}
        max_age_ms = self.config.safety.max_state_age_s * 1000.0
        for s in self.sysids:
            vs = vehicles.get(s)
            own_ms = telemetry_time_ms(vs) if vs is not None else None
            tt = on_timeline(s, own_ms)
            stale = ready[s] and (tt is None or t_ms - tt > max_age_ms)
            if stale:
                ready[s] = False
            if stale != (s in self.stale):
                if stale:
                    self.stale.add(s)
                    events.append(
                        Event(
                            "warning",
                            "aircraft telemetry stale at the tick: left out of the plan",
                            {
                                "sysid": s,
                                "age_s": None if tt is None else (t_ms - tt) * 1e-3,
                                "reason": "clock offset not known yet"
                                if own_ms is not None and tt is None
                                else "old telemetry",
                            },
                        )
                    )
                else:
                    self.stale.discard(s)
                    events.append(Event("info", "aircraft telemetry fresh again", {"sysid": s}))
        for s in self.sysids:
            if not ready[s] and self.authority[s] is Authority.REQUESTING:
                self.authority[s] = Authority.STANDBY
        # detections: the newest per aircraft from MAVLink or MQTT, no older than the limit
        candidates: dict[int, Detection] = {}
        for s in self.sysids:
            vs = vehicles.get(s)
            options = []
            for d in (vs.detection if vs and ready[s] else None, self.mqtt_detection_at(s, vs, t_ms, clocks)):
                ref_ms = None if d is None else on_timeline(s, d.time_boot_ms)
                if d is not None and ref_ms is not None:
                    same = ref_ms == d.time_boot_ms
                    options.append(d if same else dataclasses.replace(d, time_boot_ms=ref_ms))
            if options:
                candidates[s] = max(options, key=lambda d: d.time_boot_ms)
        fresh = fresh_detections(candidates.values(), t_ms, self.config.safety.max_detection_age_s)
        views = [v for v in (self._detection_view(d, vehicles, t_ms) for d in fresh) if v is not None]
        # Only detections of this tick's period measure y_g at k; older ones (a short dropout, up to
        # max_detection_age_s) would put an old position at time k (15 m off for a 7.5 m/s target 2 s
        # later): the tick then carries the planner's own prediction instead (gap_fill_target).
        period_s = self.config.planner.sample_period_s
        current = [v for v in views if v.age_s < period_s]
        tick.detections = views
        used = current or views
        if used:
            try:
                fused, cov = fuse_geolocations(
                    np.array([[v.east_m, v.north_m] for v in used]), np.array([v.cov_en_m2 for v in used])
                )
                tick.fused_en_m, tick.fused_cov_m2 = fused, cov
            except InvalidMeasurementError as exc:
                events.append(Event("warning", "detection fusion failed", {"error": str(exc)}))
        if tick.fused_en_m is None:
            if self.session is not None:
                events.append(
                    Event(
                        "warning",
                        "target not seen (detections stale or missing): "
                        "commanding stops, aircraft fall back to their own loiter",
                    )
                )
                self.session = None
            return tick
        target = np.asarray(tick.fused_en_m)
        if not current:
            tick.target_measured = False
            target = self.gap_fill_target(k, target)
        # the measurement of every fresh aircraft goes into the window, planned or not
        self._observe_airspeeds(vehicles, [s for s in self.sysids if ready[s]])
        entry = self._window_entry(k, [s for s in self.sysids if ready[s]], vehicles, target, tick)
        active = tuple(s for s in self.sysids if ready[s] and self.authority[s] is not Authority.OVERRIDDEN)
        if self.phase is Phase.ENGAGED and len(active) < len(self.sysids):
            lost = [s for s in self.sysids if s not in active]
            if self.config.engagement.lost_aircraft_policy == "disengage":
                events.extend(self._disengage(f"aircraft {lost} unavailable", latch=False))
        if not active:
            self.session = None
            return tick
        for s in active:
            _, up = self._uav_paper_state(vehicles[s], None)
            samples = self._height_samples.setdefault(s, collections.deque(maxlen=60))
            if s in candidates:
                self._ground_up_m = self._ground_up(candidates[s])
            samples.append(up - (self._ground_up(candidates[s]) if s in candidates else 0.0))
        if len(self.config.planner.altitudes_m) == 0:
            # altitudes from telemetry: average a few ticks of each aircraft first (GPS height is noisy)
            active = tuple(s for s in active if len(self._height_samples[s]) >= MIN_HEIGHT_SAMPLES)
            if not active:
                return tick
        team = self._choose_team(active, k)
        events.extend(self._hold_airspeeds(team))
        session = self.session
        if (
            session is None
            or session.sysids != team
            or k != session.last_k + 1
        ):
            heights = {s: self._altitude_estimate(s) for s in team}
            spec = PlannerSpec(self.config.planner.kind, self._params_for(team, heights), self.options)
            history = self.window.history(team, k, self.config.planner.past_horizon)
            if session is not None or history:
                events.append(
                    Event(
                        "info",
                        # a session replaced (team change, missed tick, reboot), or one started with
                        # none running (at first, or after the target was lost), seeded with the window
                        "planner restarted" if session is not None else "planner started",
                        {
                            "sysids": list(team),
                            "previous": [] if session is None else list(session.sysids),
                            "seeded_ticks": len(history),
                        },
                    )
                )
            session = _Session(team, spec, k - 1)
            self.session = session
            tick.reset = True
            tick.history = history
        else:
            # same team, next tick: new per-flight values (altitude estimates, held airspeeds)
            # re-parameterise the running planner (runtime values of its build: no build, its window
            # is kept)
            params = self._params_for(team, {s: self._altitude_estimate(s) for s in team})
            if params != session.spec.params:
                old = session.spec.params
                session.spec = PlannerSpec(self.config.planner.kind, params, self.options)
                events.append(
                    Event(
                        "info",
                        "planner re-parameterised",
                        {
                            "sysids": list(team),
                            "altitudes_m": list(params.altitudes_m),
                            "previous_altitudes_m": list(old.altitudes_m),
                            "airspeeds_mps": list(params.airspeeds_mps),
                            "previous_airspeeds_mps": list(old.airspeeds_mps),
                        },
                    )
                )
        self._last_team = team
        rows = [list(entry.rows[s]) for s in team]
        tick.sysids = team
        tick.uav_states = rows
        tick.spec = session.spec
        try:
            tick.measurement = Measurement(
                np.array(rows),
                target,
                np.array([entry.applied_rad[s] for s in team]),
                tick.fused_cov_m2,
            )
        except InvalidMeasurementError as exc:
            events.append(Event("warning", "invalid measurement", {"error": str(exc)}))
            self.session = None
            return tick
        session.last_k = k
        session.fed += 1
        return tick

    def gap_fill_target(self, k: int, held_en_m: FloatArray) -> FloatArray:
        """The target output y_g for a tick without a detection of its own: the plan of tick k - 1
        predicted the target at k as x_hat_{k-1|k-1} advanced one period at its estimated velocity;
        without such a plan, the latest detection held (``held_en_m``).

        Eq. (10)'s term lambda_n ||y_k - C x_k||^2 then ties x_k to the estimator's own prediction
        rather than to a measurement: it adds no information (the residual is zero at the previous
        solution's trajectory) and biases nothing beyond that tick's share of the window; a held old
        detection instead puts the target where it was seconds ago."""
        predicted = self._predicted_target
        if predicted is not None and predicted[0] == k:
            return predicted[1].copy()
        return np.asarray(held_en_m, dtype=np.float64)

    def _window_entry(
        self,
        k: int,
        sysids: list[int],
        vehicles: Mapping[int, VehicleState],
        target_en_m: FloatArray,
        tick: TickInput,
    ) -> WindowEntry:
        """Record tick k's outputs of ``sysids`` (headings unwrapped per aircraft across sessions)."""
        rows: dict[int, tuple[float, float, float, float]] = {}
        applied: dict[int, float] = {}
        for s in sysids:
            row, _ = self._uav_paper_state(vehicles[s], self._psi_prev.get(s))
            self._psi_prev[s] = row[2]
            rows[s] = (row[0], row[1], row[2], row[3])
            applied[s] = self._applied.get(s, row[3])
        self._applied.clear()
        entry = WindowEntry(k, rows, applied, target_en_m, tick.fused_cov_m2, tick.target_measured)
        self.window.record(entry)
        return entry

    def _choose_team(self, active: tuple[int, ...], k: int) -> tuple[int, ...]:
        """The team to plan for at tick k: all active aircraft (a new session is seeded with their
        common window); but while aircraft that are back (a link outage, a reboot) lack a full
        window of their own, the team that was planned last goes on without them (no gap in its
        setpoints), until the whole team's window is complete."""
        horizon = self.config.planner.past_horizon
        window = self.window
        full = len(window.history_entries(active, k, horizon))
        if full >= horizon:
            return active
        previous = tuple(s for s in self._last_team if s in active)
        if previous and previous != active:
            session = self.session
            if session is not None and session.sysids == previous and k == session.last_k + 1:
                return previous
            if len(window.history_entries(previous, k, horizon)) > full:
                return previous
        return active

    def on_reboot(self, sysid: int) -> list[Event]:
        """An aircraft rebooted (a new boot session): its share of the estimation window and its
        heading branch are dropped, and the planner session it was in ends, so that nothing is stitched
        across the reboot; the others are re-planned at the next tick from their own window."""
        self.window.drop_aircraft(sysid)
        self._psi_prev.pop(sysid, None)
        self._applied.pop(sysid, None)
        self._last_team = tuple(s for s in self._last_team if s != sysid)
        if self.session is not None and sysid in self.session.sysids:
            self.session = None
        return [Event("warning", "aircraft rebooted: its estimation window is dropped", {"sysid": sysid})]

    def on_timeline_restart(self) -> None:
        """The reference timeline restarted (every aircraft rebooted, or a lone one): no window."""
        self.window.clear()
        self._psi_prev.clear()
        self._applied.clear()
        self._last_team = ()
        self._predicted_target = None
        self.session = None

    # -- after planning --------------------------------------------------------------------------
    def finish_tick(
        self,
        tick: TickInput,
        result: PlanResult | None,
        vehicles: Mapping[int, VehicleState],
        now_s: float,
        *,
        route_conflicts: Collection[int] = frozenset(),
        trigger: str = "",
        planner_building: bool = False,
        clock_offsets_ms: Mapping[int, int] | None = None,
    ) -> TickActions:
        """Failsafes, engagement and the commands of tick k, and its record.

        Args:
            tick: prepare_tick's result for tick k.
            result: the planner's result for it (None: not planned).
            vehicles: the latest vehicle states; ``now_s`` the wall clock (time.monotonic) [s].
            route_conflicts: aircraft whose MAVLink sources conflict now (gcs.authority.RouteTable):
                neither commanded nor asked for control.
            trigger: how the tick was found (TickClock.last_trigger), for the record.
            planner_building: the tick went unplanned because its planner was not loaded yet.
            clock_offsets_ms: the known boot-clock offsets (gcs.clock_sync), for the record.
        """
        events: list[Event] = []
        release: set[int] = set()
        mode_requests: list[int] = []
        commands: dict[int, float] = {}
        prestream: dict[int, float] = {}
        evasive: tuple[float, float] | None = None
        evasive_source: str | None = None
        all_ready = all(self.ready(vehicles.get(s), now_s) for s in self.sysids)
        counted = result is not None and result.status is not PlanStatus.WARMING_UP
        if counted and self.failures.record(result is not None and result.solved):
            why = f"{self.failures.consecutive} consecutive planner failures"
            events.extend(self._disengage(why, latch=True))
            release.update(self.sysids)
        want = self.config.engagement.auto_engage or self.operator_engage
        if self.phase is Phase.IDLE and want and all_ready and tick.fused_en_m is not None:
            self.phase = Phase.ENGAGED
            events.append(Event("info", "engaging", {"sysids": list(self.sysids)}))
        session = self.session
        if (
            self.phase is Phase.ENGAGED
            and result is not None
            and result.roll_commands_rad is not None
            and session is not None
            and tick.sysids == session.sysids
        ):
            for j, s in enumerate(tick.sysids):
                auth = self.authority[s]
                u = safe_roll_command(float(result.roll_commands_rad[j]), self.roll_limit_rad)
                if s in route_conflicts:
                    continue  # its sources conflict: neither commanded nor asked for control
                if auth is Authority.STANDBY and self._may_take_over(s, vehicles.get(s)):
                    self.operator_granted.discard(s)
                    self.authority[s] = Authority.REQUESTING
                    mode_requests.append(s)
                if self.authority[s] is Authority.REQUESTING and self.profile.needs_prestream:
                    if u is not None:
                        prestream[s] = frames.mav_roll_from_paper(u)
                elif auth is Authority.CONTROLLED and u is not None:
                    commands[s] = frames.mav_roll_from_paper(u)
                    self._applied[s] = u
            if self.config.engagement.evasive_target and result.worst_case_target_accel_mps2 is not None:
                accel = np.asarray(result.worst_case_target_accel_mps2, dtype=np.float64)
                if accel.shape == (2,) and np.all(np.isfinite(accel)):
                    evasive = frames.enu_accel_to_ned(accel)
                    evasive_source = result.status.value
        if self.config.engagement.evasive_target:
            if evasive is not None:
                self._evasive_accel_ned = evasive
            elif self._evasive_accel_ned is not None:  # no d* this tick: the last one again
                evasive, evasive_source = self._evasive_accel_ned, "held"
        # everything not commanded stops streaming, except a PX4 pre-stream in flight (stopping it
        # would make the OFFBOARD request fail)
        prestreaming = {
            s
            for s in self.sysids
            if self.profile.needs_prestream and self.authority[s] is Authority.REQUESTING
        }
        release.update(s for s in self.sysids if s not in commands and s not in prestreaming)
        self._predicted_target = self._predict_target(tick, result)
        n = len(tick.sysids)
        commanded = tuple(s for s in tick.sysids if s in commands)
        est = None if result is None else result.state_estimate
        record = TickRecord(
            k=tick.k,
            t_s=tick.t_ms * 1e-3,
            phase=self.phase.value,
            sysids=tuple(tick.sysids),
            commanded_sysids=commanded,
            uav_states=tuple(tuple(row) for row in tick.uav_states),
            detections=tuple(tick.detections),
            fused_target_en_m=tick.fused_en_m,
            target_measured=tick.target_measured,
            fused_cov_en_m2=tick.fused_cov_m2,
            state_estimate=est,
            wind_estimate_en_mps=None if result is None else result.wind_estimate_mps,
            worst_case_accel_en_mps2=None if result is None else result.worst_case_target_accel_mps2,
            predicted_states=None if result is None else result.predicted_states,
            roll_cmd_mav_rad=tuple(commands[s] for s in tick.sysids) if n and len(commanded) == n else None,
            status="planner_building"
            if planner_building
            else "no_measurement"
            if result is None
            else result.status.value,
            iterations=0 if result is None else result.iterations,
            attempts=0 if result is None else result.attempts,
            solve_time_s=0.0 if result is None else result.solve_time_s,
            first_attempt_converged=False if result is None else result.first_attempt_converged,
            first_order_stationary=False if result is None else result.first_order_stationary,
            verified_minmax=False if result is None else result.verified_minmax,
            evasive_accel_source=evasive_source,
            latency_s=None,
            tick_trigger=trigger,
            clock_offsets_ms=tuple((clock_offsets_ms or {}).items()),
        )
        return TickActions(
            record=record,
            commands_mav_rad=commands,
            prestream_mav_rad=prestream,
            mode_requests=tuple(mode_requests),
            release=tuple(sorted(release)),
            evasive_accel_ned=evasive,
            events=tuple(events),
            loiter_points=self.guided_loiter_points(tick, result, commands),
        )

    def guided_loiter_points(
        self,
        tick: TickInput,
        result: PlanResult | None,
        commands_mav_rad: Mapping[int, float],
    ) -> dict[int, tuple[float, float, float]]:
        """Where each commanded ArduPilot aircraft's own GUIDED navigation should loiter (DO_REPOSITION,
        once per tick while it is commanded): on the target estimate x_hat_{k|k} (else the fused
        measurement), at the altitude the planner flies it at (h_j of its plan, above the detections'
        ground plane; the point is also TECS's altitude target in GUIDED). So when commanding stops
        (stale detections, disengagement, a daemon stop) its fallback loiter after ArduPlane's 3 s hold
        is centred on the last known target, not where GUIDED was entered, and an aircraft taken over
        at another height (an overshoot of its climb) settles at the height its plan assumes."""
        if (
            self.profile.name != "ardupilot"
            or self.frame is None
            or not commands_mav_rad
            or tick.spec is None
        ):
            return {}
        n = len(tick.sysids)
        est = None if result is None else result.state_estimate
        if est is not None and len(est) >= 4 * n + 2 and np.all(np.isfinite(est[4 * n : 4 * n + 2])):
            east, north = float(est[4 * n]), float(est[4 * n + 1])
        elif tick.fused_en_m is not None:
            east, north = float(tick.fused_en_m[0]), float(tick.fused_en_m[1])
        else:
            return {}
        points = {}
        for j, s in enumerate(tick.sysids):
            if s in commands_mav_rad:
                up = self._ground_up_m + tick.spec.params.altitudes_m[j]
                points[s] = self.frame.geodetic_from_enu(east, north, up)
        return points

    def _predict_target(self, tick: TickInput, result: PlanResult | None) -> tuple[int, FloatArray] | None:
        """The target position at tick k + 1 from the estimate x_hat_{k|k} (position + T_s velocity)."""
        n = len(tick.sysids)
        est = None if result is None else result.state_estimate
        if est is None or n == 0 or len(est) < 4 * n + 4:
            return None
        x = np.asarray(est, dtype=np.float64)
        predicted = x[4 * n : 4 * n + 2] + self.config.planner.sample_period_s * x[4 * n + 2 : 4 * n + 4]
        return (tick.k + 1, predicted) if np.all(np.isfinite(predicted)) else None
