"""6-DOF rigid-body airframe: B&M ch. 3 kinematics/dynamics with ch. 4 forces and moments, RK4.

State (13 floats): position NED [m]; body-frame velocity RELATIVE TO THE AIR MASS (u_r, v_r, w_r)
[m/s]; attitude quaternion (e0 scalar, e1, e2, e3) body->NED; body rates (p, q, r) [rad/s].

Carrying the air-relative velocity is exact for a wind that is constant over a step: B&M eq. 3.15
for the inertial velocity v_g^b, minus d/dt(R^T w) = -omega x (R^T w) for a constant inertial wind w,
gives the same equation for v_r^b = v_g^b - R^T w:  v_r' = -omega x v_r + f/m, and position
p' = R v_r + w. When the wind changes between steps (a gust), the inertial velocity is continuous, so
v_r jumps by -R^T (w_new - w_old) (:meth:`SixDofAirframe.set_wind`). This saves rotating the wind in
every derivative evaluation.

Forces and moments (B&M 2012 eqs. 4.6-4.19, the model rosplane uses for these coefficients):
alpha = atan2(w_r, u_r), beta = asin(v_r / Va); lift with the sigmoid blend to a flat plate past
stall (eq. 4.9-4.10), quadratic drag polar (eq. 4.11), side force, rolling/pitching/yawing moments
linear in beta, non-dimensional rates and surfaces, propeller thrust
0.5 rho S_prop C_prop ((k_motor delta_t)^2 - Va^2) (eq. 4.18) along body x, gravity. Rotational
dynamics with the Gamma constants of eq. 3.13. The quaternion is renormalised after each step.
Coefficients: :mod:`autopilot_sim.airframe.params` (each cited).

Also here: :func:`trim`, the equilibrium of a level wings-level flight or coordinated level turn
(B&M ch. 5.3), by Newton's method on the six body accelerations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from autopilot_sim.airframe.params import AirframeParams
from autopilot_sim.errors import TrimError

__all__ = ["SixDofAirframe", "TrimPoint", "euler_from_quaternion", "quaternion_from_euler", "trim"]


def quaternion_from_euler(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """(e0, e1, e2, e3) = (w, x, y, z) of the 3-2-1 Euler angles [rad] (B&M eq. B.5).

    Body->NED, the MAVLink/aerospace convention, so this is also SET_ATTITUDE_TARGET's ``q``.
    """
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )


def euler_from_quaternion(e0: float, e1: float, e2: float, e3: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a unit quaternion (B&M eq. B.1)."""
    roll = math.atan2(2.0 * (e0 * e1 + e2 * e3), e0 * e0 + e3 * e3 - e1 * e1 - e2 * e2)
    s = 2.0 * (e0 * e2 - e1 * e3)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = math.atan2(2.0 * (e0 * e3 + e1 * e2), e0 * e0 + e1 * e1 - e2 * e2 - e3 * e3)
    return roll, pitch, yaw


_Deriv = tuple[float, float, float, float, float, float, float, float, float, float, float, float, float]
_DerivFn = Callable[
    [
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
        float,
    ],
    _Deriv,
]


