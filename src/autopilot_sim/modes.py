"""Flight-mode logic of the emulated autopilot: mode numbers, GUIDED attitude targets, PX4 OFFBOARD.

Pure logic (no I/O, no clock of its own): a :class:`ModeLogic` per aircraft turns the current mode,
the last external setpoints and the aircraft's true state into the :class:`LoopTargets` that the
autopilot loops track. Times are simulation seconds of the world clock.

ArduPlane profile (facts read from ArduPilot's ``ArduPlane/GCS_MAVLink_Plane.cpp``
``handle_set_attitude_target``, ``ArduPlane/mode_guided.cpp`` and ``mode_circle.cpp``; nothing copied):

* custom_mode numbers: MANUAL 0, CIRCLE 1, STABILIZE 2, FBWA 5, FBWB 6, CRUISE 7, AUTO 10, RTL 11,
  LOITER 12, TAKEOFF 13, GUIDED 15. This emulator flies CIRCLE, RTL, LOITER and GUIDED; the others
  are refused (DO_SET_MODE answers FAILED).
* SET_ATTITUDE_TARGET is honoured only in GUIDED (silently dropped otherwise, no ACK).
* The type_mask is inverted (``m = type_mask ^ 0xFF``; a set bit then means "use"), and only the bits
  ``0b10000111`` (attitude, yaw-rate, pitch-rate, roll-rate) select angle axes: roll is forced when
  ``m & 0b10000001`` is non-zero, pitch when ``m & 0b10000010``, yaw when ``m & 0b10000100`` (the
  "attitude not ignored" bit 7 therefore forces all three; the body-rate "ignore" bits are re-used
  as per-axis selectors and the rate *values* are never read). The angles come from the quaternion's
  Euler angles. Throttle is forced when the throttle-ignore bit 6 is clear (thrust 0..1 -> percent).
  So type_mask 198 = 0b11000110 forces roll only; 196 forces roll and pitch; 0 forces everything.
* GUIDED's update: each forced axis (roll, pitch) is used while less than 3000 ms have passed since
  the last message that forced it; roll is clamped to +-ROLL_LIMIT_DEG, pitch to the pitch limits.
  Forced throttle is used for 3000 ms too (only when TRIM_THROTTLE > 1). Otherwise the aircraft's own
  navigation runs: a loiter about the guided waypoint, which on entering GUIDED is the current
  location (including altitude), at WP_LOITER_RAD. A forced yaw is recorded by ArduPlane but never
  used by fixed-wing GUIDED, and likewise ignored here.
* MAV_CMD_DO_REPOSITION (COMMAND_INT, ``handle_command_int_do_reposition``): in GUIDED (or with the
  CHANGE_MODE flag, which first enters GUIDED) the guided waypoint moves to the given point: the
  loiter centre and its altitude; param3 > 0 sets the loiter radius, param4 != 0 counter-clockwise.
  GUIDED is not re-entered (``set_mode`` to the current mode is a no-op), so the forced axes and
  their 3 s hold are untouched: a roll-only SET_ATTITUDE_TARGET override keeps flying, and the
  aircraft loiters about the new point once it stops. Outside GUIDED without the flag: FAILED.
* CIRCLE banks at a fixed ROLL_LIMIT / 3 (no centre, no GPS), holding altitude. LOITER circles the
  current location (clockwise, WP_LOITER_RAD) at the current altitude. RTL flies to home and circles
  it at RTL_RADIUS (or WP_LOITER_RAD when 0) at ALT_HOLD_RTL (cm; -1 keeps the current altitude).

PX4 profile (facts from PX4's ``src/modules/mavlink/mavlink_receiver.cpp``, commander and the
fixed-wing offboard docs): custom_mode = (main_mode << 16) | (sub_mode << 24); this emulator flies
AUTO.LOITER (main 4, sub 3; "Hold"), AUTO.RTL (4, 5) and OFFBOARD (main 6). Attitude setpoints are
accepted in any mode (they feed the offboard-signal monitor) and acted on only in OFFBOARD, where
there is no TECS: roll and pitch come from q and throttle from ``thrust`` (trim throttle when the
thrust is ignored). OFFBOARD can be entered only when the setpoint stream has run for more than
1 s at more than 2 Hz; when no setpoint arrives for COM_OF_LOSS_T (default 1 s) the vehicle falls
back to Hold (loiter about the current position).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.airframe.six_dof import euler_from_quaternion as euler_from_unit_quaternion
from autopilot_sim.airframe.six_dof import quaternion_from_euler
from autopilot_sim.autopilot.guidance import orbit_loop_targets
from autopilot_sim.messages import AircraftState, LoopTargets

__all__ = [
    "ATTITUDE_TYPE_MASK_ROLL_ONLY",
    "AttitudeSetpoint",
    "ModeLogic",
    "ModeParams",
    "Orbit",
    "PlaneMode",
    "Profile",
    "Px4MainMode",
    "Px4Mode",
    "Px4SubMode",
    "euler_from_quaternion",
    "px4_custom_mode",
    "quaternion_from_euler",
]

#: SET_ATTITUDE_TARGET type_mask forcing roll only in ArduPlane (docs/INTERFACES.md section 1).
ATTITUDE_TYPE_MASK_ROLL_ONLY = 0b11000110

#: How long a forced axis outlives the last message that forced it (ArduPlane GUIDED) [s].
GUIDED_FORCED_HOLD_S = 3.0

#: PX4's offboard entry condition: the stream must have been alive this long [s] ...
PX4_OFFBOARD_STREAM_MIN_S = 1.0
#: ... with no gap longer than this (i.e. faster than 2 Hz) [s].
PX4_OFFBOARD_MAX_GAP_S = 0.5


class Profile(enum.Enum):
    """Which autopilot the vehicle imitates on the wire."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


