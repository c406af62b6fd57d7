"""The composite aircraft: airframe (6-DOF or kinematic) + successive-loop-closure autopilot.

``Aircraft.step(dt_s, targets, wind_ned_mps)`` advances the physics and the autopilot together by
``dt_s`` in equal internal steps of at most 1/physics_rate_hz (>= 100 Hz, RK4), the autopilot
running once per internal step with the targets and wind held. ``Aircraft.state`` is the truth
(:class:`~autopilot_sim.messages.AircraftState`, NED about the run's origin, aerospace angles).

Wind: the wind passed to a step is the air mass's velocity in NED [m/s]. The first wind an aircraft
sees is adopted without disturbing its airspeed (it starts trimmed relative to the air); later
changes (gusts, a new constant wind) act physically: the inertial velocity is continuous and the
air-relative velocity jumps.

Roll time constant: the 6-DOF aircraft's closed roll loop, fitted by a first-order lag to a 20 deg
step of the roll setpoint from wings-level trim at 15 m/s and 40 m (:func:`identify_roll_time_constant`,
printed by ``benchmarks/bench_autopilot_sim_physics.py``), is :data:`ROLL_TIME_CONSTANT_S` = 0.46 s
(measured: 0.463 / 0.464 / 0.467 s for 10 / 20 / 30 deg steps, steady-state gain 1.002-1.003, RMS fit
residual 0.1-0.3 deg; design target 0.5 s). The
kinematic airframe uses the same value by default, and the planner's alpha_phi (eq. 2) must be
``1 / ROLL_TIME_CONSTANT_S``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.airframe.kinematic import KinematicAirframe, KinematicParams
from autopilot_sim.airframe.params import MY_TWIN_DREAM, AirframeParams
from autopilot_sim.airframe.six_dof import SixDofAirframe, trim
from autopilot_sim.autopilot.guidance import GRAVITY_MPS2, wrap_pi
from autopilot_sim.autopilot.loops import (
    AutopilotGains,
    CourseLoop,
    SuccessiveLoopAutopilot,
    TrimCommands,
    course_gains,
    design_gains,
)
from autopilot_sim.autopilot.pid import saturate
from autopilot_sim.messages import AircraftState, LoopTargets

__all__ = [
    "ROLL_DESIGN_TIME_CONSTANT_S",
    "ROLL_TIME_CONSTANT_S",
    "Aircraft",
    "AircraftConfig",
    "RollIdentification",
    "fit_first_order",
    "identify_roll_time_constant",
]

#: Identified first-order time constant of the 6-DOF aircraft's closed roll loop [s] (see module
#: docstring): 0.464 s for a 20 deg step (0.47-0.49 s for 30-35 deg steps); alpha_phi = 1 / 0.46.
ROLL_TIME_CONSTANT_S = 0.46

#: Design target of the 6-DOF roll loop [s] (ArduPlane's RLL2SRV_TCONST default); the achieved time
#: constant is ROLL_TIME_CONSTANT_S.
ROLL_DESIGN_TIME_CONSTANT_S = 0.5

AirframeKind = Literal["6dof", "kinematic"]


@dataclass(frozen=True, slots=True)
class AircraftConfig:
    """How one aircraft is built and where it starts (airborne, in trim, wings level).

    Attributes:
        airframe: ``"6dof"`` (rigid body, default) or ``"kinematic"`` (eq. 2 with tan(phi)).
        north_m, east_m: initial position, local NED [m].
        altitude_m: initial altitude above the origin [m].
        yaw_rad: initial heading from North, clockwise [rad].
        airspeed_mps: initial (trim) airspeed [m/s].
        roll_limit_rad: roll limit of every roll command (ROLL_LIMIT_DEG; Table 1: 35 deg) [rad].
        physics_rate_hz: internal integration/autopilot rate [Hz], >= 100.
        roll_time_constant_s: the kinematic airframe's 1/alpha_phi [s]; defaults to the 6-DOF
            aircraft's identified :data:`ROLL_TIME_CONSTANT_S` (the 6-DOF roll loop is designed for
            :data:`ROLL_DESIGN_TIME_CONSTANT_S` and ignores this field).
        airframe_params: 6-DOF coefficient set (default: My Twin Dream, see airframe.params).
        gains: autopilot gains; None designs them from the trim point (B&M ch. 6).
        min_airspeed_mps, max_airspeed_mps: airspeed commands are clamped to this range [m/s]
            (like ArduPlane's ARSPD_FBW_MIN/MAX).
    """

    airframe: AirframeKind = "6dof"
    north_m: float = 0.0
    east_m: float = 0.0
    altitude_m: float = 40.0
    yaw_rad: float = 0.0
    airspeed_mps: float = 15.0
    roll_limit_rad: float = math.radians(35.0)
    physics_rate_hz: float = 100.0
    roll_time_constant_s: float = ROLL_TIME_CONSTANT_S
    airframe_params: AirframeParams = field(default=MY_TWIN_DREAM)
    gains: AutopilotGains | None = None
    min_airspeed_mps: float = 10.0
    max_airspeed_mps: float = 25.0

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(
            self.airframe in ("6dof", "kinematic"),
            f"airframe must be '6dof' or 'kinematic', got {self.airframe!r}",
        )
        require(8.0 <= self.airspeed_mps <= 40.0, "airspeed_mps must be within 8..40 m/s")
        require(self.altitude_m > 0.0, "altitude_m must be positive (the aircraft starts airborne)")
        require(0.0 < self.roll_limit_rad < math.radians(80.0), "roll_limit_rad must be within (0, 80 deg)")
        require(self.physics_rate_hz >= 100.0, "physics_rate_hz must be >= 100 Hz")
        require(self.roll_time_constant_s > 0.0, "roll_time_constant_s must be positive")
        require(
            5.0 <= self.min_airspeed_mps <= self.airspeed_mps <= self.max_airspeed_mps,
            "need 5 <= min_airspeed_mps <= airspeed_mps <= max_airspeed_mps",
        )


class _Core(Protocol):
    """What the composite needs of an airframe + its loops (both cores implement it)."""

    roll_cmd_rad: float

    def set_wind(self, wn: float, we: float, wd: float) -> None: ...
    def adopt_wind(self, wn: float, we: float, wd: float) -> None: ...
    def wind(self) -> tuple[float, float, float]: ...
    def substep(self, h: float, t: LoopTargets, lim: float) -> None: ...
    def state(self, time_s: float) -> AircraftState: ...


class _KinematicCore:
    """Kinematic airframe + course loop behind the composite's interface (private)."""

    __slots__ = ("_chi_active", "_course", "af", "roll_cmd_rad", "throttle")

    def __init__(self, config: AircraftConfig, turn: tuple[float, bool] | None) -> None:
        va = config.airspeed_mps
        roll_rad = (
            0.0 if turn is None else (1.0 if turn[1] else -1.0) * math.atan(va**2 / (GRAVITY_MPS2 * turn[0]))
        )
        self.af = KinematicAirframe(
            KinematicParams(roll_time_constant_s=config.roll_time_constant_s),
            config.north_m,
            config.east_m,
            config.altitude_m,
            config.yaw_rad,
            config.airspeed_mps,
            roll_rad,
        )
        kp, ki = course_gains(config.roll_time_constant_s, config.airspeed_mps)
        self._course = CourseLoop(kp, ki, config.roll_limit_rad)
        self._chi_active = False
        self.roll_cmd_rad = roll_rad
        self.throttle = 0.5

    def set_wind(self, wn: float, we: float, wd: float) -> None:
        self.af.wind_n, self.af.wind_e, self.af.wind_d = wn, we, wd

    def adopt_wind(self, wn: float, we: float, wd: float) -> None:
        self.set_wind(wn, we, wd)

    def wind(self) -> tuple[float, float, float]:
        return self.af.wind_n, self.af.wind_e, self.af.wind_d

    def substep(self, h: float, t: LoopTargets, lim: float) -> None:
        af = self.af
        if t.roll_rad is not None:
            self._chi_active = False
            phi_c = saturate(t.roll_rad, -lim, lim)
        else:
            if not self._chi_active:
                self._course.reset()
                self._chi_active = True
            vn = af.airspeed_mps * math.cos(af.yaw_rad) + af.wind_n
            ve = af.airspeed_mps * math.sin(af.yaw_rad) + af.wind_e
            chi = math.atan2(ve, vn)
            chi_c = t.course_rad if t.course_rad is not None else chi
            phi_c = self._course.roll_command(chi_c, chi, t.roll_feedforward_rad, h)
        self.roll_cmd_rad = phi_c
        self.throttle = 0.5 if t.throttle is None else saturate(t.throttle, 0.0, 1.0)
        af.step(h, phi_c, t.altitude_m, t.airspeed_mps, t.pitch_rad)

    def state(self, time_s: float) -> AircraftState:
        af = self.af
        va = af.airspeed_mps
        climb = af.climb_mps
        theta = math.asin(max(-1.0, min(1.0, climb / va)))
        psi, phi = af.yaw_rad, af.roll_rad
        psidot = af.yaw_rate_radps
        ct = math.cos(theta)
        return AircraftState(
            time_s=time_s,
            north_m=af.north_m,
            east_m=af.east_m,
            down_m=-af.altitude_m,
            # The kinematic model's Va is its horizontal air speed (eq. 2): report the velocity the
            # position actually integrates, so truth velocity = d(truth position)/dt.
            v_north_mps=va * math.cos(psi) + af.wind_n,
            v_east_mps=va * math.sin(psi) + af.wind_e,
            v_down_mps=-climb + af.wind_d,
            u_mps=va,
            v_mps=0.0,
            w_mps=0.0,
            roll_rad=phi,
            pitch_rad=theta,
            yaw_rad=psi,
            p_radps=af.roll_rate_radps,
            q_radps=psidot * math.sin(phi) * ct,
            r_radps=psidot * math.cos(phi) * ct,
            airspeed_mps=va,
            alpha_rad=0.0,
            beta_rad=0.0,
            throttle=self.throttle,
        )


class _SixDofCore:
    """6-DOF airframe + successive-loop-closure autopilot behind the composite's interface (private)."""

    __slots__ = ("af", "ap", "roll_cmd_rad", "throttle")

    def __init__(self, config: AircraftConfig, turn: tuple[float, bool] | None) -> None:
        p = config.airframe_params
        level = trim(p, config.airspeed_mps)
        point = level if turn is None else trim(p, config.airspeed_mps, turn[0], turn[1])
        self.af = SixDofAirframe(
            p, point.state(config.north_m, config.east_m, config.altitude_m, config.yaw_rad)
        )
        gains = config.gains or design_gains(
            p,
            level.airspeed_mps,
            level.alpha_rad,
            level.throttle,
            level.elevator_rad,
            ROLL_DESIGN_TIME_CONSTANT_S,
        )
        trim_cmd = TrimCommands(level.pitch_rad, level.elevator_rad, level.throttle)
        self.ap = SuccessiveLoopAutopilot(gains, trim_cmd, p, config.roll_limit_rad)
        # Start the integrators where the trim point needs them (no transient at t = 0).
        q_term = point.pitch_rad + (
            point.elevator_rad - level.elevator_rad + gains.pitch_kd * point.q_radps
        ) / (gains.pitch_kp)
        self.ap.reset(
            roll_integral=point.aileron_rad / gains.roll_rate_ki,
            altitude_integral=(q_term - level.pitch_rad) / gains.altitude_ki,
            speed_integral=(point.throttle - level.throttle) / gains.airspeed_ki,
            sideslip_integral=point.rudder_rad / gains.sideslip_ki,
        )
        self.roll_cmd_rad = point.roll_rad
        self.throttle = point.throttle

    def set_wind(self, wn: float, we: float, wd: float) -> None:
        self.af.set_wind(wn, we, wd)

    def adopt_wind(self, wn: float, we: float, wd: float) -> None:
        self.af.adopt_wind(wn, we, wd)

    def wind(self) -> tuple[float, float, float]:
        return self.af.wind_n, self.af.wind_e, self.af.wind_d

    def substep(self, h: float, t: LoopTargets, lim: float) -> None:
        af = self.af
        x = af.x
        e0, e1, e2, e3 = x[6], x[7], x[8], x[9]
        roll = math.atan2(2.0 * (e0 * e1 + e2 * e3), e0 * e0 + e3 * e3 - e1 * e1 - e2 * e2)
        sp = 2.0 * (e0 * e2 - e1 * e3)
        pitch = math.asin(1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp))
        u, v, w = x[3], x[4], x[5]
        # Course over ground: horizontal part of R v_r + wind.
        vn = (
            (e0 * e0 + e1 * e1 - e2 * e2 - e3 * e3) * u
            + 2.0 * (e1 * e2 - e3 * e0) * v
            + 2.0 * (e1 * e3 + e2 * e0) * w
            + af.wind_n
        )
        ve = (
            2.0 * (e1 * e2 + e3 * e0) * u
            + (e0 * e0 - e1 * e1 + e2 * e2 - e3 * e3) * v
            + 2.0 * (e2 * e3 - e1 * e0) * w
            + af.wind_e
        )
        va = math.sqrt(u * u + v * v + w * w)
        q, r = x[11], x[12]
        phidot = x[10] + math.tan(pitch) * (q * math.sin(roll) + r * math.cos(roll))
        c = self.ap.update(t, h, math.atan2(ve, vn), roll, pitch, phidot, q, -x[2], va, math.asin(v / va))
        self.roll_cmd_rad = self.ap.last_roll_cmd_rad
        self.throttle = c.throttle
        af.step(h, c.aileron_rad, c.elevator_rad, c.rudder_rad, c.throttle)

    def state(self, time_s: float) -> AircraftState:
        af = self.af
        pn, pe, pd, u, v, w, e0, e1, e2, e3, p, q, r = af.x
        e00, e11, e22, e33 = e0 * e0, e1 * e1, e2 * e2, e3 * e3
        sp = 2.0 * (e0 * e2 - e1 * e3)
        va = math.sqrt(u * u + v * v + w * w)
        # Positional construction, rotation inlined: this runs once per step() call.
        return AircraftState(
            time_s,
            pn,
            pe,
            pd,
            (e00 + e11 - e22 - e33) * u
            + 2.0 * ((e1 * e2 - e3 * e0) * v + (e1 * e3 + e2 * e0) * w)
            + af.wind_n,
            2.0 * (e1 * e2 + e3 * e0) * u
            + (e00 - e11 + e22 - e33) * v
            + 2.0 * (e2 * e3 - e1 * e0) * w
            + af.wind_e,
            2.0 * ((e1 * e3 - e2 * e0) * u + (e2 * e3 + e1 * e0) * v)
            + (e00 - e11 - e22 + e33) * w
            + af.wind_d,
            u,
            v,
            w,
            math.atan2(2.0 * (e0 * e1 + e2 * e3), e00 + e33 - e11 - e22),
            math.asin(1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp)),
            math.atan2(2.0 * (e0 * e3 + e1 * e2), e00 + e11 - e22 - e33),
            p,
            q,
            r,
            va,
            math.atan2(w, u),
            math.asin(v / va),
            self.throttle,
        )