def _make_derivatives(params: AirframeParams) -> _DerivFn:
    """Build the state-derivative function with every constant bound in its closure (speed)."""
    pr = params
    m = pr.mass_kg
    g = pr.gravity_mps2
    half_rho_s = 0.5 * pr.air_density_kgpm3 * pr.wing_area_m2
    b, c = pr.wing_span_m, pr.wing_chord_m
    k_prop = 0.5 * pr.air_density_kgpm3 * pr.prop_area_m2 * pr.prop_coefficient
    k_motor = pr.k_motor_mps
    k_ind = 1.0 / (math.pi * pr.oswald_efficiency * pr.aspect_ratio)
    g1, g2, g3, g4, g5, g6, g7, g8 = pr.inertia_gammas()
    inv_jy = 1.0 / pr.jy_kgm2
    inv_m = 1.0 / m
    a0, mm = pr.stall_alpha_rad, pr.stall_blend_rate
    cl0, cla, clq, clde = pr.c_l_0, pr.c_l_alpha, pr.c_l_q * c, pr.c_l_delta_e
    cdp, cdq, cdde = pr.c_d_p, pr.c_d_q * c, pr.c_d_delta_e
    cyb, cyp, cyr, cyda, cydr = pr.c_y_beta, pr.c_y_p * b, pr.c_y_r * b, pr.c_y_delta_a, pr.c_y_delta_r
    clb, clp, clr = pr.c_ell_beta * b, pr.c_ell_p * b * b, pr.c_ell_r * b * b
    clda, cldr = pr.c_ell_delta_a * b, pr.c_ell_delta_r * b
    cm0, cma, cmq, cmde = pr.c_m_0 * c, pr.c_m_alpha * c, pr.c_m_q * c * c, pr.c_m_delta_e * c
    cnb, cnp, cnr = pr.c_n_beta * b, pr.c_n_p * b * b, pr.c_n_r * b * b
    cnda, cndr = pr.c_n_delta_a * b, pr.c_n_delta_r * b
    sqrt, atan2, asin, exp = math.sqrt, math.atan2, math.asin, math.exp

    def f(
        u: float,
        v: float,
        w: float,
        e0: float,
        e1: float,
        e2: float,
        e3: float,
        p: float,
        q: float,
        r: float,
        da: float,
        de: float,
        dr: float,
        dt: float,
        wn: float,
        we: float,
        wd: float,
    ) -> _Deriv:
        e00, e11, e22, e33 = e0 * e0, e1 * e1, e2 * e2, e3 * e3
        e1e2, e3e0, e1e3, e2e0, e2e3, e1e0 = e1 * e2, e3 * e0, e1 * e3, e2 * e0, e2 * e3, e1 * e0
        r31 = 2.0 * (e1e3 - e2e0)
        r32 = 2.0 * (e2e3 + e1e0)
        r33 = e00 - e11 - e22 + e33
        uw2 = u * u + w * w
        va2 = uw2 + v * v
        va = sqrt(va2)
        uw = sqrt(uw2)
        ca, sa = u / uw, w / uw
        alpha = atan2(w, u)
        beta = asin(v / va)
        h2 = 0.5 / va
        ph, qh, rh = p * h2, q * h2, r * h2
        qbs = half_rho_s * va2
        em = exp(-mm * (alpha - a0))
        ep = exp(mm * (alpha + a0))
        sigma = (1.0 + em + ep) / ((1.0 + em) * (1.0 + ep))
        cl_lin = cl0 + cla * alpha
        flat = (2.0 if alpha >= 0.0 else -2.0) * sa * sa * ca
        lift = (1.0 - sigma) * cl_lin + sigma * flat + clq * qh + clde * de
        drag = cdp + cl_lin * cl_lin * k_ind + cdq * qh + cdde * de
        kd = k_motor * dt
        fx = qbs * (lift * sa - drag * ca) + k_prop * (kd * kd - va2)
        fz = -qbs * (drag * sa + lift * ca)
        fy = qbs * (cyb * beta + cyp * ph + cyr * rh + cyda * da + cydr * dr)
        ell = qbs * (clb * beta + clp * ph + clr * rh + clda * da + cldr * dr)
        mom = qbs * (cm0 + cma * alpha + cmq * qh + cmde * de)
        n = qbs * (cnb * beta + cnp * ph + cnr * rh + cnda * da + cndr * dr)
        return (
            (e00 + e11 - e22 - e33) * u + 2.0 * ((e1e2 - e3e0) * v + (e1e3 + e2e0) * w) + wn,
            2.0 * (e1e2 + e3e0) * u + (e00 - e11 + e22 - e33) * v + 2.0 * (e2e3 - e1e0) * w + we,
            r31 * u + r32 * v + r33 * w + wd,
            r * v - q * w + fx * inv_m + g * r31,
            p * w - r * u + fy * inv_m + g * r32,
            q * u - p * v + fz * inv_m + g * r33,
            0.5 * (-p * e1 - q * e2 - r * e3),
            0.5 * (p * e0 + r * e2 - q * e3),
            0.5 * (q * e0 - r * e1 + p * e3),
            0.5 * (r * e0 + q * e1 - p * e2),
            g1 * p * q - g2 * q * r + g3 * ell + g4 * n,
            g5 * p * r - g6 * (p * p - r * r) + mom * inv_jy,
            g7 * p * q - g1 * q * r + g4 * ell + g8 * n,
        )

    return f


