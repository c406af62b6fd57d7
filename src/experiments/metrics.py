"""The paper's performance measures (section 0.4, Tables 2-5) as pure functions of arrays.

Definitions (the paper s.0.4 and planner/data/paper_tables.json notes), all over the steady-state window
(the 300 s after the 30 s warm-up), sampled at the control ticks t = k T_s:

- r_j: true 3-D distance from aircraft j to the target on the ground plane (truth log).
- g(x): stage cost of eq. (9), ``beta1 r1^2 r2^2 / (r1^2 + r2^2) + beta2 (r1^2 + r2^2)``, with
  beta1, beta2 of Table 1; for N aircraft ``beta1 / sum_j r_j^-2 + beta2 sum_j r_j^2``.
- avg g, var g (sample variance, ddof = 1), avg min_j r_j, max over j and t of r_j.
- estimation error ||p_g - p_g_hat||: the daemon's target estimate x_hat_{k|k} against the truth at
  the tick's vehicle time.
- noise ||n_g||: the daemon's fused measurement y_g (eq. 7) minus the truth at the tick's time.
- rho: sample Pearson correlation of r_1 and r_2 (N = 2; for N > 2 the mean over pairs).
- Table 2: min, mean, std (ddof = 1) of the solve time over the steps that converged, and the share
  of planned steps that converged within T_s.

Nothing here reads files or clocks: :func:`align` takes parsed logs and returns arrays.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from experiments.errors import InsufficientDataError
from experiments.frames import check_origins, ned_to_enu
from experiments.logs import RunLog, TruthLog

__all__ = [
    "AlignedCase",
    "ComputeMetrics",
    "Spread",
    "SteadyWindow",
    "TrackingMetrics",
    "align",
    "case_metrics",
    "compute_metrics",
    "distances_3d",
    "pearson",
    "stage_cost",
    "summarise_seeds",
    "tracking_metrics",
]

FloatArray = npt.NDArray[np.float64]

#: Table 1 weights of eq. (9).
BETA1 = 0.04
BETA2 = 0.002
#: Planner statuses that are not a planning step (no optimisation was attempted).
NOT_PLANNED = frozenset({"", "warming_up", "disengaged", "idle", "waiting"})


@dataclass(frozen=True, slots=True)
class SteadyWindow:
    """The steady-state window [start_s, start_s + duration_s) on the emulator's world clock [s]."""

    start_s: float = 30.0
    duration_s: float = 300.0
    sample_period_s: float = 1.0

    def __post_init__(self) -> None:
        if not (self.start_s >= 0 and self.duration_s > 0 and self.sample_period_s > 0):
            raise ValueError(f"invalid steady-state window {self}")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def grid(self) -> FloatArray:
        """The tick instants start, start + Ts, ... strictly before the end."""
        n = math.ceil(self.duration_s / self.sample_period_s - 1e-9)
        return self.start_s + self.sample_period_s * np.arange(n, dtype=np.float64)

    def contains(self, t_s: FloatArray) -> npt.NDArray[np.bool_]:
        eps = 1e-6
        return (t_s >= self.start_s - eps) & (t_s < self.end_s - eps)


def stage_cost(r_m: npt.ArrayLike, beta1: float = BETA1, beta2: float = BETA2) -> FloatArray:
    """g(x) of eq. (9) from the 3-D distances ``r_m`` of shape (..., N) [m] -> (...) [m^2]."""
    r2 = np.square(np.asarray(r_m, dtype=np.float64))
    if r2.shape[-1] == 2:
        coordination = r2[..., 0] * r2[..., 1] / (r2[..., 0] + r2[..., 1])
    else:
        coordination = 1.0 / np.sum(1.0 / r2, axis=-1)
    result: FloatArray = beta1 * coordination + beta2 * np.sum(r2, axis=-1)
    return result


def distances_3d(uav_enu_m: npt.ArrayLike, target_en_m: npt.ArrayLike) -> FloatArray:
    """r_j = || s_j - o || for aircraft s_j = (east, north, up) (..., N, 3) and target o (..., 2 or 3) [m].

    A 2-component target is on the ground plane (up = 0).
    """
    s = np.asarray(uav_enu_m, dtype=np.float64)
    o = np.asarray(target_en_m, dtype=np.float64)
    de = s[..., 0] - o[..., None, 0]
    dn = s[..., 1] - o[..., None, 1]
    du = s[..., 2] - (o[..., None, 2] if o.shape[-1] >= 3 else 0.0)
    result: FloatArray = np.sqrt(de * de + dn * dn + du * du)
    return result


def pearson(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """Sample Pearson correlation coefficient of two equally long series (NaN if one is constant)."""
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.size < 2:
        raise InsufficientDataError("pearson needs two series of equal length >= 2")
    dx = x - x.mean()
    dy = y - y.mean()
    den = math.sqrt(float(np.dot(dx, dx)) * float(np.dot(dy, dy)))
    return float(np.dot(dx, dy) / den) if den > 0 else math.nan


@dataclass(frozen=True, slots=True)
class TrackingMetrics:
    """One case's row values of Tables 3-5 (names as in paper_tables.json)."""

    avg_g_m2: float
    var_g_m4: float
    avg_min_r_m: float
    max_r_m: float
    avg_est_err_m: float
    avg_noise_m: float
    pearson_rho: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True, slots=True)
