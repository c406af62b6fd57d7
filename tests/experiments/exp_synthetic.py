"""Synthetic truth and run logs with known answers (INTERFACES.md s.3-4 formats) for the metric tests.

The scene is given as functions of time in ENU about the emulator origin; the writer converts to the
truth log's NED and, for the run log, to ENU about a (possibly shifted) daemon origin with pymap3d, so
tests exercise the frame handling against an independent conversion.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d

Vec2 = tuple[float, float]
ORIGIN = {"lat_deg": 35.7185, "lon_deg": -120.7623, "alt_m": 250.0}


@dataclass
class Scene:
    """Everything as functions of t [s], ENU about ORIGIN."""

    target_en: Callable[[float], Vec2]
    uav_en: list[Callable[[float], Vec2]]
    altitudes_m: list[float] = field(default_factory=lambda: [40.0, 45.0])
    estimate_offset_en: Callable[[float], Vec2] = lambda t: (0.0, 0.0)
    fused_offset_en: Callable[[float], Vec2] = lambda t: (0.0, 0.0)
    wind_en_mps: Vec2 = (0.0, 0.0)
    wind_estimate_en: Callable[[float], Vec2] = lambda t: (0.0, 0.0)
    solve_time_s: Callable[[int], float] = lambda k: 0.05
    status: Callable[[int], str] = lambda k: "converged"
    duration_s: float = 40.0
    truth_rate_hz: float = 10.0
    daemon_origin_shift_en_m: Vec2 = (0.0, 0.0)


def _daemon_origin(shift: Vec2) -> dict[str, float]:
    lat, lon, alt = pymap3d.enu2geodetic(shift[0], shift[1], 0.0, ORIGIN["lat_deg"], ORIGIN["lon_deg"],
                                         ORIGIN["alt_m"])
    return {"lat_deg": float(lat), "lon_deg": float(lon), "alt_m": float(alt)}


def write_logs(scene: Scene, folder: Path) -> tuple[Path, Path]:
    """Write truth.jsonl and run.jsonl for ``scene``; returns their paths."""
    truth_path = folder / "truth.jsonl"
    run_path = folder / "run.jsonl"
    n = len(scene.uav_en)
    sysids = list(range(1, n + 1))
    wind = scene.wind_en_mps
    lines = [json.dumps({
        "kind": "meta", "version": 1, "origin": ORIGIN, "n_aircraft": n,
        "wind_ned_mps": [wind[1], wind[0], 0.0], "gusts": False, "target_behaviour": "synthetic",
        "seed": 0, "airframe": "kinematic", "lockstep": True, "roll_time_constant_s": 0.5,
    })]
    steps = round(scene.duration_s * scene.truth_rate_hz)
    times = [i / scene.truth_rate_hz for i in range(steps + 1)]
    # the tick samples repeat the 10 Hz instants (as the emulator does "at ticks")
    times += [float(k) for k in range(math.floor(scene.duration_s) + 1)]
    for t in times:
        te, tn = scene.target_en(t)
        lines.append(json.dumps({"kind": "target", "t_s": t, "north_m": tn, "east_m": te, "v_north_mps": 0.0,
                                 "v_east_mps": 0.0, "a_north_mps2": 0.0, "a_east_mps2": 0.0}))
        for j, f in enumerate(scene.uav_en):
            e, nn = f(t)
            lines.append(json.dumps({
                "kind": "aircraft", "t_s": t, "sysid": j + 1, "north_m": nn, "east_m": e,
                "down_m": -scene.altitudes_m[j], "v_north_mps": 0.0, "v_east_mps": 15.0, "v_down_mps": 0.0,
                "roll_rad": 0.0, "pitch_rad": 0.0, "yaw_rad": 0.0, "airspeed_mps": 15.0, "mode": "GUIDED",
            }))
    truth_path.write_text("\n".join(lines) + "\n", encoding="utf-8")

    d_origin = _daemon_origin(scene.daemon_origin_shift_en_m)

    def to_daemon(e: float, nn: float, u: float = 0.0) -> tuple[float, float, float]:
        lat, lon, alt = pymap3d.enu2geodetic(e, nn, u, ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"])
        ee, nd, ud = pymap3d.geodetic2enu(lat, lon, alt, d_origin["lat_deg"], d_origin["lon_deg"],
                                          d_origin["alt_m"])
        return float(ee), float(nd), float(ud)

    run = [json.dumps({"kind": "meta", "version": 1, "origin": d_origin, "sysids": sysids,
                       "planner": "minmax", "params": {"beta1": 0.04, "beta2": 0.002}})]
    for k in range(math.floor(scene.duration_s) + 1):
        t = float(k)
        te, tn = scene.target_en(t)
        oe, on = scene.estimate_offset_en(t)
        fe, fn = scene.fused_offset_en(t)
        est = to_daemon(te + oe, tn + on)
        fused = to_daemon(te + fe, tn + fn)
        states = []
        for f in scene.uav_en:
            e, nn = f(t)
            de, dn, _ = to_daemon(e, nn)
            states.append([de, dn, 0.0, 0.0])
        run.append(json.dumps({
            "kind": "tick", "k": k, "t_s": t, "engaged": True, "sysids": sysids, "uav_states": states,
            "detections": [{"sysid": 1, "east_m": fused[0], "north_m": fused[1],
                            "cov_en_m2": [[4.0, 0.0], [0.0, 4.0]], "age_s": 0.0}],
            "fused_target_en_m": [fused[0], fused[1]], "fused_cov_en_m2": [[4.0, 0.0], [0.0, 4.0]],
            "state_estimate": None, "target_estimate_en_m": [est[0], est[1]],
            "wind_estimate_en_mps": list(scene.wind_estimate_en(t)), "worst_case_accel_en_mps2": [0.0, 0.0],
            "roll_cmd_paper_rad": [0.0] * n, "roll_cmd_mav_rad": [0.0] * n, "status": scene.status(k),
            "iterations": 10, "attempts": 1, "solve_time_s": scene.solve_time_s(k),
            "first_attempt_converged": True, "latency_s": 0.01,
        }))
        if k == 3:
            run.append(json.dumps({"kind": "event", "t_s": t, "wall_time": 0.0, "level": "info",
                                   "what": "engaged"}))
    run_path.write_text("\n".join(run) + "\n", encoding="utf-8")
    return truth_path, run_path


def radial_offsets(r_of_t: Callable[[float], float], h: float, direction: Vec2) -> Callable[[float], Vec2]:
    """Horizontal offset of length sqrt(r^2 - h^2) along ``direction`` so the 3-D distance is r(t)."""
    def f(t: float) -> Vec2:
        d = math.sqrt(max(r_of_t(t) ** 2 - h * h, 0.0))
        return (d * direction[0], d * direction[1])
    return f


def moving_with(target: Callable[[float], Vec2], offset: Callable[[float], Vec2]) -> Callable[[float], Vec2]:
    def f(t: float) -> Vec2:
        a, b = target(t), offset(t)
        return (a[0] + b[0], a[1] + b[1])
    return f


def planner_stage_cost(r1: float, r2: float) -> float:
    """g(x) by the planner's own implementation (planner.cost.stage_cost): a second implementation."""
    from planner.cost import stage_cost
    from planner.params import TrackingParams

    params = TrackingParams()
    x = np.zeros(12)
    x[0] = math.sqrt(r1 * r1 - 40.0**2)
    x[4] = math.sqrt(r2 * r2 - 45.0**2)
    return float(stage_cost(x, params))