class SixDofAirframe:
    """The rigid body; ``x`` is the 13-float state list (see module docstring).

    ``step(h, aileron, elevator, rudder, throttle)`` integrates one RK4 step of ``h`` seconds with
    the controls held and the current wind (:meth:`set_wind`).
    """

    __slots__ = (
        "_f",
        "params",
        "wind_d",
        "wind_e",
        "wind_n",
        "x",
    )

    def __init__(self, params: AirframeParams, x: list[float]) -> None:
        if len(x) != 13:
            raise ValueError("state must have 13 elements")
        self.params = params
        self.x = list(x)
        self.wind_n = self.wind_e = self.wind_d = 0.0
        self._f = _make_derivatives(params)

    # -- wind -------------------------------------------------------------------------------
    def set_wind(self, wn: float, we: float, wd: float) -> None:
        """Change the air mass's velocity [m/s, NED]; the inertial velocity stays continuous."""
        dn, de, dd = wn - self.wind_n, we - self.wind_e, wd - self.wind_d
        if dn != 0.0 or de != 0.0 or dd != 0.0:
            x = self.x
            r = self.rotation()
            x[3] -= r[0][0] * dn + r[1][0] * de + r[2][0] * dd
            x[4] -= r[0][1] * dn + r[1][1] * de + r[2][1] * dd
            x[5] -= r[0][2] * dn + r[1][2] * de + r[2][2] * dd
        self.wind_n, self.wind_e, self.wind_d = wn, we, wd

    def adopt_wind(self, wn: float, we: float, wd: float) -> None:
        """Set the wind keeping the air-relative velocity (the aircraft is trimmed in that air)."""
        self.wind_n, self.wind_e, self.wind_d = wn, we, wd

    # -- kinematics helpers -------------------------------------------------------------------
    def rotation(
        self,
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
        """Body->NED rotation matrix (rows) of the current quaternion (B&M eq. B.?)."""
        e0, e1, e2, e3 = self.x[6:10]
        return (
            (e0 * e0 + e1 * e1 - e2 * e2 - e3 * e3, 2.0 * (e1 * e2 - e3 * e0), 2.0 * (e1 * e3 + e2 * e0)),
            (2.0 * (e1 * e2 + e3 * e0), e0 * e0 - e1 * e1 + e2 * e2 - e3 * e3, 2.0 * (e2 * e3 - e1 * e0)),
            (2.0 * (e1 * e3 - e2 * e0), 2.0 * (e2 * e3 + e1 * e0), e0 * e0 - e1 * e1 - e2 * e2 + e3 * e3),
        )

    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) [rad]."""
        x = self.x
        return euler_from_quaternion(x[6], x[7], x[8], x[9])

    def ground_velocity(self) -> tuple[float, float, float]:
        """Inertial velocity NED [m/s] = R v_r + wind."""
        x = self.x
        r = self.rotation()
        u, v, w = x[3], x[4], x[5]
        return (
            r[0][0] * u + r[0][1] * v + r[0][2] * w + self.wind_n,
            r[1][0] * u + r[1][1] * v + r[1][2] * w + self.wind_e,
            r[2][0] * u + r[2][1] * v + r[2][2] * w + self.wind_d,
        )

    # -- dynamics -----------------------------------------------------------------------------
    def derivatives(
        self, x: list[float], da: float, de: float, dr: float, dt: float
    ) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float, float]:
        """Time derivative of the state ``x`` for held controls (aileron, elevator, rudder, throttle)."""
        _, _, _, u, v, w, e0, e1, e2, e3, p, q, r = x
        wn, we, wd = self.wind_n, self.wind_e, self.wind_d
        return self._f(u, v, w, e0, e1, e2, e3, p, q, r, da, de, dr, dt, wn, we, wd)

    def step(self, h: float, da: float, de: float, dr: float, dt: float) -> None:
        """One RK4 step of ``h`` [s] with the controls held; renormalises the quaternion.

        Written out element by element: in CPython this is markedly faster than list arithmetic.
        """
        f = self._f
        wn, we, wd = self.wind_n, self.wind_e, self.wind_d
        pn, pe, pd, u, v, w, e0, e1, e2, e3, p, q, r = self.x
        hh = 0.5 * h
        a = f(u, v, w, e0, e1, e2, e3, p, q, r, da, de, dr, dt, wn, we, wd)
        b = f(
            u + hh * a[3], v + hh * a[4], w + hh * a[5], e0 + hh * a[6], e1 + hh * a[7], e2 + hh * a[8],
            e3 + hh * a[9], p + hh * a[10], q + hh * a[11], r + hh * a[12], da, de, dr, dt, wn, we, wd,
        )  # fmt: skip
        c = f(
            u + hh * b[3], v + hh * b[4], w + hh * b[5], e0 + hh * b[6], e1 + hh * b[7], e2 + hh * b[8],
            e3 + hh * b[9], p + hh * b[10], q + hh * b[11], r + hh * b[12], da, de, dr, dt, wn, we, wd,
        )  # fmt: skip
        d = f(
            u + h * c[3], v + h * c[4], w + h * c[5], e0 + h * c[6], e1 + h * c[7], e2 + h * c[8],
            e3 + h * c[9], p + h * c[10], q + h * c[11], r + h * c[12], da, de, dr, dt, wn, we, wd,
        )  # fmt: skip
        s = h / 6.0
        e0 += s * (a[6] + 2.0 * (b[6] + c[6]) + d[6])
        e1 += s * (a[7] + 2.0 * (b[7] + c[7]) + d[7])
        e2 += s * (a[8] + 2.0 * (b[8] + c[8]) + d[8])
        e3 += s * (a[9] + 2.0 * (b[9] + c[9]) + d[9])
        nq = 1.0 / math.sqrt(e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3)
        self.x = [
            pn + s * (a[0] + 2.0 * (b[0] + c[0]) + d[0]),
            pe + s * (a[1] + 2.0 * (b[1] + c[1]) + d[1]),
            pd + s * (a[2] + 2.0 * (b[2] + c[2]) + d[2]),
            u + s * (a[3] + 2.0 * (b[3] + c[3]) + d[3]),
            v + s * (a[4] + 2.0 * (b[4] + c[4]) + d[4]),
            w + s * (a[5] + 2.0 * (b[5] + c[5]) + d[5]),
            e0 * nq,
            e1 * nq,
            e2 * nq,
            e3 * nq,
            p + s * (a[10] + 2.0 * (b[10] + c[10]) + d[10]),
            q + s * (a[11] + 2.0 * (b[11] + c[11]) + d[11]),
            r + s * (a[12] + 2.0 * (b[12] + c[12]) + d[12]),
        ]

    def air_data(self) -> tuple[float, float, float]:
        """(airspeed [m/s], alpha [rad], beta [rad]) of the current state."""
        u, v, w = self.x[3], self.x[4], self.x[5]
        va = math.sqrt(u * u + v * v + w * w)
        return va, math.atan2(w, u), math.asin(v / va)


@dataclass(frozen=True, slots=True)
class TrimPoint:
    """An equilibrium of the 6-DOF airframe (level flight or coordinated level turn).

    Attributes:
        airspeed_mps: Va [m/s]. turn_rate_radps: yaw rate (+ = right/clockwise) [rad/s].
        alpha_rad, beta_rad, roll_rad, pitch_rad: attitude of the trim [rad].
        elevator_rad, aileron_rad, rudder_rad: surfaces [rad]; throttle: 0..1.
        p_radps, q_radps, r_radps: body rates [rad/s].
        residual: max |body acceleration| left by the solver [m/s^2 or rad/s^2].
    """

    airspeed_mps: float
    turn_rate_radps: float
    alpha_rad: float
    beta_rad: float
    roll_rad: float
    pitch_rad: float
    elevator_rad: float
    aileron_rad: float
    rudder_rad: float
    throttle: float
    p_radps: float
    q_radps: float
    r_radps: float
    residual: float

    def state(self, north_m: float, east_m: float, altitude_m: float, yaw_rad: float) -> list[float]:
        """The 13-float airframe state of this trim at a position and heading."""
        va, a, b = self.airspeed_mps, self.alpha_rad, self.beta_rad
        q = quaternion_from_euler(self.roll_rad, self.pitch_rad, yaw_rad)
        return [
            north_m,
            east_m,
            -altitude_m,
            va * math.cos(a) * math.cos(b),
            va * math.sin(b),
            va * math.sin(a) * math.cos(b),
            *q,
            self.p_radps,
            self.q_radps,
            self.r_radps,
        ]


def _trim_state(
    va: float, psidot: float, alpha: float, phi: float
) -> tuple[list[float], float, tuple[float, ...]]:
    theta = math.atan(math.cos(phi) * math.tan(alpha))  # level flight with beta = 0
    p = -psidot * math.sin(theta)
    q = psidot * math.sin(phi) * math.cos(theta)
    r = psidot * math.cos(phi) * math.cos(theta)
    x = [
        0.0,
        0.0,
        0.0,
        va * math.cos(alpha),
        0.0,
        va * math.sin(alpha),
        *quaternion_from_euler(phi, theta, 0.0),
        p,
        q,
        r,
    ]
    return x, theta, (p, q, r)


def trim(
    params: AirframeParams, airspeed_mps: float, turn_radius_m: float = math.inf, clockwise: bool = True
) -> TrimPoint:
    """Trim the airframe for level flight at ``airspeed_mps``, straight or in a coordinated turn.

    Unknowns: alpha, roll, elevator, throttle, aileron, rudder (sideslip held at zero, pitch from
    the level-flight condition tan(theta) = cos(phi) tan(alpha)); equations: the six body
    accelerations (u', v', w', p', q', r') = 0 in still air (B&M 5.3). Newton's method with a
    finite-difference Jacobian.

    Raises:
        TrimError: no equilibrium within the iteration budget or outside the controls' range.
    """
    va = airspeed_mps
    psidot = 0.0 if math.isinf(turn_radius_m) else (1.0 if clockwise else -1.0) * va / turn_radius_m
    af = SixDofAirframe(params, [0.0] * 6 + [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    def residual(z: np.ndarray) -> np.ndarray:
        alpha, phi, de, dt, da, dr = (float(v) for v in z)
        x, _, _ = _trim_state(va, psidot, alpha, phi)
        d = af.derivatives(x, da, de, dr, dt)
        return np.array(d[3:6] + d[10:13])

    z = np.array([0.05, math.atan(va * psidot / params.gravity_mps2), 0.0, 0.5, 0.0, 0.0])
    res = residual(z)
    for _ in range(50):
        if float(np.max(np.abs(res))) < 1e-10:
            break
        jac = np.empty((6, 6))
        for j in range(6):
            dz = np.zeros(6)
            dz[j] = 1e-7
            jac[:, j] = (residual(z + dz) - res) / 1e-7
        step = np.linalg.solve(jac, -res)
        z = z + step
        res = residual(z)
    err = float(np.max(np.abs(res)))
    if not err < 1e-6:
        raise TrimError(f"trim did not converge (residual {err:.3g}) at Va={va} m/s, R={turn_radius_m} m")
    alpha, phi, de, dt, da, dr = (float(v) for v in z)
    if not (0.0 <= dt <= 1.0) or abs(alpha) >= params.stall_alpha_rad:
        raise TrimError(f"trim outside the envelope (throttle {dt:.3f}, alpha {math.degrees(alpha):.1f} deg)")
    _, theta, (p, q, r) = _trim_state(va, psidot, alpha, phi)
    return TrimPoint(va, psidot, alpha, 0.0, phi, theta, de, da, dr, dt, p, q, r, err)