class ComputeMetrics:
    """One case's row of Table 2, plus the counts behind it."""

    min_ms: float
    mean_ms: float
    std_ms: float
    converge_pct: float
    planned_steps: int
    converged_steps: int

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def _nanmean_norm(vectors: FloatArray) -> float:
    norms = np.linalg.norm(vectors, axis=-1)
    norms = norms[np.isfinite(norms)]
    return float(norms.mean()) if norms.size else math.nan


def tracking_metrics(
    r_m: npt.ArrayLike,
    estimate_error_en_m: npt.ArrayLike,
    noise_en_m: npt.ArrayLike,
    beta1: float = BETA1,
    beta2: float = BETA2,
) -> TrackingMetrics:
    """Tables 3-5 rows from the steady-state samples.

    Args:
        r_m: (n, N) true 3-D distances at the ticks.
        estimate_error_en_m: (m, 2) p_g - p_g_hat at the ticks with an estimate (NaN rows ignored).
        noise_en_m: (p, 2) y_g - p_g at the ticks with a fused measurement (NaN rows ignored).
    """
    r = np.asarray(r_m, dtype=np.float64)
    if r.ndim != 2 or r.shape[0] < 2 or not np.all(np.isfinite(r)):
        raise InsufficientDataError(f"need >= 2 finite distance samples of shape (n, N), got {r.shape}")
    g = stage_cost(r, beta1, beta2)
    n_uav = r.shape[1]
    if n_uav >= 2:
        rho = float(np.mean([pearson(r[:, i], r[:, j]) for i in range(n_uav) for j in range(i + 1, n_uav)]))
    else:
        rho = math.nan
    return TrackingMetrics(
        avg_g_m2=float(g.mean()),
        var_g_m4=float(g.var(ddof=1)),
        avg_min_r_m=float(r.min(axis=1).mean()),
        max_r_m=float(r.max()),
        avg_est_err_m=_nanmean_norm(np.asarray(estimate_error_en_m, dtype=np.float64).reshape(-1, 2)),
        avg_noise_m=_nanmean_norm(np.asarray(noise_en_m, dtype=np.float64).reshape(-1, 2)),
        pearson_rho=rho,
    )


def compute_metrics(
    status: Sequence[str], solve_time_s: npt.ArrayLike, sample_period_s: float = 1.0
) -> ComputeMetrics:
    """Table 2 from the planned steps: min, mean, std [ms] over converged steps and % converged.

    A step counts as converged when its status is "converged" (one of the allowed attempts converged)
    and its total solve time is below T_s, as in the paper's text under Table 2.
    """
    times = np.asarray(solve_time_s, dtype=np.float64)
    if len(status) != times.size:
        raise ValueError("status and solve_time_s must have the same length")
    planned = np.array([s not in NOT_PLANNED for s in status], dtype=bool)
    converged = planned & np.array([s == "converged" for s in status], dtype=bool)
    converged &= np.isfinite(times) & (times < sample_period_s)
    n_planned = int(planned.sum())
    ms = 1000.0 * times[converged]
    nan = math.nan
    return ComputeMetrics(
        min_ms=float(ms.min()) if ms.size else nan,
        mean_ms=float(ms.mean()) if ms.size else nan,
        std_ms=float(ms.std(ddof=1)) if ms.size >= 2 else nan,
        converge_pct=100.0 * int(converged.sum()) / n_planned if n_planned else nan,
        planned_steps=n_planned,
        converged_steps=int(converged.sum()),
    )


@dataclass(frozen=True, slots=True)
class AlignedCase:
    """Truth and daemon records of one run in the daemon's ENU frame, ready for metrics and figures.

    ``grid_*``: truth sampled on the steady-state tick grid (metrics). ``dense_*``: truth at its logged
    rate inside the window (figures). ``tick_*``: the run log's ticks inside the window.
    """

    sysids: tuple[int, ...]
    grid_t_s: FloatArray
    grid_r_m: FloatArray  # (n, N)
    dense_t_s: FloatArray
    dense_uav_en_m: FloatArray  # (m, N, 2)
    dense_target_en_m: FloatArray  # (m, 2)
    dense_r_m: FloatArray  # (m, N)
    tick_t_s: FloatArray
    tick_target_truth_en_m: FloatArray  # (p, 2)
    tick_target_estimate_en_m: FloatArray  # (p, 2)
    tick_fused_en_m: FloatArray  # (p, 2)
    tick_wind_estimate_en_mps: FloatArray  # (p, 2)
    tick_status: tuple[str, ...]
    tick_solve_time_s: FloatArray
    wind_true_en_mps: FloatArray  # (2,)
    origin_offset_m: float


def _interp(t: FloatArray, tp: FloatArray, fp: FloatArray) -> FloatArray:
    out: FloatArray = np.interp(t, tp, fp, left=math.nan, right=math.nan)
    return out