class PlaneMode(enum.IntEnum):
    """ArduPlane custom_mode numbers (``Mode::Number``)."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FBWA = 5
    FBWB = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    LOITER = 12
    TAKEOFF = 13
    GUIDED = 15


class Px4MainMode(enum.IntEnum):
    """PX4 ``PX4_CUSTOM_MAIN_MODE``."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4SubMode(enum.IntEnum):
    """PX4 ``PX4_CUSTOM_SUB_MODE_AUTO``."""

    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class Px4Mode(enum.Enum):
    """The PX4 modes this emulator flies, as (main, sub)."""

    HOLD = (Px4MainMode.AUTO, Px4SubMode.LOITER)
    RTL = (Px4MainMode.AUTO, Px4SubMode.RTL)
    OFFBOARD = (Px4MainMode.OFFBOARD, Px4SubMode.NONE)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


_ARDUPILOT_FLOWN = frozenset({PlaneMode.CIRCLE, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.GUIDED})


def euler_from_quaternion(q: tuple[float, float, float, float]) -> tuple[float, float, float] | None:
    """3-2-1 Euler angles (roll, pitch, yaw) [rad] of a (w, x, y, z) quaternion from the wire.

    The quaternion is normalised first; None when it is not finite or (nearly) zero.
    """
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-6:
        return None
    return euler_from_unit_quaternion(w / n, x / n, y / n, z / n)


