"""Discrete-time models of the tracking problem (paper eq. 1-4 and 8), one implementation for numpy
arrays and CasADi SX symbols.

Every function here takes "vector-like" arguments that are indexed element by element (``x[i]``)
and builds its result with :func:`vector`, so the same code evaluates on

* 1-D numpy arrays (or lists of floats): the result is a 1-D ``float64`` numpy array;
* CasADi ``SX`` (or ``MX``) column vectors: the result is a CasADi column vector.

Frames and units are the planner's (see :mod:`planner.types`): East-North positions [m], heading psi
[rad] from East counter-clockwise, roll phi [rad] positive for a left turn, so psi' = (g / s) phi.

Equations:

* UAV j, eq. (2) (small-angle heading rate):
  ``xi' = F(xi, u) = (s cos psi + w_1, s sin psi + w_2, (g/s) phi, -alpha (phi - u))``.
* Position update, the second-order Lie series of eq. (2)-(3):
  ``p+ = p + Ts F_p + Ts^2/2 (dF/dxi F)_p`` with ``(dF/dxi F)_p = (-g phi sin psi, g phi cos psi)``.
  The paper's printed eq. (3) has the signs of its first three rows flipped (d/dt (s cos psi) =
  -s sin psi psi' = -g phi sin psi); the correct signs are used here and checked against RK4.
* Orientation update, exact zero-order hold: ``(psi, phi)+ = Phi (psi, phi) + Gamma u`` with
  ``Phi = expm(A_o Ts)``, ``Gamma = int_0^Ts expm(A_o tau) b_o dtau`` (closed forms below).
* Target, eq. (4): ``eta+ = A eta + B d``, double integrator with ZOH on the acceleration d.
* Acceleration set D: ``||v + d Ts|| <= v_bar``, ``|d|_inf <= d_bar``; wind set W, eq. (1):
  ``||w|| <= 0.5 min_j s_j``.
* Measurement map, eq. (8): ``y = C x`` with ``C = [I_{4N+2} 0_{(4N+2) x 2}]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from planner.params import TrackingParams

__all__ = [
    "accel_set_constraints",
    "is_symbolic",
    "measurement_matrix",
    "orientation_zoh",
    "output_map",
    "project_to_accel_set",
    "simulate",
    "stacked_step",
    "target_matrices",
    "target_step",
    "uav_continuous_dynamics",
    "uav_step",
    "vector",
    "wind_constraint",
]

FloatArray = NDArray[np.float64]
#: A vector-like value: numpy array, sequence of floats or a CasADi column vector.
Vec = Any

_SYMBOLIC = (ca.SX, ca.MX)


def is_symbolic(*values: object) -> bool:
    """True if any of ``values`` is a CasADi SX or MX expression."""
    return any(isinstance(v, _SYMBOLIC) for v in values)


def vector(items: Sequence[object]) -> Vec:
    """Stack scalars into a column: a CasADi vector if any item is symbolic, else a float64 array."""
    if is_symbolic(*items):
        return ca.vertcat(*items)  # type: ignore[call-overload]
    return np.array([float(v) for v in items], dtype=np.float64)  # type: ignore[arg-type]


def _cos(v: Any) -> Any:
    return ca.cos(v) if is_symbolic(v) else math.cos(float(v))


def _sin(v: Any) -> Any:
    return ca.sin(v) if is_symbolic(v) else math.sin(float(v))


# --------------------------------------------------------------------------------------------- UAV


def uav_continuous_dynamics(
    xi: Vec, u: Any, wind: Vec, speed_mps: float, roll_bandwidth_per_s: float, gravity_mps2: float
) -> Vec:
    """F(xi, u) of eq. (2): the time derivative of xi = (east, north, psi, phi) of one aircraft.

    Args:
        xi: (4,) state (east_m, north_m, psi_rad, phi_rad).
        u: roll setpoint [rad].
        wind: (2,) wind East-North [m/s].
    """
    psi, phi = xi[2], xi[3]
    return vector(
        [
            speed_mps * _cos(psi) + wind[0],
            speed_mps * _sin(psi) + wind[1],
            (gravity_mps2 / speed_mps) * phi,
            -roll_bandwidth_per_s * (phi - u),
        ]
    )


def orientation_zoh(
    speed_mps: float, roll_bandwidth_per_s: float, gravity_mps2: float, sample_period_s: float
) -> tuple[FloatArray, FloatArray]:
    """Phi = expm(A_o Ts) and Gamma = int_0^Ts expm(A_o tau) b_o dtau of the heading/roll loop (sec. 0.2.1).

    With a = g/s and b = alpha_phi, A_o = [[0, a], [0, -b]], b_o = (0, b):
    Phi = [[1, a (1 - e^{-b Ts}) / b], [0, e^{-b Ts}]], Gamma = (a (Ts - (1 - e^{-b Ts}) / b), 1 - e^{-b Ts}).

    Returns:
        (Phi (2, 2), Gamma (2,)) as numpy arrays.
    """
    a = gravity_mps2 / speed_mps
    b = roll_bandwidth_per_s
    t = sample_period_s
    e = math.exp(-b * t)
    one_minus = -math.expm1(-b * t)  # 1 - e^{-bT}, accurate for small b T
    phi_m = np.array([[1.0, a * one_minus / b], [0.0, e]])
    gamma = np.array([a * (t - one_minus / b), one_minus])
    return phi_m, gamma


def uav_step(
    xi: Vec,
    u: Any,
    wind: Vec,
    speed_mps: float,
    roll_bandwidth_per_s: float,
    gravity_mps2: float,
    sample_period_s: float,
) -> Vec:
    """f_a(xi, u) of sec. 0.2.1: one sample period of eq. (2) with the roll setpoint u held.

    Position: second-order Lie series (eq. 3, signs corrected); heading and roll: exact Phi/Gamma.
    """
    east, north, psi, phi = xi[0], xi[1], xi[2], xi[3]
    t = sample_period_s
    g = gravity_mps2
    c, s = _cos(psi), _sin(psi)
    phi_m, gamma = orientation_zoh(speed_mps, roll_bandwidth_per_s, gravity_mps2, sample_period_s)
    half_t2 = 0.5 * t * t
    return vector(
        [
            east + t * (speed_mps * c + wind[0]) + half_t2 * (-g * phi * s),
            north + t * (speed_mps * s + wind[1]) + half_t2 * (g * phi * c),
            phi_m[0, 0] * psi + phi_m[0, 1] * phi + gamma[0] * u,
            phi_m[1, 1] * phi + gamma[1] * u,
        ]
    )


# ------------------------------------------------------------------------------------------ target


def target_matrices(sample_period_s: float) -> tuple[FloatArray, FloatArray]:
    """A (4, 4) and B (4, 2) of eq. (4)."""
    t = sample_period_s
    i2 = np.eye(2)
    a = np.block([[i2, t * i2], [np.zeros((2, 2)), i2]])
    b = np.vstack([0.5 * t * t * i2, t * i2])
    return a, b


def target_step(eta: Vec, d: Vec, sample_period_s: float) -> Vec:
    """f_g(eta, d) = A eta + B d of eq. (4); eta = (east, north, v_east, v_north), d acceleration [m/s^2]."""
    t = sample_period_s
    h = 0.5 * t * t
    return vector(
        [
            eta[0] + t * eta[2] + h * d[0],
            eta[1] + t * eta[3] + h * d[1],
            eta[2] + t * d[0],
            eta[3] + t * d[1],
        ]
    )


def accel_set_constraints(velocity: Vec, d: Vec, params: TrackingParams) -> Vec:
    """The set D of sec. 0.2.2 as five scaled inequalities c(v, d) >= 0 (d in D iff all hold).

    Order: (d_bar - d_1, d_bar + d_1, d_bar - d_2, d_bar + d_2) / d_bar, then
    (v_bar^2 - ||v + d Ts||^2) / v_bar^2. Scaled so each is 1 at the centre of its range.
    """
    dbar = params.max_target_accel_mps2
    vbar = params.max_target_speed_mps
    t = params.sample_period_s
    n1 = velocity[0] + t * d[0]
    n2 = velocity[1] + t * d[1]
    return vector(
        [
            (dbar - d[0]) / dbar,
            (dbar + d[0]) / dbar,
            (dbar - d[1]) / dbar,
            (dbar + d[1]) / dbar,
            (vbar * vbar - n1 * n1 - n2 * n2) / (vbar * vbar),
        ]
    )


def wind_constraint(wind: Vec, params: TrackingParams) -> Vec:
    """The set W of eq. (1) as one scaled inequality (w_max^2 - ||w||^2) / w_max^2 >= 0."""
    wmax = params.max_wind_mps
    return vector([(wmax * wmax - wind[0] * wind[0] - wind[1] * wind[1]) / (wmax * wmax)])


def project_to_accel_set(
    velocity: FloatArray, d: FloatArray, params: TrackingParams, shrink: float = 0.0
) -> FloatArray:
    """A point of D near ``d`` (numpy only), strictly inside by the relative margin ``shrink`` in [0, 1).

    Clips to the box, then pulls v + d Ts radially inside the speed disc. Used to make warm starts and
    random starts strictly feasible for the interior-point solver.
    """
    dbar = params.max_target_accel_mps2 * (1.0 - shrink)
    vbar = params.max_target_speed_mps * (1.0 - shrink)
    t = params.sample_period_s
    v = np.asarray(velocity, dtype=np.float64)
    dd = np.clip(np.asarray(d, dtype=np.float64), -dbar, dbar)
    nv = v + t * dd
    speed = float(np.hypot(nv[0], nv[1]))
    if speed > vbar:
        # shrink along the segment from the box-feasible d towards the d that stops the speed growing
        target = nv * (vbar / speed)
        dd = np.clip((target - v) / t, -dbar, dbar)
    return dd


# ------------------------------------------------------------------------------------------ stacked


def stacked_step(x: Vec, u: Vec, d: Vec, wind: Vec, params: TrackingParams) -> Vec:
    """x+ = f(x, u, d) of sec. 0.2.2 for N aircraft: x = (xi_1, ..., xi_N, eta) of length 4N + 4."""
    n = params.n_aircraft
    items: list[object] = []
    for j in range(n):
        xi = [x[4 * j + i] for i in range(4)]
        nxt = uav_step(
            xi,
            u[j],
            wind,
            params.airspeeds_mps[j],
            params.roll_bandwidth_per_s[j],
            params.gravity_mps2,
            params.sample_period_s,
        )
        items.extend(nxt[i] for i in range(4))
    eta = [x[4 * n + i] for i in range(4)]
    nxt_eta = target_step(eta, d, params.sample_period_s)
    items.extend(nxt_eta[i] for i in range(4))
    return vector(items)


def simulate(
    x0: Vec, u_seq: Sequence[Vec], d_seq: Sequence[Vec], wind: Vec, params: TrackingParams
) -> list[Vec]:
    """States x_0, ..., x_M under inputs u_0..u_{M-1} and target accelerations d_0..d_{M-1} (M + 1 states)."""
    if len(u_seq) != len(d_seq):
        raise ValueError("u_seq and d_seq must have the same length")
    states = [x0]
    x = x0
    for u, d in zip(u_seq, d_seq, strict=True):
        x = stacked_step(x, u, d, wind, params)
        states.append(x)
    return states


# ------------------------------------------------------------------------------------------ output


def measurement_matrix(n_aircraft: int) -> FloatArray:
    """C = [I_{4N+2} 0] of eq. (8): aircraft states and target position are measured, not its velocity."""
    m = 4 * n_aircraft + 2
    return np.hstack([np.eye(m), np.zeros((m, 2))])


def output_map(x: Vec, n_aircraft: int) -> Vec:
    """C x of eq. (8) (no matrix product, so it stays cheap on symbols)."""
    return vector([x[i] for i in range(4 * n_aircraft + 2)])
