"""The paper's per-case figures (Figures 1-9) as PNG files, drawn with matplotlib's Agg canvas.

For each case: the trajectories with start 'o' and end 'x' marks (Figures 1, 4, 7); the 3-D distances
r_1, r_2 with min(r_1, r_2) and the stage cost g(x) (Figures 2, 5, 8); the wind estimate against the
truth (Figures 3, 6, 9). Figures are built on :class:`matplotlib.figure.Figure` objects (no pyplot
global state), so they can be drawn from any thread.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from experiments.metrics import BETA1, BETA2, AlignedCase, stage_cost

__all__ = ["FIGURE_NAMES", "draw_case_figures"]

FIGURE_NAMES = ("trajectories.png", "distances.png", "wind.png")
_STYLES = (("tab:blue", "--"), ("tab:red", ":"), ("tab:green", "-."), ("tab:purple", "--"))


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def _style(j: int) -> tuple[str, str]:
    return _STYLES[j % len(_STYLES)]


def draw_trajectories(case: AlignedCase, title: str, path: Path) -> Path:
    fig = Figure(figsize=(7.0, 5.5), layout="constrained")
    ax = fig.add_subplot()
    tgt = case.dense_target_en_m
    ax.plot(tgt[:, 0], tgt[:, 1], color="black", lw=1.6, label=r"$\mathcal{T}$ (target)")
    ax.plot(tgt[0, 0], tgt[0, 1], "o", color="black", mfc="none", ms=8)
    ax.plot(tgt[-1, 0], tgt[-1, 1], "x", color="black", ms=9, mew=2)
    for j, sid in enumerate(case.sysids):
        color, ls = _style(j)
        p = case.dense_uav_en_m[:, j, :]
        ax.plot(p[:, 0], p[:, 1], color=color, ls=ls, lw=1.0, label=rf"$\mathcal{{A}}_{j + 1}$ (sysid {sid})")
        ax.plot(p[0, 0], p[0, 1], "o", color=color, mfc="none", ms=8)
        ax.plot(p[-1, 0], p[-1, 1], "x", color=color, ms=9, mew=2)
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{title}\ntrajectories over the steady state ('o' start, 'x' end)", fontsize=10)
    return _save(fig, path)


def draw_distances(case: AlignedCase, title: str, path: Path) -> Path:
    fig = Figure(figsize=(8.0, 5.5), layout="constrained")
    ax_r, ax_g = fig.subplots(2, 1, sharex=True)
    t = case.dense_t_s - case.grid_t_s[0]
    r = case.dense_r_m
    for j in range(r.shape[1]):
        color, ls = _style(j)
        ax_r.plot(t, r[:, j], color=color, ls=ls, lw=1.0, label=f"$r_{j + 1}$")
    ax_r.plot(t, r.min(axis=1), color="black", lw=1.5, label=r"$\min\{r_1, r_2\}$")
    ax_r.set_ylabel("3-D distance [m]")
    ax_r.grid(True, alpha=0.3)
    ax_r.legend(loc="upper right", fontsize=8, ncol=3)
    ax_r.set_title(f"{title}\ndistances $r_j$ and stage cost $g(x)$ (eq. 9)", fontsize=10)
    ax_g.plot(t, stage_cost(r, BETA1, BETA2), color="black", lw=1.0)
    ax_g.set_ylabel(r"$g(x)$ [m$^2$]")
    ax_g.set_xlabel("time in the steady state [s]")
    ax_g.grid(True, alpha=0.3)
    return _save(fig, path)


def draw_wind(case: AlignedCase, title: str, path: Path) -> Path:
    fig = Figure(figsize=(8.0, 5.0), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    t = case.tick_t_s - case.grid_t_s[0]
    for i, (ax, axis_name) in enumerate(zip(axes, ("x (East)", "y (North)"), strict=True)):
        est = case.tick_wind_estimate_en_mps[:, i]
        ax.plot(t, est, color="tab:blue", lw=1.2, label="estimate $\\hat w$")
        ax.axhline(float(case.wind_true_en_mps[i]), color="black", ls="--", lw=1.0, label="truth $w$")
        ax.set_ylabel(f"wind {axis_name} [m/s]")
        ax.grid(True, alpha=0.3)
        if not np.any(np.isfinite(est)):
            ax.text(0.5, 0.5, "no wind estimate in the run log", transform=ax.transAxes, ha="center")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"{title}\nwind estimate against the truth", fontsize=10)
    axes[1].set_xlabel("time in the steady state [s]")
    return _save(fig, path)


def draw_case_figures(case: AlignedCase, title: str, folder: Path) -> tuple[Path, ...]:
    """Draw the three figures of one case into ``folder``; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    names = dict(zip(("traj", "dist", "wind"), FIGURE_NAMES, strict=True))
    return (
        draw_trajectories(case, title, folder / names["traj"]),
        draw_distances(case, title, folder / names["dist"]),
        draw_wind(case, title, folder / names["wind"]),
    )
