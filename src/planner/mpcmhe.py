"""Robust output-feedback MPC with moving-horizon estimation (paper eq. 10-11), receding horizon.

At step k the controller solves

    min_{u_{k:k+K-1} in U}  max_{x_{k-L}, d_{k-L:k+K-1} in D, w in W}  J_k        (eq. 11)

with J_k of eq. (10), the past inputs u_{k-L:k-1} taken from the measurements'
``applied_roll_input_rad`` and the outputs y_{k-L:k} of the last L + 1 measurements. States are
eliminated by forward simulation (the condensed formulation), so the min player has K N variables
and the max player 4N + 4 + 2 (L + K) + 2 (70 variables in all for N = 2, L = 8, K = 10).

Per step: warm start by shifting the previous solution one step; on failure, restarts from a cold
start built from the measurements, then from a start with bang-bang future accelerations (away from
the nearer aircraft), then from random starts, within ``SolverOptions.time_budget_s`` and
``max_attempts``; every attempt but the last possible one is capped at
``MpcMheTuning.attempt_iterations`` (converging attempts need 15-60 iterations, so a failing one does
not burn the budget); if no attempt converges, the previous plan's next input u*_{k|k-1} (the
paper's rule, status FALLBACK), or the measured roll when there is no previous plan (FAILED).
A FALLBACK step's worst-case d* is the previous solution's d*_{k|k-1} (``PlanResult.worst_case_source
== "previous_plan"``), never that of an attempt that did not converge; its estimates are those of the
attempt closest to stationarity (they use y_k), and the step's status says so.
``SolverOptions.restart_rule = "paper"`` replaces these restarts by the paper's (140 iterations for
every attempt, random restarts, T_s of wall time), and ``first_order_policy = "apply"`` accepts a
first-order stationary point that is not verified as a local min-max (status STATIONARY).
``SolverOptions.inner_maxima = "multi"`` solves instead min over u of the worst of the target's
local maxima found (planner.minmax.worst_maxima; a step is CONVERGED when that answer is certified,
docs/SOLVER.md "Certified steps"), the default ``"single"`` seeks one local saddle point as above.

With Table 1's lambda_d = 10, J_k is convex in the early future target accelerations wherever the
bounds of D are inactive (the curvature of the summed g there exceeds 2 lambda_d), so the max
player's local maxima lie on the boundary of D (mostly on the speed bound); many steps then have no
local saddle that the solver reaches (see planner-bench and ``MpcMheProblem(future_lambda_d=)``).

Numerical conditioning (not changing the problem): positions are expressed relative to the target's
measured position at k - L and headings are unwrapped over the window and re-referenced to the
first measured heading's 2 pi branch; results are mapped back to the caller's frame.

Build once per shape: every per-flight number (airspeeds, altitudes, roll-loop coefficients, weights,
noise weighting, bounds; planner.models.ProblemCoefficients) is a runtime parameter of the compiled
functions, appended to the data of p, so one build serves any values for a given (N, L, K) and
tuning (:func:`shared_problem` keeps one per process), and :meth:`MpcMhe.reparameterise` changes the
values of a running controller without a build and without losing its window.

Thread safety: one lock per instance serialises :meth:`MpcMhe.step`, :meth:`MpcMhe.reset` and
:meth:`MpcMhe.reparameterise`.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from planner.cost import condensed_cost
from planner.minmax import CompileMode, Evaluator, MinMaxProblem, MinMaxResult, MinMaxSettings, MinMaxStatus
from planner.minmax.worst_maxima import WorstMaximaResult, WorstMaximaSettings, WorstMaximaSolver
from planner.models import (
    accel_set_constraints,
    problem_coefficients,
    simulate,
    stacked_step,
    symbolic_coefficients,
    wind_constraint,
)
from planner.params import SolverOptions, TrackingParams
from planner.types import Measurement, PlanResult, PlanStatus

__all__ = ["MpcMhe", "MpcMheProblem", "MpcMheTuning", "shared_problem"]

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class MpcMheTuning:
    """Numerical knobs of the controller that do not change the problem (eq. 11) being solved.

    Attributes:
        objective_scale: J_k is multiplied by this before solving (saddle points do not change; the
            gradient tolerance and the eps regularisation act on the scaled problem).
        mu_initial_warm: barrier parameter of the warm-started attempt.
        mu_initial_cold: barrier parameter of cold and random attempts. 0.3 (J_k is scaled by 1e-2): a
            start far from the solution is better centred by a barrier that dominates at first; larger
            values save more iterations but change which saddle the cold starts find at Table 1's
            lambda_d = 10 (docs/SOLVER.md, "Tuning measurements behind the solver's defaults").
        eps_shrink: see MinMaxSettings.
        eps_max: see MinMaxSettings.
        interior_margin: relative margin by which starts are pulled inside U, D and W.
        attempt_iterations: iteration cap of every attempt but the last possible one (a failing one
            should not burn the step's budget; docs/SOLVER.md), None = no cap.
        boundary_start: after the cold start, try a start with bang-bang future accelerations.
        curvature_steps_first_order, eps_max_first_order: MinMaxSettings.curvature_steps and eps_max
            when attempts stop at first-order points (``SolverOptions.first_order_policy = "apply"``).
            Off and 1e6: curvature steps push the iterate away from stationary points that are not
            local maxima of the target, so with them far fewer steps end first-order stationary
            (docs/SOLVER.md, "Policy for the gap").
        warm_curvature_run_limit: the warm-started attempt gives up (MinMaxStatus.CURVATURE_STALL)
            after this many consecutive max-player curvature steps (0 = off). The warm start of a
            failing attempt tends never to reach a region where W_zz is negative definite, while
            converging warm attempts rarely need long runs of them; stopping at 10 and going on to the
            cold start saves more than the few warm attempts it cuts short cost (docs/SOLVER.md,
            "Tuning measurements behind the solver's defaults").
        compile: "auto" (C if gcc works, else SX), "c", or "none".
        worst_maxima_saddle_start: ``SolverOptions.inner_maxima = "multi"``: start the search for
            the target's maxima with one first-order saddle-point attempt (its u the min player's start,
            its z searched from and mirrored through).
    """

    objective_scale: float = 1e-2
    mu_initial_warm: float = 1e-2
    mu_initial_cold: float = 0.3
    mu_schedule: str = "predictor"
    eps_shrink: float = 0.25
    eps_max: float = 1e2
    interior_margin: float = 0.02
    attempt_iterations: int | None = 60
    boundary_start: bool = True
    warm_curvature_run_limit: int = 10
    compile: CompileMode = "auto"
    curvature_steps_first_order: bool = False
    eps_max_first_order: float = 1e6
    worst_maxima_saddle_start: bool = True


def _check_future_lambda_d(future_lambda_d: float | None) -> None:
    if future_lambda_d is not None and not (math.isfinite(future_lambda_d) and future_lambda_d > 0.0):
        raise ValueError("future_lambda_d must be finite and > 0")


class MpcMheProblem:
    """The symbolic min-max problem of eq. (11) for one shape (N, L, K), built once.

    Every per-flight number is a runtime parameter (planner.models.ProblemCoefficients), so the
    problem serves any TrackingParams of its shape (:meth:`accepts`); ``params`` and
    ``future_lambda_d`` are only the default values (:meth:`coefficients`). The compiled functions,
    and so their disk cache entry (planner.minmax), depend on the shape and ``tuning`` alone.

    Layout:
        u = (u_k, ..., u_{k+K-1}) each of length N (time-major).
        z = (x_{k-L} (4N+4), d_{k-L}, ..., d_{k+K-1} (2 each), w (2)).
        p = (u_{k-L}, ..., u_{k-1} (N each), y_{k-L}, ..., y_k (4N+2 each), theta), ``n_data`` entries
        of data then the ``n_theta`` coefficients theta (ProblemCoefficients.vector).
    """

    def __init__(self, params: TrackingParams, tuning: MpcMheTuning | None = None, *,
                 future_lambda_d: float | None = None, runtime_values: bool = True) -> None:
        _check_future_lambda_d(future_lambda_d)
        self.params = params
        #: False: ``params``' values are constants of the build instead of runtime parameters (the
        #: build before runtime parameters, one per value set; for comparisons: planner-bench --baked).
        #: theta is then still part of p but ignored, and only ``params`` itself is accepted.
        self.runtime_values = runtime_values
        #: weight of the future accelerations d_k..d_{k+K-1} in eq. (10) if it differs from lambda_d
        #: (a deviation from the paper, None = the paper's single lambda_d; see planner-bench); the
        #: default of :meth:`coefficients`, a runtime value like the others.
        self.future_lambda_d = future_lambda_d
        self.tuning = tuning or MpcMheTuning()
        n = params.n_aircraft
        big_l, big_k = params.past_horizon, params.future_horizon
        nx = params.state_dim
        ny = params.output_dim
        self.n, self.L, self.K, self.nx, self.ny = n, big_l, big_k, nx, ny
        self.n_u = big_k * n
        self.n_d = 2 * (big_l + big_k)
        self.n_z = nx + self.n_d + 2
        self.n_data = big_l * n + (big_l + 1) * ny
        sym_coeffs, theta = symbolic_coefficients(n, big_l, big_k)
        coeffs = sym_coeffs if runtime_values else problem_coefficients(params, future_lambda_d)
        self.n_theta = int(theta.numel())
        self.n_p = self.n_data + self.n_theta
        u = ca.SX.sym("u", self.n_u)
        z = ca.SX.sym("z", self.n_z)
        data = ca.SX.sym("p", self.n_data)
        p = ca.vertcat(data, theta)
        x0 = z[:nx]
        d_list = [z[nx + 2 * i: nx + 2 * i + 2] for i in range(big_l + big_k)]
        w = z[nx + self.n_d: nx + self.n_d + 2]
        u_future = [u[n * i: n * i + n] for i in range(big_k)]
        u_past = [data[n * i: n * i + n] for i in range(big_l)]
        off = big_l * n
        y_list = [data[off + ny * i: off + ny * i + ny] for i in range(big_l + 1)]
        cost = condensed_cost(x0, u_past, u_future, d_list, w, y_list, coeffs)
        # future accelerations weighted by lambda_d + extra (extra = 0: the paper's J_k, same values)
        cost = cost - coeffs.future_lambda_d_extra * sum(ca.dot(d, d) for d in d_list[big_l:])
        states = simulate(x0, u_past + u_future, d_list, w, coeffs)
        ubar = coeffs.max_roll_rad
        fu: ca.SX = ca.vertcat((ubar - u) / ubar, (ubar + u) / ubar)
        fz_items = []
        for i, d in enumerate(d_list):
            vel = states[i][4 * n + 2: 4 * n + 4]
            fz_items.append(accel_set_constraints(vel, d, coeffs))
        fz_items.append(wind_constraint(w, coeffs))
        fz: ca.SX = ca.vertcat(*fz_items)  # type: ignore[assignment]
        scale = self.tuning.objective_scale
        name = f"mpcmhe_n{n}_l{big_l}_k{big_k}" + ("" if runtime_values else "_baked")
        self.solver = MinMaxProblem(u, z, scale * cost, fu, fz, p, compile=self.tuning.compile, name=name)
        # the expressions of the max player's problem alone, built on first use (inner_maxima = "multi")
        self._expressions = (u, z, scale * cost, fu, fz, p, name)
        self._worst_maxima: WorstMaximaSolver | None = None
        self._worst_maxima_lock = threading.Lock()
        traj = ca.Function("traj", [u, z, p], [ca.densify(ca.horzcat(*states).T), cost])
        # buffer interface (no DM conversions, much cheaper than traj(u, z, p)); its buffers are
        # shared, so calls are serialised (a problem may be shared by several controllers)
        self._traj = Evaluator(traj)
        self._traj_lock = threading.Lock()

    def worst_maxima_solver(self) -> WorstMaximaSolver:
        """The solver of min_u max over the target's local maxima (``SolverOptions.inner_maxima =
        "multi"``), sharing ``solver``; its max-player problem is compiled (or loaded from the disk
        cache) on the first call."""
        with self._worst_maxima_lock:
            if self._worst_maxima is None:
                u, z, obj, fu, fz, p, name = self._expressions
                self._worst_maxima = WorstMaximaSolver.build(
                    u, z, obj, fu, fz, p, compile=self.tuning.compile, name=name, problem=self.solver)
            return self._worst_maxima

    @property
    def shape(self) -> tuple[int, int, int]:
        """(N, L, K): what the build depends on (with ``tuning``)."""
        return self.n, self.L, self.K

    def accepts(self, params: TrackingParams, future_lambda_d: float | None = None) -> bool:
        """True if the problem can solve for ``params`` (and ``future_lambda_d``): any values of its
        shape, or only its own values if they are baked in (``runtime_values`` False)."""
        if not self.runtime_values:
            return params == self.params and future_lambda_d == self.future_lambda_d
        return (params.n_aircraft, params.past_horizon, params.future_horizon) == self.shape

    def coefficients(self, params: TrackingParams | None = None,
                     future_lambda_d: float | None = None) -> FloatArray:
        """theta for ``params`` (default: the problem's own params and future_lambda_d)."""
        if params is None:
            params, future_lambda_d = self.params, self.future_lambda_d
        if not self.accepts(params, future_lambda_d):
            raise ValueError("these params (shape or, for a baked problem, values) do not fit this problem")
        return problem_coefficients(params, future_lambda_d).vector()

    def parameters(self, data: FloatArray, theta: FloatArray | None = None) -> FloatArray:
        """p = (data, theta); theta defaults to :meth:`coefficients` ()."""
        data = np.asarray(data, dtype=np.float64).reshape(-1)
        if data.shape != (self.n_data,):
            raise ValueError(f"data must have length {self.n_data}, got {data.shape}")
        return np.concatenate([data, self.coefficients() if theta is None else theta])

    def trajectory(self, u: FloatArray, z: FloatArray, p: FloatArray) -> tuple[FloatArray, float]:
        """States x_{k-L}, ..., x_{k+K} ((L+K+1, 4N+4)) and the unscaled J_k at (u, z)."""
        with self._traj_lock:
            states, cost = self._traj(np.asarray(u, float).reshape(-1), np.asarray(z, float).reshape(-1),
                                      np.asarray(p, float).reshape(-1))
            return states.copy(), float(cost[0])


_SHARED: dict[tuple[int, int, int, MpcMheTuning], MpcMheProblem] = {}
_SHARED_LOCK = threading.Lock()


def shared_problem(params: TrackingParams, tuning: MpcMheTuning | None = None) -> MpcMheProblem:
    """The process-wide MpcMheProblem of ``params``' shape and ``tuning``, built on first use (a
    compile, or a load from the disk cache) and reused for any values afterwards."""
    tun = tuning or MpcMheTuning()
    key = (params.n_aircraft, params.past_horizon, params.future_horizon, tun)
    with _SHARED_LOCK:
        problem = _SHARED.get(key)
        if problem is None:
            problem = MpcMheProblem(params, tun)
            _SHARED[key] = problem
        return problem


@dataclass(slots=True)
class _Solution:
    u: FloatArray  # (K, N)
    z: FloatArray  # (n_z,)
    lam: FloatArray | None
    #: (K, 2) the target's worst-case future inputs of the last applied solve, shifted like ``u``
    d_plan: FloatArray | None = None
    #: ``inner_maxima = "multi"``: the other local maxima of the target found (caller's frame), starts
    #: of the next step's search
    other_z: tuple[FloatArray, ...] = ()


class MpcMhe:
    """The receding-horizon min-max MPC/MHE controller of eq. (11), implementing planner.types.Planner.

    Args:
        params: the tracking problem (Table 1 defaults).
        options: solver and restart options (defaults if None).
        tuning: numerical knobs (defaults if None).
        problem: a pre-built MpcMheProblem of the same shape (its values need not match), optional;
            default: :func:`shared_problem` (one build per shape and tuning in the process).
        future_lambda_d: weight of the future accelerations (see MpcMheProblem); default: the
            problem's when one is given, else None (the paper's single lambda_d).
    """

    def __init__(
        self,
        params: TrackingParams,
        options: SolverOptions | None = None,
        tuning: MpcMheTuning | None = None,
        problem: MpcMheProblem | None = None,
        *,
        future_lambda_d: float | None = None,
    ) -> None:
        self.params = params
        self.options = options or SolverOptions()
        self.tuning = tuning or (problem.tuning if problem is not None else MpcMheTuning())
        if future_lambda_d is None and problem is not None:
            future_lambda_d = problem.future_lambda_d
        _check_future_lambda_d(future_lambda_d)
        if problem is not None and not problem.accepts(params, future_lambda_d):
            raise ValueError("problem was built for another shape (N, L, K) or other baked values")
        self.problem = problem or shared_problem(params, self.tuning)
        self.future_lambda_d = future_lambda_d
        self._theta = self.problem.coefficients(params, future_lambda_d)
        self._lock = threading.Lock()
        self._history: deque[Measurement] = deque(maxlen=params.past_horizon + 1)
        self._prev: _Solution | None = None
        self._rng = np.random.default_rng(self.options.seed)
        #: the MinMaxResult of the last attempt of the last step (diagnostics).
        self.last_solver_result: MinMaxResult | None = None
        #: (u, z, p) of the last converged solve in the solver's frame (see MpcMheProblem's layout);
        #: ``problem.solver.objective(u, z, p)`` is the scaled J_k there (for tests and diagnostics).
        self.last_solution: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self._psi_unwrapped: list[FloatArray] = []
        self._prev_first_input: FloatArray | None = None
        #: ``inner_maxima = "multi"``: the WorstMaximaResult of the last step (diagnostics).
        self.last_worst_maxima: WorstMaximaResult | None = None

    # ------------------------------------------------------------------------------------ public

    def reset(self) -> None:
        """Forget all measurements and plans."""
        with self._lock:
            self._history.clear()
            self._psi_unwrapped.clear()
            self._prev = None
            self._prev_first_input = None
            self._rng = np.random.default_rng(self.options.seed)
            self.last_solver_result = None
            self.last_solution = None

    def reparameterise(self, params: TrackingParams, future_lambda_d: float | None = None) -> None:
        """Fly on with other values of the same shape (altitudes, airspeeds, weights, bounds, ...): no
        build, and the measurement window and the warm start are kept (the next step's starts are
        pulled inside the new bounds). ``future_lambda_d`` as in the constructor (None: the paper's)."""
        _check_future_lambda_d(future_lambda_d)
        if not self.problem.accepts(params, future_lambda_d):
            raise ValueError("reparameterise keeps the shape (N, L, K) (and a baked problem's values)")
        theta = self.problem.coefficients(params, future_lambda_d)
        with self._lock:
            self.params = params
            self.future_lambda_d = future_lambda_d
            self._theta = theta

    def step(self, measurement: Measurement) -> PlanResult:
        """Consume y_k and u_{k-1}; return u_k and the estimates. A numerical breakdown of the step is a
        FAILED result (the caller applies its fallback); any other exception is a bug and propagates."""
        t0 = time.perf_counter()
        with self._lock:
            if measurement.n_aircraft != self.params.n_aircraft:
                return PlanResult(status=PlanStatus.FAILED,
                                  roll_commands_rad=measurement.uav_states[:, 3].copy(),
                                  solve_time_s=time.perf_counter() - t0)
            self._append(measurement)
            if len(self._history) < self.params.past_horizon + 1:
                return PlanResult(status=PlanStatus.WARMING_UP, roll_commands_rad=None,
                                  solve_time_s=time.perf_counter() - t0)
            try:
                if self.options.inner_maxima == "multi":
                    return self._solve_step_worst_maxima(t0)
                return self._solve_step(t0)
            except (np.linalg.LinAlgError, ArithmeticError):
                # a numerical breakdown of this step (a factorisation or an overflow the solver's own
                # safeguards did not catch) is a failed step; anything else is a bug and propagates
                self._prev = None
                ubar = self.params.max_roll_rad
                return PlanResult(status=PlanStatus.FAILED,
                                  roll_commands_rad=np.clip(measurement.uav_states[:, 3], -ubar, ubar),
                                  solve_time_s=time.perf_counter() - t0)

    # ----------------------------------------------------------------------------------- window

    def _append(self, m: Measurement) -> None:
        psi = m.uav_states[:, 2].copy()
        if self._psi_unwrapped:
            last = self._psi_unwrapped[-1]
            psi = last + np.remainder(psi - last + math.pi, TWO_PI) - math.pi
        self._history.append(m)
        self._psi_unwrapped.append(psi)
        if len(self._psi_unwrapped) > self._history.maxlen:  # type: ignore[operator]
            self._psi_unwrapped.pop(0)

    def _window(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(p, origin (2,), heading offsets (N,), y window (L+1, 4N+2)) in the solver's frame."""
        n = self.params.n_aircraft
        hist = list(self._history)
        psi = np.array(self._psi_unwrapped)  # (L+1, N)
        offsets = TWO_PI * np.round(psi[0] / TWO_PI)
        origin = hist[0].target_position_m.copy()
        ys = np.empty((len(hist), self.problem.ny))
        for i, m in enumerate(hist):
            uav = m.uav_states.copy()
            uav[:, 0] -= origin[0]
            uav[:, 1] -= origin[1]
            uav[:, 2] = psi[i] - offsets
            ys[i, : 4 * n] = uav.reshape(-1)
            ys[i, 4 * n:] = m.target_position_m - origin
        # u_{k-L..k-1} is the input applied over [l, l+1], reported with measurement l + 1
        u_past = np.array([m.applied_roll_input_rad for m in hist[1:]])
        p = np.concatenate([u_past.reshape(-1), ys.reshape(-1), self._theta])
        return p, origin, offsets, ys

    # ------------------------------------------------------------------------------------ starts

    def _interior_u(self, u: FloatArray) -> FloatArray:
        ub = self.params.max_roll_rad * (1.0 - self.tuning.interior_margin)
        return np.clip(u, -ub, ub)

    def _feasible_z(self, x0: FloatArray, d: FloatArray, w: FloatArray) -> FloatArray:
        """Pull (x_{k-L}, d, w) strictly inside D and W (sequentially along the target's velocity)."""
        pr = self.params
        n = pr.n_aircraft
        marg = self.tuning.interior_margin
        x0 = x0.copy()
        vmax = pr.max_target_speed_mps * (1.0 - 2 * marg)
        v = x0[4 * n + 2: 4 * n + 4]
        sp = float(np.hypot(*v))
        if sp > vmax:
            v = v * (vmax / sp)
            x0[4 * n + 2: 4 * n + 4] = v
        dbar = pr.max_target_accel_mps2 * (1.0 - marg)
        vbar = pr.max_target_speed_mps * (1.0 - marg)
        ts = pr.sample_period_s
        d = d.reshape(-1, 2).copy()
        vel = v.copy()
        for i in range(d.shape[0]):
            di = np.clip(d[i], -dbar, dbar)
            nv = vel + ts * di
            s = float(np.hypot(*nv))
            if s > vbar:
                di = np.clip((nv * (vbar / s) - vel) / ts, -dbar, dbar)
                nv = vel + ts * di
                s2 = float(np.hypot(*nv))
                if s2 > vbar:  # box-limited: decelerate along -v as far as the box allows
                    di = np.clip(-vel / max(float(np.hypot(*vel)), 1e-9) * dbar, -dbar, dbar)
                    nv = vel + ts * di
            d[i] = di
            vel = nv
        wmax = pr.max_wind_mps * (1.0 - marg)
        ws = float(np.hypot(*w))
        if ws > wmax:
            w = w * (wmax / ws)
        return np.concatenate([x0, d.reshape(-1), w])

    def _cold_x0(self, ys: FloatArray) -> FloatArray:
        """x_{k-L} from the first output, target velocity from a least-squares line through the window."""
        n = self.params.n_aircraft
        x0 = np.zeros(self.params.state_dim)
        x0[: 4 * n + 2] = ys[0]
        tg = ys[:, 4 * n: 4 * n + 2]
        t = np.arange(tg.shape[0]) * self.params.sample_period_s
        tc = t - t.mean()
        vel = (tc @ (tg - tg.mean(axis=0))) / float(tc @ tc)
        x0[4 * n: 4 * n + 2] = tg.mean(axis=0) - vel * t.mean()
        x0[4 * n + 2: 4 * n + 4] = vel
        return x0

    def _warm_start(self, p: FloatArray, ys: FloatArray, origin: FloatArray,
                    offsets: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray | None] | None:
        prev = self._prev
        if prev is None:
            return None
        u_prev = prev.u
        z = self._shifted_z(prev.z, p, ys, origin, offsets)
        u = np.vstack([u_prev[1:], u_prev[-1:]])
        lam = None
        if prev.lam is not None:
            lam = self._shift_multipliers(prev.lam)
        return self._interior_u(u.reshape(-1)), z, lam

    def _shifted_z(self, z_prev: FloatArray, p: FloatArray, ys: FloatArray, origin: FloatArray,
                   offsets: FloatArray) -> FloatArray:
        """A previous step's z (caller's frame) shifted one step into this window, strictly inside D, W."""
        pr = self.params
        n, nx = pr.n_aircraft, pr.state_dim
        x0p = z_prev[:nx]
        d_prev = z_prev[nx: nx + self.problem.n_d].reshape(-1, 2)
        w = z_prev[nx + self.problem.n_d:]
        # advance x_{k-1-L} one step with the applied input u_{k-1-L}; stored in the caller's frame
        u_applied = p[:n]  # u_{k-L} is the first past input of the new window; need u_{k-1-L}
        u_first = self._prev_first_input if self._prev_first_input is not None else u_applied
        x0 = np.asarray(stacked_step(x0p, u_first, d_prev[0], w, pr), dtype=np.float64)
        # to the new window frame
        x0[[4 * j for j in range(n)] + [4 * n]] -= origin[0]
        x0[[4 * j + 1 for j in range(n)] + [4 * n + 1]] -= origin[1]
        for j in range(n):
            x0[4 * j + 2] -= offsets[j]
            # keep the estimated heading on the measured branch
            gap = x0[4 * j + 2] - ys[0, 4 * j + 2]
            x0[4 * j + 2] = ys[0, 4 * j + 2] + (np.remainder(gap + math.pi, TWO_PI) - math.pi)
        d = np.vstack([d_prev[1:], d_prev[-1:]])
        return self._feasible_z(x0, d.reshape(-1), w)

    def _shift_multipliers(self, lam: FloatArray) -> FloatArray:
        n, big_k = self.params.n_aircraft, self.params.future_horizon
        nuk = big_k * n
        lu3 = lam[: 2 * nuk].reshape(2, big_k, n)
        lu = np.concatenate([lu3[:, 1:], lu3[:, -1:]], axis=1).reshape(-1)
        lz = lam[2 * nuk:]
        nd = self.params.past_horizon + big_k
        ld2 = lz[: 5 * nd].reshape(nd, 5)
        ld = np.vstack([ld2[1:], ld2[-1:]]).reshape(-1)
        return np.concatenate([lu, ld, lz[5 * nd:]])

    def _boundary_z(self, ys: FloatArray, w_guess: FloatArray) -> FloatArray:
        """A cold start whose future accelerations are bang-bang: the largest acceleration in D pointing
        away from the nearer aircraft (where the max player's local maxima lie when lambda_d is
        small: J_k is convex in the early future d, so its maxima over D are on the boundary)."""
        pr = self.params
        n = pr.n_aircraft
        tg = ys[-1, 4 * n: 4 * n + 2]
        dists = [float(np.hypot(*(ys[-1, 4 * j: 4 * j + 2] - tg))) for j in range(n)]
        j = int(np.argmin(dists))
        away = tg - ys[-1, 4 * j: 4 * j + 2]
        norm = float(np.max(np.abs(away)))
        d = np.zeros((pr.past_horizon + pr.future_horizon, 2))
        if norm > 0.0:
            d[pr.past_horizon:] = away / norm * pr.max_target_accel_mps2
        return self._feasible_z(self._cold_x0(ys), d.reshape(-1), w_guess)

    def _random_start(self, ys: FloatArray, w_guess: FloatArray) -> tuple[FloatArray, FloatArray]:
        pr = self.params
        rng = self._rng
        u = rng.uniform(-0.9, 0.9, size=self.problem.n_u) * pr.max_roll_rad
        x0 = self._cold_x0(ys)
        d = rng.uniform(-0.3, 0.3, size=self.problem.n_d) * pr.max_target_accel_mps2
        w = w_guess + rng.normal(0.0, 0.5, size=2)
        return u, self._feasible_z(x0, d, w)

    # ------------------------------------------------------------------------------------- solve

    def _solve_step(self, t0: float) -> PlanResult:
        pr = self.params
        opts = self.options
        tun = self.tuning
        n, nx, big_l, big_k = pr.n_aircraft, pr.state_dim, pr.past_horizon, pr.future_horizon
        p, origin, offsets, ys = self._window()
        paper_rule = opts.restart_rule == "paper"
        apply_first_order = opts.first_order_policy == "apply"
        # the paper counts a step as converged when it took less than T_s: its rule's wall budget
        deadline = t0 + (pr.sample_period_s if paper_rule else opts.time_budget_s)
        base = MinMaxSettings(
            max_iterations=opts.max_iterations,
            gradient_tolerance=opts.gradient_tolerance,
            complementarity_tolerance=opts.complementarity_tolerance,
            mu_schedule=tun.mu_schedule,  # type: ignore[arg-type]
            eps_shrink=tun.eps_shrink,
            eps_max=tun.eps_max_first_order if apply_first_order else tun.eps_max,
            deadline=deadline,
            acceptance="first_order" if apply_first_order else "verified",
            curvature_steps=tun.curvature_steps_first_order if apply_first_order else True,
        )
        w_guess = np.zeros(2)
        if self._prev is not None:
            w_guess = self._prev.z[nx + self.problem.n_d:]
        starts: list[tuple[FloatArray, FloatArray, FloatArray | None, float]] = []
        warm = self._warm_start(p, ys, origin, offsets)
        if warm is not None:
            starts.append((warm[0], warm[1], warm[2], tun.mu_initial_warm))
        total_iter = 0
        attempts = 0
        first_ok = False
        any_first_order = False
        best: MinMaxResult | None = None
        closest: MinMaxResult | None = None
        for attempt in range(opts.max_attempts):
            if attempt > 0 and time.perf_counter() >= deadline:
                break
            u_meas = self._interior_u(np.tile(ys[-1, [4 * j + 3 for j in range(n)]], big_k))
            if attempt < len(starts):
                u0, z0, lam0, mu0 = starts[attempt]
            elif attempt == len(starts) and (not paper_rule or not starts):
                # cold start from the measurements (the paper's rule: only when there is no warm start)
                z0 = self._feasible_z(self._cold_x0(ys), np.zeros(self.problem.n_d), w_guess)
                u0, lam0, mu0 = u_meas, None, tun.mu_initial_cold
            elif attempt == len(starts) + 1 and tun.boundary_start and not paper_rule:
                u0, z0 = u_meas, self._boundary_z(ys, w_guess)
                lam0, mu0 = None, tun.mu_initial_cold
            else:
                u0, z0 = self._random_start(ys, w_guess)
                lam0, mu0 = None, tun.mu_initial_cold
            cap = opts.max_iterations
            if tun.attempt_iterations is not None and attempt < opts.max_attempts - 1 and not paper_rule:
                cap = min(cap, tun.attempt_iterations)
            st_a = replace(base, mu_initial=mu0, max_iterations=cap)
            if (attempt == 0 and warm is not None and opts.max_attempts > 1 and tun.warm_curvature_run_limit
                    and not paper_rule):
                st_a = replace(st_a, curvature_run_limit=tun.warm_curvature_run_limit)
            res = self.problem.solver.solve(u0, z0, p, st_a, multipliers0=lam0)
            attempts += 1
            total_iter += res.iterations
            self.last_solver_result = res
            any_first_order = any_first_order or res.first_order
            if res.converged or (apply_first_order and res.status is MinMaxStatus.STATIONARY):
                best = res
                first_ok = attempt == 0
                break
            if np.all(np.isfinite(res.z)) and (closest is None or res.gradient_norm < closest.gradient_norm):
                closest = res
        # the first past input of this window, needed to shift the solution next step
        first_input = p[:n].copy()
        if best is not None:
            lam = np.concatenate([best.lambda_u, best.lambda_z])
            sol = _Solution(u=best.u.reshape(big_k, n), z=self._to_caller_z(best.z, origin, offsets), lam=lam,
                            d_plan=best.z[nx + 2 * big_l: nx + 2 * (big_l + big_k)].reshape(big_k, 2).copy())
            self._prev = sol
            self._prev_first_input = first_input
            self.last_solution = (best.u.copy(), best.z.copy(), p.copy())
            status = PlanStatus.CONVERGED if best.converged else PlanStatus.STATIONARY
            return self._result(status, best.u, best.z, p, origin, offsets, total_iter,
                                attempts, first_ok, t0, first_order=True, verified=best.converged)
        if self._prev is None:
            return PlanResult(
                status=PlanStatus.FAILED,
                roll_commands_rad=np.clip(ys[-1, [4 * j + 3 for j in range(n)]], -pr.max_roll_rad,
                                          pr.max_roll_rad),
                iterations=total_iter, attempts=attempts, solve_time_s=time.perf_counter() - t0,
                first_order_stationary=any_first_order,
            )
        # FALLBACK: the commands are the last applied plan shifted (its first element is u*_{k|k-1}), and
        # so is the worst-case d* (d*_{k|k-1} of that plan: an evasive target applying it never applies
        # the d* of an attempt that did not converge); the estimates come from the attempt that got
        # closest to stationarity (it uses the new data), or from the shifted previous solution, which
        # is also the next warm start.
        assert warm is not None
        z_fb = closest.z if closest is not None else warm[1]
        u_plan = np.vstack([self._prev.u[1:], self._prev.u[-1:]])
        d_plan = self._prev.d_plan
        if d_plan is not None:
            d_plan = np.vstack([d_plan[1:], d_plan[-1:]])
        self._prev = _Solution(u=u_plan, z=self._to_caller_z(z_fb, origin, offsets), lam=None, d_plan=d_plan)
        self._prev_first_input = first_input
        res_fb = self._result(PlanStatus.FALLBACK, u_plan.reshape(-1), z_fb, p, origin, offsets, total_iter,
                              attempts, False, t0, cost_valid=False, first_order=any_first_order,
                              source="previous_plan")
        if d_plan is None:
            return replace(res_fb, worst_case_target_accel_mps2=None, worst_case_source="")
        return replace(res_fb, worst_case_target_accel_mps2=d_plan[0].copy())

    def _boundary_future_d(self, z: FloatArray, ys: FloatArray, sense: float) -> FloatArray:
        """z with its future accelerations replaced by the largest acceleration in D pointing away from
        (``sense`` = 1) or towards (-1) the nearer aircraft, pulled strictly inside D."""
        pr = self.params
        n, nx, big_l = pr.n_aircraft, pr.state_dim, pr.past_horizon
        tg = ys[-1, 4 * n: 4 * n + 2]
        dists = [float(np.hypot(*(ys[-1, 4 * j: 4 * j + 2] - tg))) for j in range(n)]
        j = int(np.argmin(dists))
        away = tg - ys[-1, 4 * j: 4 * j + 2]
        norm = float(np.max(np.abs(away)))
        d = z[nx: nx + self.problem.n_d].reshape(-1, 2).copy()
        if norm > 0.0:
            d[big_l:] = sense * away / norm * pr.max_target_accel_mps2
        return self._feasible_z(z[:nx], d.reshape(-1), z[nx + self.problem.n_d:])

    def _solve_step_worst_maxima(self, t0: float) -> PlanResult:
        """One step with ``SolverOptions.inner_maxima = "multi"``: the aircraft minimise the worst of
        the target's local maxima (planner.minmax.worst_maxima) found from the shifted previous
        maxima (the warm start first), bang-bang boundary starts of D away from and towards the nearer
        aircraft and, without a previous solution, the cold start. CONVERGED when the answer is
        certified; otherwise, under ``first_order_policy = "apply"``, a first-order answer of the
        worst-maxima solve or else the saddle attempt's first-order point is applied (STATIONARY, as in
        the single mode); otherwise the previous plan (FALLBACK) as in the saddle mode."""
        pr = self.params
        opts = self.options
        n, nx, big_l, big_k = pr.n_aircraft, pr.state_dim, pr.past_horizon, pr.future_horizon
        p, origin, offsets, ys = self._window()
        w_guess = np.zeros(2) if self._prev is None else self._prev.z[nx + self.problem.n_d:]
        warm = self._warm_start(p, ys, origin, offsets)
        starts: list[FloatArray] = []
        if warm is not None:
            u0 = warm[0]
            starts.append(warm[1])
            assert self._prev is not None
            starts.extend(self._shifted_z(zo, p, ys, origin, offsets) for zo in self._prev.other_z)
            base = warm[1]
        else:
            u0 = self._interior_u(np.tile(ys[-1, [4 * j + 3 for j in range(n)]], big_k))
            base = self._feasible_z(self._cold_x0(ys), np.zeros(self.problem.n_d), w_guess)
            starts.append(base)
        starts.extend(self._boundary_future_d(base, ys, sense) for sense in (1.0, -1.0))
        deadline = t0 + (pr.sample_period_s if opts.restart_rule == "paper" else opts.time_budget_s)
        saddle_iterations = 0
        mirror = 0
        sres: MinMaxResult | None = None
        if self.tuning.worst_maxima_saddle_start:
            # one saddle-point attempt from the warm (or cold) start, stopped at its first first-order
            # point: its u is a good start for the min player, its z (often a saddle of the target's
            # problem) is searched from first and mirrored through
            lam0 = warm[2] if warm is not None else None
            mu0 = self.tuning.mu_initial_warm if warm is not None else self.tuning.mu_initial_cold
            st_s = MinMaxSettings(max_iterations=self.tuning.attempt_iterations or opts.max_iterations,
                                  gradient_tolerance=opts.gradient_tolerance,
                                  complementarity_tolerance=opts.complementarity_tolerance,
                                  mu_schedule=self.tuning.mu_schedule,  # type: ignore[arg-type]
                                  eps_shrink=self.tuning.eps_shrink, eps_max=self.tuning.eps_max_first_order,
                                  deadline=deadline, acceptance="first_order",
                                  curvature_steps=self.tuning.curvature_steps_first_order, mu_initial=mu0)
            sres = self.problem.solver.solve(u0, starts[0], p, st_s, multipliers0=lam0)
            self.last_solver_result = sres
            saddle_iterations = sres.iterations
            if sres.first_order and np.all(np.isfinite(sres.z)):
                u0 = self._interior_u(sres.u)
                starts.insert(0, self._feasible_z(sres.z[:nx], sres.z[nx: nx + self.problem.n_d],
                                                  sres.z[nx + self.problem.n_d:]))
                mirror = 1
        settings = WorstMaximaSettings(gradient_tolerance=opts.gradient_tolerance,
                                       complementarity_tolerance=opts.complementarity_tolerance,
                                       deadline=deadline, mirror_starts=mirror)
        res = self.problem.worst_maxima_solver().solve(u0, starts, p, settings)
        res.inner_iterations += saddle_iterations
        self.last_worst_maxima = res
        first_input = p[:n].copy()
        apply = res.certified or (res.first_order and opts.first_order_policy == "apply")
        if apply and res.worst is not None:
            worst = res.worst
            sol = _Solution(u=res.u.reshape(big_k, n), z=self._to_caller_z(worst.z, origin, offsets),
                            lam=None,
                            d_plan=worst.z[nx + 2 * big_l: nx + 2 * (big_l + big_k)].reshape(big_k, 2).copy(),
                            other_z=tuple(self._to_caller_z(m.z, origin, offsets) for m in res.maxima[1:]))
            self._prev = sol
            self._prev_first_input = first_input
            self.last_solution = (res.u.copy(), worst.z.copy(), p.copy())
            status = PlanStatus.CONVERGED if res.certified else PlanStatus.STATIONARY
            out = self._result(status, res.u, worst.z, p, origin, offsets, res.inner_iterations, 1,
                               res.certified, t0, first_order=res.first_order, verified=False)
            return replace(out, certified=res.certified, n_maxima=len(res.maxima))
        if opts.first_order_policy == "apply" and sres is not None and sres.first_order:
            # not certified: the saddle attempt's first-order point, applied as the single mode does
            lam = np.concatenate([sres.lambda_u, sres.lambda_z])
            self._prev = _Solution(
                u=sres.u.reshape(big_k, n), z=self._to_caller_z(sres.z, origin, offsets), lam=lam,
                d_plan=sres.z[nx + 2 * big_l: nx + 2 * (big_l + big_k)].reshape(big_k, 2).copy(),
                other_z=tuple(self._to_caller_z(m.z, origin, offsets) for m in res.maxima))
            self._prev_first_input = first_input
            self.last_solution = (sres.u.copy(), sres.z.copy(), p.copy())
            out = self._result(PlanStatus.STATIONARY, sres.u, sres.z, p, origin, offsets,
                               res.inner_iterations, 1, False, t0, first_order=True, verified=sres.converged)
            return replace(out, n_maxima=len(res.maxima))
        if self._prev is None:
            return PlanResult(
                status=PlanStatus.FAILED,
                roll_commands_rad=np.clip(ys[-1, [4 * j + 3 for j in range(n)]], -pr.max_roll_rad,
                                          pr.max_roll_rad),
                iterations=res.inner_iterations, attempts=1, solve_time_s=time.perf_counter() - t0,
                first_order_stationary=res.first_order, n_maxima=len(res.maxima),
            )
        assert warm is not None
        z_fb = res.worst.z if res.worst is not None else warm[1]
        u_plan = np.vstack([self._prev.u[1:], self._prev.u[-1:]])
        d_plan = self._prev.d_plan
        if d_plan is not None:
            d_plan = np.vstack([d_plan[1:], d_plan[-1:]])
        self._prev = _Solution(u=u_plan, z=self._to_caller_z(z_fb, origin, offsets), lam=None, d_plan=d_plan,
                               other_z=self._prev.other_z)
        self._prev_first_input = first_input
        res_fb = self._result(PlanStatus.FALLBACK, u_plan.reshape(-1), z_fb, p, origin, offsets,
                              res.inner_iterations, 1, False, t0, cost_valid=False,
                              first_order=res.first_order, source="previous_plan")
        res_fb = replace(res_fb, n_maxima=len(res.maxima))
        if d_plan is None:
            return replace(res_fb, worst_case_target_accel_mps2=None, worst_case_source="")
        return replace(res_fb, worst_case_target_accel_mps2=d_plan[0].copy())

    def _to_caller_z(self, z: FloatArray, origin: FloatArray, offsets: FloatArray) -> FloatArray:
        n = self.params.n_aircraft
        out = z.copy()
        for j in range(n):
            out[4 * j] += origin[0]
            out[4 * j + 1] += origin[1]
            out[4 * j + 2] += offsets[j]
        out[4 * n] += origin[0]
        out[4 * n + 1] += origin[1]
        return out

    def _to_caller_states(self, states: FloatArray, origin: FloatArray, offsets: FloatArray) -> FloatArray:
        n = self.params.n_aircraft
        out = states.copy()
        for j in range(n):
            out[:, 4 * j] += origin[0]
            out[:, 4 * j + 1] += origin[1]
            out[:, 4 * j + 2] += offsets[j]
        out[:, 4 * n] += origin[0]
        out[:, 4 * n + 1] += origin[1]
        return out

    def _result(self, status: PlanStatus, u: FloatArray, z: FloatArray, p: FloatArray, origin: FloatArray,
                offsets: FloatArray, iterations: int, attempts: int, first_ok: bool, t0: float,
                cost_valid: bool = True, first_order: bool = False, verified: bool = False,
                source: str = "solve") -> PlanResult:
        pr = self.params
        n, nx, big_l, big_k = pr.n_aircraft, pr.state_dim, pr.past_horizon, pr.future_horizon
        states, cost = self.problem.trajectory(u, z, p)
        states = self._to_caller_states(states, origin, offsets)
        d = z[nx: nx + self.problem.n_d].reshape(-1, 2)
        plan = np.clip(u.reshape(big_k, n), -pr.max_roll_rad, pr.max_roll_rad)
        return PlanResult(
            status=status,
            roll_commands_rad=plan[0].copy(),
            planned_roll_commands_rad=plan,
            state_estimate=states[big_l].copy(),
            wind_estimate_mps=z[nx + self.problem.n_d:].copy(),
            worst_case_target_accel_mps2=d[big_l].copy(),
            estimated_past_states=states[: big_l + 1].copy(),
            predicted_states=states[big_l:].copy(),
            cost=cost if cost_valid else float("nan"),
            iterations=iterations,
            attempts=attempts,
            first_attempt_converged=first_ok,
            solve_time_s=time.perf_counter() - t0,
            first_order_stationary=first_order,
            verified_minmax=verified,
            worst_case_source=source,
        )