class Aircraft:
    """One emulated fixed-wing aircraft (truth physics + its autopilot's loops).

    Args:
        config: how it is built and where it starts.

    The aircraft starts airborne, trimmed in wings-level flight at ``config.airspeed_mps`` and
    ``config.altitude_m``, heading ``config.yaw_rad``; :meth:`start_circling` re-places it in a
    trimmed turn on a circle (the paper's warm-up).
    """

    def __init__(self, config: AircraftConfig) -> None:
        self.config = config
        self._h_max = 1.0 / config.physics_rate_hz
        self._time_s = 0.0
        self._core: _Core = self._build(config, None)
        self._wind_ned_mps: tuple[float, float, float] | None = None
        # Built on demand (the world reads it at 50 Hz, not at every physics step).
        self._state: AircraftState | None = self._core.state(0.0)

    @staticmethod
    def _build(config: AircraftConfig, turn: tuple[float, bool] | None) -> _Core:
        if config.airframe == "kinematic":
            return _KinematicCore(config, turn)
        return _SixDofCore(config, turn)

    @property
    def roll_limit_rad(self) -> float:
        """Roll limit applied to every roll command [rad]."""
        return self.config.roll_limit_rad

    @property
    def state(self) -> AircraftState:
        """Truth state after the last step."""
        st = self._state
        if st is None:
            st = self._state = self._core.state(self._time_s)
        return st

    @property
    def time_s(self) -> float:
        """Simulation time of this aircraft [s]."""
        return self._time_s

    @property
    def roll_command_rad(self) -> float:
        """Roll command the roll loop tracked in the last internal step [rad, + = right]."""
        return self._core.roll_cmd_rad

    def step(
        self, dt_s: float, targets: LoopTargets, wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> AircraftState:
        """Advance physics + autopilot by ``dt_s`` [s] tracking ``targets`` in the wind [m/s, NED].

        The airspeed command is clamped to [min_airspeed_mps, max_airspeed_mps] and every roll
        command to +-roll_limit_rad. Returns the new truth state.
        """
        self.advance(dt_s, targets, wind_ned_mps)
        return self.state

    def advance(
        self, dt_s: float, targets: LoopTargets, wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> None:
        """:meth:`step` without building the state (it is built when :attr:`state` is next read)."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        core = self._core
        if wind_ned_mps is not self._wind_ned_mps:
            wn, we, wd = wind_ned_mps
            if self._wind_ned_mps is None:
                core.adopt_wind(wn, we, wd)
            elif core.wind() != (wn, we, wd):
                core.set_wind(wn, we, wd)
            self._wind_ned_mps = wind_ned_mps
        cfg = self.config
        va_c = targets.airspeed_mps
        if not cfg.min_airspeed_mps <= va_c <= cfg.max_airspeed_mps:
            va_c = saturate(va_c, cfg.min_airspeed_mps, cfg.max_airspeed_mps)
            targets = dataclasses.replace(targets, airspeed_mps=va_c)
        n = max(1, math.ceil(dt_s / self._h_max - 1e-9))
        h = dt_s / n
        lim = cfg.roll_limit_rad
        for _ in range(n):
            core.substep(h, targets, lim)
        self._time_s += dt_s
        self._state = None

    def start_circling(
        self,
        center_ne_m: tuple[float, float],
        radius_m: float,
        clockwise: bool,
        altitude_m: float,
        wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> AircraftState:
        """Re-place the aircraft on a circle, in a steady coordinated turn (warm-up loiter).

        The aircraft goes to the point of the circle on its current bearing from the centre (North of
        it if it is at the centre), at ``altitude_m``, heading along the circle's tangent in the
        direction given by ``clockwise`` (seen from above), banked at the still-air turn bank
        ``atan(Va^2 / (g R))`` and trimmed in that turn; ``wind_ned_mps`` is adopted as the air
        mass. The clock is kept. Returns the new state.
        """
        if radius_m <= 0.0:
            raise ValueError(f"radius_m must be positive, got {radius_m}")
        cn, ce = center_ne_m
        here = self.state
        dn, de = here.north_m - cn, here.east_m - ce
        bearing = math.atan2(de, dn) if math.hypot(dn, de) > 1e-6 else 0.0
        lam = 1.0 if clockwise else -1.0
        yaw = wrap_pi(bearing + lam * 0.5 * math.pi)
        placed = dataclasses.replace(
            self.config,
            north_m=cn + radius_m * math.cos(bearing),
            east_m=ce + radius_m * math.sin(bearing),
            altitude_m=altitude_m,
            yaw_rad=yaw,
        )
        self._core = self._build(placed, (radius_m, clockwise))
        self._core.adopt_wind(*wind_ned_mps)
        self._wind_ned_mps = wind_ned_mps
        self._state = None
        return self.state


@dataclass(frozen=True, slots=True)
class RollIdentification:
    """First-order fit phi(t) = gain * step * (1 - exp(-t / tau)) of a roll-setpoint step response.

    Attributes:
        time_constant_s: fitted tau [s] (alpha_phi = 1 / tau).
        gain: fitted steady-state gain (1 = no steady-state error).
        rms_residual_rad: RMS fit residual [rad].
        step_rad: size of the roll setpoint step [rad].
    """

    time_constant_s: float
    gain: float
    rms_residual_rad: float
    step_rad: float


def fit_first_order(times_s: list[float], values: list[float], step: float) -> RollIdentification:
    """Least-squares fit of ``values ~ K step (1 - exp(-t/tau))`` (K closed form, tau golden section)."""
    if len(times_s) != len(values) or len(times_s) < 3:
        raise ValueError("need at least three samples of equal-length times and values")

    def sse_and_gain(tau: float) -> tuple[float, float]:
        basis = [step * (1.0 - math.exp(-t / tau)) for t in times_s]
        bb = sum(b * b for b in basis)
        k = sum(b * y for b, y in zip(basis, values, strict=True)) / bb
        return sum((y - k * b) ** 2 for b, y in zip(basis, values, strict=True)), k

    lo, hi = 0.01, 10.0
    inv_phi = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - inv_phi * (b - a), a + inv_phi * (b - a)
    fc, fd = sse_and_gain(c)[0], sse_and_gain(d)[0]
    for _ in range(80):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - inv_phi * (b - a)
            fc = sse_and_gain(c)[0]
        else:
            a, c, fc = c, d, fd
            d = a + inv_phi * (b - a)
            fd = sse_and_gain(d)[0]
    tau = 0.5 * (a + b)
    sse, k = sse_and_gain(tau)
    return RollIdentification(tau, k, math.sqrt(sse / len(values)), step)


def identify_roll_time_constant(
    config: AircraftConfig | None = None, step_rad: float = math.radians(20.0), duration_s: float = 4.0
) -> RollIdentification:
    """Identify 1/alpha_phi: fit a first-order lag to the roll response to a roll-setpoint step.

    The aircraft (default: the 6-DOF one at 15 m/s, 40 m) starts wings level in trim; at t = 0 the
    forced roll target steps to ``step_rad`` while altitude and airspeed are held; phi(t) is
    sampled at the physics rate for ``duration_s`` and fitted (:func:`fit_first_order`).
    """
    cfg = config if config is not None else AircraftConfig()
    ac = Aircraft(cfg)
    targets = LoopTargets(
        roll_rad=step_rad, course_rad=None, altitude_m=cfg.altitude_m, airspeed_mps=cfg.airspeed_mps
    )
    h = 1.0 / cfg.physics_rate_hz
    times: list[float] = []
    rolls: list[float] = []
    for _ in range(round(duration_s / h)):
        s = ac.step(h, targets)
        times.append(s.time_s)
        rolls.append(s.roll_rad)
    return fit_first_order(times, rolls, step_rad)