def align(
    truth: TruthLog, run: RunLog, window: SteadyWindow, max_origin_offset_m: float = 1.0
) -> AlignedCase:
    """Put both logs in the daemon's ENU frame and cut the steady-state window.

    Truth is linearly interpolated to the requested instants (exact at logged instants); instants
    outside the truth log's span raise InsufficientDataError rather than extrapolate.
    """
    check = check_origins(truth.origin, run.origin, max_origin_offset_m)
    sysids = tuple(s for s in run.sysids if s in truth.aircraft) or tuple(sorted(truth.aircraft))
    if len(sysids) < 1 or truth.target.t_s.size < 2:
        raise InsufficientDataError("the truth log has no aircraft or no target records")
    tgt = truth.target
    # the target is on the ground plane of the truth frame (down = 0); keep its up in the daemon frame
    te, tn, tu = ned_to_enu(tgt.north_m, tgt.east_m, np.zeros_like(tgt.north_m), truth.origin, run.origin)
    uav_enu: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = []
    for sid in sysids:
        tr = truth.aircraft[sid]
        e, n, u = ned_to_enu(tr.north_m, tr.east_m, tr.down_m, truth.origin, run.origin)
        uav_enu.append((tr.t_s, e, n, u))

    def sample(t: FloatArray) -> tuple[FloatArray, FloatArray]:
        target = np.stack([_interp(t, tgt.t_s, c) for c in (te, tn, tu)], axis=-1)
        uav = np.stack(
            [np.stack([_interp(t, ts, e), _interp(t, ts, n), _interp(t, ts, u)], axis=-1)
             for ts, e, n, u in uav_enu],
            axis=1,
        )
        return uav, target

    grid = window.grid()
    grid_uav, grid_target = sample(grid)
    if not np.all(np.isfinite(grid_uav)) or not np.all(np.isfinite(grid_target)):
        raise InsufficientDataError(
            f"the truth log (to t = {truth.end_time_s:.1f} s) does not cover the window "
            f"[{window.start_s}, {window.end_s}) s"
        )
    dense_t = tgt.t_s[window.contains(tgt.t_s)]
    dense_uav, dense_target = sample(dense_t)
    keep = np.all(np.isfinite(dense_uav), axis=(1, 2))
    dense_t, dense_uav, dense_target = dense_t[keep], dense_uav[keep], dense_target[keep]

    ticks = run.ticks
    in_window = window.contains(ticks.t_s)
    tick_t = ticks.t_s[in_window]
    _, tick_truth = sample(tick_t)
    wind = truth.wind_ned_mps
    return AlignedCase(
        sysids=sysids,
        grid_t_s=grid,
        grid_r_m=distances_3d(grid_uav, grid_target),
        dense_t_s=dense_t,
        dense_uav_en_m=dense_uav[..., :2],
        dense_target_en_m=dense_target[..., :2],
        dense_r_m=distances_3d(dense_uav, dense_target),
        tick_t_s=tick_t,
        tick_target_truth_en_m=tick_truth[..., :2],
        tick_target_estimate_en_m=ticks.target_estimate_en_m[in_window],
        tick_fused_en_m=ticks.fused_target_en_m[in_window],
        tick_wind_estimate_en_mps=ticks.wind_estimate_en_mps[in_window],
        tick_status=tuple(s for s, keep_s in zip(ticks.status, in_window, strict=True) if keep_s),
        tick_solve_time_s=ticks.solve_time_s[in_window],
        wind_true_en_mps=np.array([wind[1], wind[0]], dtype=np.float64),
        origin_offset_m=check.distance_m,
    )


def case_metrics(
    case: AlignedCase, beta1: float = BETA1, beta2: float = BETA2, sample_period_s: float = 1.0
) -> tuple[TrackingMetrics, ComputeMetrics]:
    """Tables 3-5 and Table 2 values of one aligned run."""
    tracking = tracking_metrics(
        case.grid_r_m,
        case.tick_target_truth_en_m - case.tick_target_estimate_en_m,
        case.tick_fused_en_m - case.tick_target_truth_en_m,
        beta1,
        beta2,
    )
    return tracking, compute_metrics(case.tick_status, case.tick_solve_time_s, sample_period_s)


@dataclass(frozen=True, slots=True)
class Spread:
    """Mean and sample standard deviation of one value over Monte Carlo seeds (std NaN for 1 seed)."""

    mean: float
    std: float
    n: int


def summarise_seeds(rows: Sequence[Mapping[str, float]]) -> dict[str, Spread]:
    """Mean and spread of each named value over seeds (NaN values are left out of that value)."""
    if not rows:
        raise InsufficientDataError("no runs to summarise")
    out: dict[str, Spread] = {}
    for key in rows[0]:
        vals = np.array([r[key] for r in rows], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        out[key] = Spread(
            mean=float(vals.mean()) if vals.size else math.nan,
            std=float(vals.std(ddof=1)) if vals.size >= 2 else math.nan,
            n=int(vals.size),
        )
    return out

