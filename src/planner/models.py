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

Runtime coefficients: :class:`ProblemCoefficients` holds every per-flight number that the dynamics,
the sets D, W, U and the cost of eq. (10) use (airspeeds, altitudes, the Phi/Gamma entries of each
aircraft's roll loop, weights, bounds), as floats or as CasADi symbols
(:func:`symbolic_coefficients`). The functions below take it wherever they take TrackingParams, so
the compiled MPC/MHE problem has these numbers as runtime parameters instead of constants (one build
per shape N, L, K; see planner.mpcmhe). :func:`problem_coefficients` computes them from
TrackingParams by the same code that the TrackingParams path runs, so both give the same values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from planner.params import TrackingParams

__all__ = [
    "ProblemCoefficients",
    "accel_set_constraints",
    "is_symbolic",
    "measurement_matrix",
    "orientation_zoh",
    "output_map",
    "problem_coefficients",
    "project_to_accel_set",
    "simulate",
    "stacked_step",
    "symbolic_coefficients",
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
    phi_m, gamma = orientation_zoh(speed_mps, roll_bandwidth_per_s, gravity_mps2, sample_period_s)
    return _uav_step(xi, u, wind, speed_mps, gravity_mps2, sample_period_s,
                     (phi_m[0, 1], phi_m[1, 1], gamma[0], gamma[1]))


def _uav_step(xi: Vec, u: Any, wind: Vec, speed_mps: Any, gravity_mps2: Any, sample_period_s: Any,
              zoh: tuple[Any, Any, Any, Any]) -> Vec:
    """:func:`uav_step` with the roll loop's (Phi_01, Phi_11, Gamma_0, Gamma_1) given (Phi_00 = 1,
    Phi_10 = 0); numbers or symbols."""
    east, north, psi, phi = xi[0], xi[1], xi[2], xi[3]
    t = sample_period_s
    g = gravity_mps2
    c, s = _cos(psi), _sin(psi)
    phi01, phi11, gamma0, gamma1 = zoh
    half_t2 = 0.5 * t * t
    return vector(
        [
            east + t * (speed_mps * c + wind[0]) + half_t2 * (-g * phi * s),
            north + t * (speed_mps * s + wind[1]) + half_t2 * (g * phi * c),
            psi + phi01 * phi + gamma0 * u,
            phi11 * phi + gamma1 * u,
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


def accel_set_constraints(velocity: Vec, d: Vec, params: TrackingParams | ProblemCoefficients) -> Vec:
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


def wind_constraint(wind: Vec, params: TrackingParams | ProblemCoefficients) -> Vec:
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


def stacked_step(x: Vec, u: Vec, d: Vec, wind: Vec, params: TrackingParams | ProblemCoefficients) -> Vec:
    """x+ = f(x, u, d) of sec. 0.2.2 for N aircraft: x = (xi_1, ..., xi_N, eta) of length 4N + 4."""
    n = params.n_aircraft
    items: list[object] = []
    for j in range(n):
        xi = [x[4 * j + i] for i in range(4)]
        if isinstance(params, ProblemCoefficients):
            nxt = _uav_step(xi, u[j], wind, params.airspeeds_mps[j], params.gravity_mps2,
                            params.sample_period_s, params.roll_loops[j])
        else:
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
    x0: Vec,
    u_seq: Sequence[Vec],
    d_seq: Sequence[Vec],
    wind: Vec,
    params: TrackingParams | ProblemCoefficients,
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


# ------------------------------------------------------------------------------------ coefficients


@dataclass(frozen=True, slots=True)
class ProblemCoefficients:
    """The per-flight numbers of the tracking problem (eq. 2-11) for N aircraft and horizons L, K:
    floats (:func:`problem_coefficients`) or CasADi SX symbols (:func:`symbolic_coefficients`).

    Attribute names are TrackingParams' where the meaning is the same, so the models and the cost
    take either. The shape (``n_aircraft``, ``past_horizon``, ``future_horizon``) is structural;
    everything else is a value (:attr:`VALUE_FIELDS` order in :meth:`vector`).

    Attributes:
        airspeeds_mps: s_j [m/s].
        altitudes_m: h_j [m].
        roll_loops: per aircraft (Phi_01, Phi_11, Gamma_0, Gamma_1) of its heading/roll loop
            (:func:`orientation_zoh`; the roll bandwidth and T_s enter only through them).
        gravity_mps2, sample_period_s, beta1, beta2, lambda_u, lambda_d, lambda_n: as TrackingParams.
        angle_residual_weight: TrackingParams.angle_residual_weight (1 with the paper's weights).
        future_lambda_d_extra: lambda_d' - lambda_d, the extra weight of the future accelerations
            (0 = the paper's single lambda_d; see planner.mpcmhe.MpcMheProblem).
        max_roll_rad, max_target_accel_mps2, max_target_speed_mps, max_wind_mps: the bounds of U, D, W.
    """

    n_aircraft: int
    past_horizon: int
    future_horizon: int
    airspeeds_mps: tuple[Any, ...]
    altitudes_m: tuple[Any, ...]
    roll_loops: tuple[tuple[Any, Any, Any, Any], ...]
    gravity_mps2: Any
    sample_period_s: Any
    beta1: Any
    beta2: Any
    lambda_u: Any
    lambda_d: Any
    lambda_n: Any
    angle_residual_weight: Any
    future_lambda_d_extra: Any
    max_roll_rad: Any
    max_target_accel_mps2: Any
    max_target_speed_mps: Any
    max_wind_mps: Any

    #: the scalar value fields, in the order of :meth:`vector` (after 6 entries per aircraft)
    SCALAR_FIELDS: ClassVar[tuple[str, ...]] = (
        "gravity_mps2", "sample_period_s", "beta1", "beta2", "lambda_u", "lambda_d", "lambda_n",
        "angle_residual_weight", "future_lambda_d_extra", "max_roll_rad", "max_target_accel_mps2",
        "max_target_speed_mps", "max_wind_mps",
    )

    @staticmethod
    def size(n_aircraft: int) -> int:
        """Length of :meth:`vector` for N aircraft: 6 per aircraft and 13 scalars."""
        return 6 * n_aircraft + len(ProblemCoefficients.SCALAR_FIELDS)

    def vector(self) -> FloatArray:
        """The values as one float64 vector: per aircraft (s_j, h_j, Phi_01, Phi_11, Gamma_0, Gamma_1),
        then :attr:`SCALAR_FIELDS`."""
        per = [v for j in range(self.n_aircraft)
               for v in (self.airspeeds_mps[j], self.altitudes_m[j], *self.roll_loops[j])]
        values = per + [getattr(self, name) for name in self.SCALAR_FIELDS]
        return np.array([float(v) for v in values], dtype=np.float64)

    @property
    def state_dim(self) -> int:
        return 4 * self.n_aircraft + 4

    @property
    def output_dim(self) -> int:
        return 4 * self.n_aircraft + 2


def problem_coefficients(params: TrackingParams, future_lambda_d: float | None = None) -> ProblemCoefficients:
    """The coefficients of ``params`` as floats (computed as the TrackingParams path computes them).

    ``future_lambda_d``: weight of the future accelerations if it differs from lambda_d (None: the
    paper's single lambda_d)."""
    loops = []
    for j in range(params.n_aircraft):
        phi_m, gamma = orientation_zoh(params.airspeeds_mps[j], params.roll_bandwidth_per_s[j],
                                       params.gravity_mps2, params.sample_period_s)
        loops.append((float(phi_m[0, 1]), float(phi_m[1, 1]), float(gamma[0]), float(gamma[1])))
    extra = 0.0
    if future_lambda_d is not None and future_lambda_d != params.lambda_d:
        extra = future_lambda_d - params.lambda_d
    return ProblemCoefficients(
        n_aircraft=params.n_aircraft,
        past_horizon=params.past_horizon,
        future_horizon=params.future_horizon,
        airspeeds_mps=tuple(float(v) for v in params.airspeeds_mps),
        altitudes_m=tuple(float(v) for v in params.altitudes_m),
        roll_loops=tuple(loops),
        gravity_mps2=params.gravity_mps2,
        sample_period_s=params.sample_period_s,
        beta1=params.beta1,
        beta2=params.beta2,
        lambda_u=params.lambda_u,
        lambda_d=params.lambda_d,
        lambda_n=params.lambda_n,
        angle_residual_weight=params.angle_residual_weight,
        future_lambda_d_extra=extra,
        max_roll_rad=params.max_roll_rad,
        max_target_accel_mps2=params.max_target_accel_mps2,
        max_target_speed_mps=params.max_target_speed_mps,
        max_wind_mps=params.max_wind_mps,
    )


def symbolic_coefficients(n_aircraft: int, past_horizon: int,
                          future_horizon: int) -> tuple[ProblemCoefficients, ca.SX]:
    """Coefficients whose values are the entries of one SX column (returned too), laid out as
    :meth:`ProblemCoefficients.vector`."""
    theta = ca.SX.sym("theta", ProblemCoefficients.size(n_aircraft))
    per = [[theta[6 * j + i] for i in range(6)] for j in range(n_aircraft)]
    off = 6 * n_aircraft
    scalars = {name: theta[off + i] for i, name in enumerate(ProblemCoefficients.SCALAR_FIELDS)}
    coeffs = ProblemCoefficients(
        n_aircraft=n_aircraft,
        past_horizon=past_horizon,
        future_horizon=future_horizon,
        airspeeds_mps=tuple(row[0] for row in per),
        altitudes_m=tuple(row[1] for row in per),
        roll_loops=tuple((row[2], row[3], row[4], row[5]) for row in per),
        **scalars,
    )
    return coeffs, theta