@dataclass(frozen=True, slots=True)
class ModeParams:
    """Autopilot parameters the mode logic reads (the parameter table keeps them in sync).

    Attributes:
        roll_limit_rad: bank limit applied to forced roll (ROLL_LIMIT_DEG / FW_R_LIM) [rad].
        pitch_max_rad, pitch_min_rad: pitch limits applied to forced pitch [rad].
        loiter_radius_m: loiter radius (WP_LOITER_RAD / NAV_LOITER_RAD) [m].
        cruise_airspeed_mps: airspeed the loops hold (AIRSPEED_CRUISE / FW_AIRSPD_TRIM) [m/s].
        trim_throttle: cruise throttle 0..1 (TRIM_THROTTLE / FW_THR_TRIM).
        rtl_radius_m: RTL loiter radius; 0 uses loiter_radius_m [m].
        rtl_altitude_m: RTL altitude above home, or None to keep the current altitude [m].
        offboard_loss_timeout_s: PX4 COM_OF_LOSS_T [s].
        forced_hold_s: how long a GUIDED forced axis lasts after its last message [s].
    """

    roll_limit_rad: float = math.radians(35.0)
    pitch_max_rad: float = math.radians(20.0)
    pitch_min_rad: float = math.radians(-25.0)
    loiter_radius_m: float = 60.0
    cruise_airspeed_mps: float = 15.0
    trim_throttle: float = 0.45
    rtl_radius_m: float = 0.0
    rtl_altitude_m: float | None = 100.0
    offboard_loss_timeout_s: float = 1.0
    forced_hold_s: float = GUIDED_FORCED_HOLD_S

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(0.0 < self.roll_limit_rad < 0.5 * math.pi, "roll_limit_rad must be in (0, pi/2)")
        require(self.pitch_min_rad < 0.0 < self.pitch_max_rad, "pitch limits must bracket 0")
        require(self.loiter_radius_m > 0.0, "loiter_radius_m must be positive")
        require(self.cruise_airspeed_mps > 0.0, "cruise_airspeed_mps must be positive")
        require(0.0 <= self.trim_throttle <= 1.0, "trim_throttle must be in [0, 1]")
        require(self.rtl_radius_m >= 0.0, "rtl_radius_m must be >= 0")
        require(self.offboard_loss_timeout_s > 0.0, "offboard_loss_timeout_s must be positive")
        require(self.forced_hold_s > 0.0, "forced_hold_s must be positive")


@dataclass(frozen=True, slots=True)
class Orbit:
    """A circle to loiter on: centre (local NED) [m], radius [m], direction, altitude [m above origin]."""

    center_north_m: float
    center_east_m: float
    radius_m: float
    clockwise: bool
    altitude_m: float


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """A decoded SET_ATTITUDE_TARGET (angles from q in the MAVLink convention).

    Attributes:
        type_mask: the raw MAVLink type_mask (ATTITUDE_TARGET_TYPEMASK bits; set = ignore).
        roll_rad, pitch_rad, yaw_rad: Euler angles of q [rad].
        thrust: normalised thrust 0..1 (only read when the throttle-ignore bit is clear).
    """

    type_mask: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust: float


