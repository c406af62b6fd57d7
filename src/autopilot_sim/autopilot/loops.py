"""Successive-loop-closure autopilot (Beard & McLain, *Small Unmanned Aircraft*, 2012, ch. 6).

Lateral:  course chi --PI--> roll command phi_c (+ feed-forward, limited to the roll limit, 35 deg)
          roll phi --P--> roll-rate command p_c = (phi_c - phi) / tau_phi (limited)
          roll rate p --feed-forward + PI--> aileron delta_a
            (together a PD on roll with measured-rate damping, plus an integrator; this is the
            structure of ArduPlane's roll controller, whose RLL2SRV_TCONST is tau_phi)
          sideslip beta --PI--> rudder delta_r (sideslip hold, B&M 6.5.2 first edition)
Longitudinal: altitude h --PI--> pitch command theta_c (limited)
          pitch theta --PD with measured rate q--> elevator delta_e (about its trim value)
          airspeed Va --PI--> throttle delta_t (about its trim value, 0..1)

Each loop tracks what :class:`~autopilot_sim.messages.LoopTargets` asks: forced roll or course; forced
pitch or altitude; forced throttle or airspeed. All PI loops have conditional-integration
anti-windup (:mod:`autopilot_sim.autopilot.pid`).

Gains are designed from the airframe's transfer functions at trim (B&M 5.4 and 6.3-6.4):

    roll:   phi/delta_a = a_phi2 / (s (s + a_phi1)),
            a_phi1 = -rho Va^2 S b C_p_p b / (4 Va),  a_phi2 = rho Va^2 S b C_p_delta_a / 2
    pitch:  theta/delta_e = a_theta3 / (s^2 + a_theta1 s + a_theta2)
    speed:  Va/delta_t = a_V2 / (s + a_V1)

The roll loop is built so that, closed, it behaves like the paper's first-order roll model (eq. 2,
1/alpha_phi): the rate loop inverts the roll damping with the feed-forward a_phi1 / a_phi2 and is
stiffened by k_p,rate (closed rate pole at -(a_phi1 + a_phi2 k_p,rate) ~ -35 1/s), so
phi' ~= p_c = (phi_c - phi) / tau_phi; the rate integrator removes the airframe's steady overbanking
moment (C_ell_r r, C_ell_beta beta) in turns. ``roll_time_constant_s`` (default 0.5 s, ArduPlane's
RLL2SRV_TCONST default) is the design target; the time constant actually achieved by the 6-DOF
aircraft is identified by :func:`autopilot_sim.aircraft.identify_roll_time_constant`.

The course loop (B&M 6.3.2): k_p = 2 zeta omega Vg / g, k_i = omega^2 Vg / g with
omega = 1 / (tau_phi W_chi), bandwidth separation W_chi = 4 from the roll loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.airframe.params import AirframeParams
from autopilot_sim.autopilot.guidance import wrap_pi
from autopilot_sim.autopilot.pid import PIController, saturate
from autopilot_sim.messages import LoopTargets

__all__ = [
    "AutopilotGains",
    "ControlSurfaces",
    "CourseLoop",
    "SuccessiveLoopAutopilot",
    "TrimCommands",
    "course_gains",
    "design_gains",
]


@dataclass(frozen=True, slots=True)
class AutopilotGains:
    """Gains and limits of the successive-loop-closure autopilot (units: control / error unit).

    Attributes:
        roll_angle_gain [(rad/s) roll-rate command / rad roll error] (= 1 / tau_phi).
        roll_rate_limit_radps: limit of the roll-rate command [rad/s].
        roll_rate_ff [rad aileron / (rad/s)]: feed-forward of the rate command.
        roll_rate_kp, roll_rate_ki [rad aileron / (rad/s) of rate error (s)].
        course_kp, course_ki [rad roll / rad course (s)].
        sideslip_kp, sideslip_ki [rad rudder / rad sideslip (s)].
        pitch_kp [rad elevator / rad pitch], pitch_kd [rad elevator / (rad/s) of q].
        altitude_kp, altitude_ki [rad pitch / m (s)].
        airspeed_kp, airspeed_ki [throttle / (m/s) (s)].
        pitch_limit_rad: limit on the altitude loop's pitch command (about trim) [rad].
    """

    roll_angle_gain: float
    roll_rate_limit_radps: float
    roll_rate_ff: float
    roll_rate_kp: float
    roll_rate_ki: float
    course_kp: float
    course_ki: float
    sideslip_kp: float
    sideslip_ki: float
    pitch_kp: float
    pitch_kd: float
    altitude_kp: float
    altitude_ki: float
    airspeed_kp: float
    airspeed_ki: float
    pitch_limit_rad: float = math.radians(15.0)

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(self.pitch_limit_rad > 0.0, "pitch_limit_rad must be positive")


@dataclass(frozen=True, slots=True)
class TrimCommands:
    """Trim values the inner loops act about (from the trim routine).

    Attributes:
        pitch_rad: trim pitch [rad]; elevator_rad: trim elevator [rad]; throttle: trim throttle 0..1;
        aileron_rad, rudder_rad: trim aileron and rudder [rad] (zero in symmetric level flight).
    """

    pitch_rad: float
    elevator_rad: float
    throttle: float
    aileron_rad: float = 0.0
    rudder_rad: float = 0.0


class ControlSurfaces(NamedTuple):
    """Actuator commands: aileron, elevator, rudder [rad, B&M signs], throttle 0..1.

    A NamedTuple rather than a frozen dataclass: it is built at every physics step (speed).
    """

    aileron_rad: float
    elevator_rad: float
    rudder_rad: float
    throttle: float


def course_gains(roll_time_constant_s: float, groundspeed_mps: float, g: float = 9.81) -> tuple[float, float]:
    """Course-loop PI gains (k_p, k_i) for a roll loop of time constant ``roll_time_constant_s``."""
    omega = 1.0 / (roll_time_constant_s * 4.0)
    zeta = 1.0
    return 2.0 * zeta * omega * groundspeed_mps / g, omega**2 * groundspeed_mps / g


def design_gains(
    params: AirframeParams,
    airspeed_mps: float,
    alpha_rad: float,
    trim_throttle: float,
    trim_elevator_rad: float,
    roll_time_constant_s: float = 0.5,
) -> AutopilotGains:
    """Design the loop gains from the airframe's transfer functions at a trim point (B&M ch. 5-6).

    Args:
        params: the airframe.
        airspeed_mps, alpha_rad, trim_throttle, trim_elevator_rad: the trim point.
        roll_time_constant_s: target time constant of the closed roll loop [s].
    """
    require(roll_time_constant_s > 0.0, "roll_time_constant_s must be positive")
    p = params
    va = airspeed_mps
    rho = p.air_density_kgpm3
    _, _, g3, g4, _, _, _, _ = p.inertia_gammas()
    c_p_p = g3 * p.c_ell_p + g4 * p.c_n_p
    c_p_da = g3 * p.c_ell_delta_a + g4 * p.c_n_delta_a
    qsb = 0.5 * rho * va**2 * p.wing_area_m2 * p.wing_span_m
    a_phi1 = -qsb * c_p_p * p.wing_span_m / (2.0 * va)
    a_phi2 = qsb * c_p_da
    rate_kp = 0.1

    chi_kp, chi_ki = course_gains(roll_time_constant_s, va, p.gravity_mps2)

    k = rho * va**2 * p.wing_chord_m * p.wing_area_m2 / (2.0 * p.jy_kgm2)
    a_th1 = -k * p.c_m_q * p.wing_chord_m / (2.0 * va)
    a_th2 = -k * p.c_m_alpha
    a_th3 = k * p.c_m_delta_e
    omega_th, zeta_th = 8.0, 0.8
    pitch_kp = (omega_th**2 - a_th2) / a_th3
    pitch_kd = (2.0 * zeta_th * omega_th - a_th1) / a_th3
    k_theta_dc = pitch_kp * a_th3 / (a_th2 + pitch_kp * a_th3)

    omega_h, zeta_h = 0.5, 0.9
    alt_kp = 2.0 * zeta_h * omega_h / (k_theta_dc * va)
    alt_ki = omega_h**2 / (k_theta_dc * va)

    # Speed loop: a_V1 from drag and propeller slope, a_V2 from the propeller (B&M 5.4, 2012 model).
    cd = p.c_d_p + (p.c_l_0 + p.c_l_alpha * alpha_rad) ** 2 / (math.pi * p.oswald_efficiency * p.aspect_ratio)
    a_v1 = rho * va * p.wing_area_m2 / p.mass_kg * (cd + p.c_d_delta_e * trim_elevator_rad) + (
        rho * p.prop_area_m2 * p.prop_coefficient * va / p.mass_kg
    )
    a_v2 = rho * p.prop_area_m2 * p.prop_coefficient * p.k_motor_mps**2 * max(trim_throttle, 0.05) / p.mass_kg
    omega_v, zeta_v = 0.8, 1.0
    speed_ki = omega_v**2 / a_v2
    speed_kp = max((2.0 * zeta_v * omega_v - a_v1) / a_v2, 0.0)
    return AutopilotGains(
        roll_angle_gain=1.0 / roll_time_constant_s,
        roll_rate_limit_radps=math.radians(60.0),
        roll_rate_ff=a_phi1 / a_phi2,
        roll_rate_kp=rate_kp,
        roll_rate_ki=0.5,
        course_kp=chi_kp,
        course_ki=chi_ki,
        sideslip_kp=1.0,
        sideslip_ki=0.5,
        pitch_kp=pitch_kp,
        pitch_kd=pitch_kd,
        altitude_kp=alt_kp,
        altitude_ki=alt_ki,
        airspeed_kp=speed_kp,
        airspeed_ki=speed_ki,
    )


class CourseLoop:
    """Course hold: roll command from course error (PI) plus feed-forward, limited to +-roll_limit.

    Course and command are from North, clockwise [rad]; the error is wrapped to [-pi, pi).
    """

    __slots__ = ("_pi", "roll_limit_rad")

    def __init__(self, kp: float, ki: float, roll_limit_rad: float) -> None:
        self.roll_limit_rad = roll_limit_rad
        self._pi = PIController(kp, ki, -roll_limit_rad, roll_limit_rad)

    def reset(self) -> None:
        """Clear the integrator (on entering course hold)."""
        self._pi.reset()

    def roll_command(
        self, course_cmd_rad: float, course_rad: float, feedforward_rad: float, dt_s: float
    ) -> float:
        """Roll command [rad, + = right] for one control period ``dt_s``."""
        return self._pi.update(wrap_pi(course_cmd_rad - course_rad), dt_s, feedforward_rad)


class SuccessiveLoopAutopilot:
    """The full successive-loop-closure autopilot for the 6-DOF airframe.

    Call :meth:`update` once per physics step with the current truth signals; it returns the
    actuator commands. Roll commands (forced or from the course loop) are limited to
    ``roll_limit_rad``.
    """

    __slots__ = (
        "_course",
        "_course_active",
        "_h",
        "_roll_i",
        "_sideslip",
        "_speed",
        "gains",
        "last_roll_cmd_rad",
        "params",
        "roll_limit_rad",
        "trim",
    )

    def __init__(
        self, gains: AutopilotGains, trim: TrimCommands, params: AirframeParams, roll_limit_rad: float
    ) -> None:
        self.gains = gains
        self.trim = trim
        self.params = params
        self.roll_limit_rad = roll_limit_rad
        self._course = CourseLoop(gains.course_kp, gains.course_ki, roll_limit_rad)
        self._course_active = False
        lim_a = params.aileron_limit_rad
        self._roll_i = PIController(gains.roll_rate_kp, gains.roll_rate_ki, -lim_a, lim_a)
        lim_r = params.rudder_limit_rad
        self._sideslip = PIController(gains.sideslip_kp, gains.sideslip_ki, -lim_r, lim_r)
        lim_t = gains.pitch_limit_rad
        self._h = PIController(gains.altitude_kp, gains.altitude_ki, -lim_t, lim_t)
        self._speed = PIController(gains.airspeed_kp, gains.airspeed_ki, -trim.throttle, 1.0 - trim.throttle)
        self.last_roll_cmd_rad = 0.0

    def reset(
        self,
        roll_integral: float = 0.0,
        altitude_integral: float = 0.0,
        speed_integral: float = 0.0,
        sideslip_integral: float = 0.0,
    ) -> None:
        """Set the integrators (e.g. to start in a trimmed turn)."""
        self._course.reset()
        self._roll_i.reset(roll_integral)
        self._sideslip.reset(sideslip_integral)
        self._h.reset(altitude_integral)
        self._speed.reset(speed_integral)

    def update(
        self,
        targets: LoopTargets,
        dt_s: float,
        course_rad: float,
        roll_rad: float,
        pitch_rad: float,
        roll_rate_radps: float,
        q_radps: float,
        altitude_m: float,
        airspeed_mps: float,
        beta_rad: float,
    ) -> ControlSurfaces:
        """Actuator commands for one step of ``dt_s`` [s] (angles rad, NED/aerospace conventions).

        ``roll_rate_radps`` is the Euler roll rate phi' (not the body rate p: they differ in a
        steady turn by tan(theta) (q sin(phi) + r cos(phi)), and the rate loop must settle at phi' = 0).
        """
        lim = self.roll_limit_rad
        g = self.gains
        if targets.roll_rad is not None:
            self._course_active = False
            phi_c = saturate(targets.roll_rad, -lim, lim)
        else:
            if not self._course_active:
                self._course.reset()
                self._course_active = True
            chi_c = targets.course_rad if targets.course_rad is not None else course_rad
            phi_c = self._course.roll_command(chi_c, course_rad, targets.roll_feedforward_rad, dt_s)
        self.last_roll_cmd_rad = phi_c
        # Roll: rate command from the roll error, then feed-forward + PI on the rate error.
        lim_p = g.roll_rate_limit_radps
        p_c = saturate(g.roll_angle_gain * (phi_c - roll_rad), -lim_p, lim_p)
        aileron = self._roll_i.update(
            p_c - roll_rate_radps, dt_s, self.trim.aileron_rad + g.roll_rate_ff * p_c
        )
        rudder = self._sideslip.update(-beta_rad, dt_s, self.trim.rudder_rad)

        if targets.pitch_rad is not None:
            theta_c = targets.pitch_rad
        else:
            theta_c = self.trim.pitch_rad + self._h.update(targets.altitude_m - altitude_m, dt_s)
        lim_e = self.params.elevator_limit_rad
        elevator = saturate(
            self.trim.elevator_rad + g.pitch_kp * (theta_c - pitch_rad) - g.pitch_kd * q_radps, -lim_e, lim_e
        )
        if targets.throttle is not None:
            throttle = saturate(targets.throttle, 0.0, 1.0)
        else:
            throttle = self.trim.throttle + self._speed.update(targets.airspeed_mps - airspeed_mps, dt_s)
        return ControlSurfaces(aileron, elevator, rudder, throttle)