class ModeLogic:
    """Mode state machine of one aircraft, ArduPlane or PX4 flavoured.

    Args:
        profile: which autopilot to imitate.
        params: autopilot parameters (replace with :meth:`set_params` when a PARAM_SET changes them).
        home_north_m, home_east_m: home (RTL centre), local NED [m].
        initial_orbit: the loiter the aircraft is flying at start (warm-up; LOITER / Hold).
    """

    def __init__(
        self,
        profile: Profile,
        params: ModeParams,
        initial_orbit: Orbit,
        home_north_m: float = 0.0,
        home_east_m: float = 0.0,
    ) -> None:
        self.profile = profile
        self.params = params
        self.home_north_m = home_north_m
        self.home_east_m = home_east_m
        self.armed = True
        self._orbit: Orbit = initial_orbit
        self._plane_mode: PlaneMode = PlaneMode.LOITER
        self._px4_mode: Px4Mode = Px4Mode.HOLD
        self._circle_altitude_m = initial_orbit.altitude_m
        # ArduPlane guided_state: forced axes and when they were last refreshed (sim time, s).
        self._forced_roll_rad = 0.0
        self._forced_roll_t: float | None = None
        self._forced_pitch_rad = 0.0
        self._forced_pitch_t: float | None = None
        self._forced_throttle = 0.0
        self._forced_throttle_t: float | None = None
        # PX4 offboard signal monitor.
        self._sp_stream_start_t: float | None = None
        self._sp_last_t: float | None = None
        self._last_setpoint: AttitudeSetpoint | None = None
        self.offboard_failsafes = 0

    # -- mode reporting --------------------------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode in the profile's encoding."""
        if self.profile is Profile.ARDUPILOT:
            return int(self._plane_mode)
        main, sub = self._px4_mode.value
        return px4_custom_mode(main, sub)

    @property
    def mode_name(self) -> str:
        """Human-readable mode name (truth log)."""
        if self.profile is Profile.ARDUPILOT:
            return self._plane_mode.name
        return {Px4Mode.HOLD: "AUTO.LOITER", Px4Mode.RTL: "AUTO.RTL", Px4Mode.OFFBOARD: "OFFBOARD"}[
            self._px4_mode
        ]

    @property
    def is_externally_steered(self) -> bool:
        """True in GUIDED (ArduPlane) or OFFBOARD (PX4): the modes that hold the lockstep clock."""
        if self.profile is Profile.ARDUPILOT:
            return self._plane_mode is PlaneMode.GUIDED
        return self._px4_mode is Px4Mode.OFFBOARD

    @property
    def has_timed_transitions(self) -> bool:
        """Whether :meth:`update` can change anything now (PX4 OFFBOARD's setpoint-loss failsafe)."""
        return self.profile is Profile.PX4 and self._px4_mode is Px4Mode.OFFBOARD

    @property
    def orbit(self) -> Orbit:
        """The circle the aircraft's own navigation flies (when no axis is forced)."""
        return self._orbit

    def set_params(self, params: ModeParams) -> None:
        """Adopt new parameters; a loiter radius change takes effect on the current orbit."""
        radius_changed = params.loiter_radius_m != self.params.loiter_radius_m
        self.params = params
        if radius_changed and not (self._in_rtl() and params.rtl_radius_m > 0.0):
            self._orbit = replace(self._orbit, radius_m=params.loiter_radius_m)

    def _in_rtl(self) -> bool:
        if self.profile is Profile.ARDUPILOT:
            return self._plane_mode is PlaneMode.RTL
        return self._px4_mode is Px4Mode.RTL

    # -- mode changes ----------------------------------------------------------------------------
    def _orbit_here(self, state: AircraftState) -> Orbit:
        return Orbit(state.north_m, state.east_m, self.params.loiter_radius_m, True, state.altitude_m)

    def _rtl_orbit(self, state: AircraftState) -> Orbit:
        p = self.params
        radius = p.rtl_radius_m if p.rtl_radius_m > 0.0 else p.loiter_radius_m
        alt = state.altitude_m if p.rtl_altitude_m is None else p.rtl_altitude_m
        return Orbit(self.home_north_m, self.home_east_m, radius, True, alt)

    def start_guided(self, orbit: Orbit) -> None:
        """Start in GUIDED (ArduPlane) with its own loiter on ``orbit`` (emulator start option)."""
        if self.profile is not Profile.ARDUPILOT:
            raise ValueError("only the ArduPlane profile can start in GUIDED")
        self._clear_forced()
        self._orbit = orbit
        self._plane_mode = PlaneMode.GUIDED

    def set_plane_mode(self, mode: int, state: AircraftState) -> bool:
        """ArduPlane DO_SET_MODE / SET_MODE: switch to ``mode`` (custom_mode number).

        Returns False (mode unchanged) for unknown modes and those this emulator does not fly.
        Re-entering the current mode re-runs its entry (as ArduPlane does for GUIDED and LOITER).
        """
        if self.profile is not Profile.ARDUPILOT:
            return False
        try:
            new = PlaneMode(int(mode))
        except ValueError:
            return False
        if new not in _ARDUPILOT_FLOWN:
            return False
        self._clear_forced()
        if new in (PlaneMode.GUIDED, PlaneMode.LOITER):
            self._orbit = self._orbit_here(state)
        elif new is PlaneMode.RTL:
            self._orbit = self._rtl_orbit(state)
        elif new is PlaneMode.CIRCLE:
            self._circle_altitude_m = state.altitude_m
        self._plane_mode = new
        return True

    def reposition_guided(
        self, north_m: float, east_m: float, altitude_m: float, radius_m: float | None, clockwise: bool
    ) -> bool:
        """ArduPlane DO_REPOSITION in GUIDED: the guided loiter moves to the point (forced axes kept).
        Returns False (nothing changed) outside GUIDED or for the PX4 profile."""
        if self.profile is not Profile.ARDUPILOT or self._plane_mode is not PlaneMode.GUIDED:
            return False
        radius = radius_m if radius_m is not None and radius_m > 0.0 else self._orbit.radius_m
        self._orbit = Orbit(north_m, east_m, radius, clockwise, altitude_m)
        return True

    def set_px4_mode(self, main: int, sub: int, state: AircraftState, now_s: float) -> bool:
        """PX4 DO_SET_MODE(base, main, sub). OFFBOARD needs a live setpoint stream (> 2 Hz, > 1 s)."""
        if self.profile is not Profile.PX4:
            return False
        target: Px4Mode | None = None
        if int(main) == Px4MainMode.OFFBOARD:
            target = Px4Mode.OFFBOARD
        elif int(main) == Px4MainMode.AUTO and int(sub) == Px4SubMode.LOITER:
            target = Px4Mode.HOLD
        elif int(main) == Px4MainMode.AUTO and int(sub) == Px4SubMode.RTL:
            target = Px4Mode.RTL
        if target is None:
            return False
        if target is Px4Mode.OFFBOARD:
            if not self.offboard_signal_ok(now_s):
                return False
        elif target is Px4Mode.HOLD:
            self._orbit = self._orbit_here(state)
        else:
            self._orbit = self._rtl_orbit(state)
        self._px4_mode = target
        return True

    def offboard_signal_ok(self, now_s: float) -> bool:
        """PX4's entry test: setpoints streaming for > 1 s with gaps < 0.5 s, the last one fresh."""
        if self._sp_last_t is None or self._sp_stream_start_t is None:
            return False
        fresh = now_s - self._sp_last_t <= PX4_OFFBOARD_MAX_GAP_S
        return fresh and (self._sp_last_t - self._sp_stream_start_t) > PX4_OFFBOARD_STREAM_MIN_S - 1e-9

    def _clear_forced(self) -> None:
        self._forced_roll_t = None
        self._forced_pitch_t = None
        self._forced_throttle_t = None

    # -- setpoints -------------------------------------------------------------------------------
    def attitude_target(self, setpoint: AttitudeSetpoint, now_s: float) -> bool:
        """Apply a SET_ATTITUDE_TARGET at ``now_s``; returns whether the vehicle took it.

        ArduPlane: only in GUIDED, axes selected by the inverted type_mask (module docstring).
        PX4: recorded in any mode (offboard signal), steering only in OFFBOARD.
        """
        if self.profile is Profile.ARDUPILOT:
            if self._plane_mode is not PlaneMode.GUIDED:
                return False
            use = (setpoint.type_mask ^ 0xFF) & 0xFF
            axes = use & 0b10000111
            if axes & 0b10000001:
                self._forced_roll_rad = setpoint.roll_rad
                self._forced_roll_t = now_s
            if axes & 0b10000010:
                self._forced_pitch_rad = setpoint.pitch_rad
                self._forced_pitch_t = now_s
            if use & 0b01000000:
                self._forced_throttle = min(max(setpoint.thrust, 0.0), 1.0)
                self._forced_throttle_t = now_s
            return True
        # PX4: the offboard signal monitor sees every setpoint.
        if self._sp_last_t is None or now_s - self._sp_last_t > PX4_OFFBOARD_MAX_GAP_S:
            self._sp_stream_start_t = now_s
        self._sp_last_t = now_s
        self._last_setpoint = setpoint
        return True

    def _fresh(self, t: float | None, now_s: float) -> bool:
        return t is not None and now_s - t < self.params.forced_hold_s

    # -- per-step update -------------------------------------------------------------------------
    def update(self, state: AircraftState, now_s: float) -> str | None:
        """Time-driven transitions (PX4 offboard-loss failsafe); returns an event text or None."""
        if (
            self.profile is Profile.PX4
            and self._px4_mode is Px4Mode.OFFBOARD
            and (self._sp_last_t is None or now_s - self._sp_last_t > self.params.offboard_loss_timeout_s)
        ):
            self._px4_mode = Px4Mode.HOLD
            self._orbit = self._orbit_here(state)
            self.offboard_failsafes += 1
            return "offboard setpoints lost: failsafe to Hold"
        return None

    def loop_targets(self, state: AircraftState, now_s: float) -> LoopTargets:
        """What the loops track now (frames and units as in :class:`LoopTargets`)."""
        p = self.params
        throttle: float | None = None if self.armed else 0.0
        if self.profile is Profile.ARDUPILOT and self._plane_mode is PlaneMode.CIRCLE:
            return LoopTargets(
                roll_rad=p.roll_limit_rad / 3.0,
                course_rad=None,
                altitude_m=self._circle_altitude_m,
                airspeed_mps=p.cruise_airspeed_mps,
                throttle=throttle,
            )
        if self.profile is Profile.PX4 and self._px4_mode is Px4Mode.OFFBOARD and self._last_setpoint:
            sp = self._last_setpoint
            thrust_used = not (sp.type_mask & 0b01000000)
            return LoopTargets(
                roll_rad=_clamp(sp.roll_rad, p.roll_limit_rad),
                course_rad=None,
                altitude_m=self._orbit.altitude_m,
                airspeed_mps=p.cruise_airspeed_mps,
                pitch_rad=min(max(sp.pitch_rad, p.pitch_min_rad), p.pitch_max_rad),
                throttle=(min(max(sp.thrust, 0.0), 1.0) if thrust_used else p.trim_throttle)
                if self.armed
                else 0.0,
            )
        o = self._orbit
        if self.profile is Profile.ARDUPILOT and self._plane_mode is PlaneMode.GUIDED:
            roll = (
                _clamp(self._forced_roll_rad, p.roll_limit_rad)
                if self._fresh(self._forced_roll_t, now_s)
                else None
            )
            pitch = (
                min(max(self._forced_pitch_rad, p.pitch_min_rad), p.pitch_max_rad)
                if self._fresh(self._forced_pitch_t, now_s)
                else None
            )
            if throttle is None and p.trim_throttle > 0.01 and self._fresh(self._forced_throttle_t, now_s):
                throttle = self._forced_throttle
            if roll is not None:
                # Forced roll replaces the loiter's course command (no orbit guidance needed).
                return LoopTargets(
                    roll_rad=roll,
                    course_rad=None,
                    altitude_m=o.altitude_m,
                    airspeed_mps=p.cruise_airspeed_mps,
                    pitch_rad=pitch,
                    throttle=throttle,
                )
        else:
            pitch = None
        base = orbit_loop_targets(
            state,
            o.center_north_m,
            o.center_east_m,
            o.radius_m,
            o.clockwise,
            o.altitude_m,
            p.cruise_airspeed_mps,
        )
        if pitch is not None or throttle is not None:
            base = replace(base, pitch_rad=pitch, throttle=throttle)
        return base


def _clamp(value: float, limit: float) -> float:
    return limit if value > limit else (-limit if value < -limit else value)
