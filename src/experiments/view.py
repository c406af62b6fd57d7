"""``experiments view RUN_DIR``: the operator's view (gcs.web) of a recorded run, with the emulator's truth.

The run folder holds the daemon's run log and the emulator's truth log (:class:`~experiments.commands.
CasePaths`). The truth is put in the run log's frame (ENU about the daemon's origin, through
:func:`experiments.frames.ned_to_enu`) and sampled at the run's ticks: the true target (position and
velocity), the true wind and each aircraft's true position go to the page beside the estimates.
"""

from __future__ import annotations

import asyncio
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from experiments.commands import CasePaths
from experiments.errors import LogFormatError
from experiments.frames import ned_to_enu
from experiments.logs import FloatArray, RunLog, TruthLog, read_run_log, read_truth_log

__all__ = ["truth_samples", "view_run_folder"]


def _at(t_s: FloatArray, t: FloatArray, values: FloatArray) -> FloatArray:
    """``values`` (sampled at ``t``) linearly interpolated at ``t_s``; NaN outside the samples."""
    if t.size == 0:
        return np.full(t_s.shape, math.nan)
    return np.asarray(np.interp(t_s, t, values, left=math.nan, right=math.nan), dtype=np.float64)


def _pair(a: float, b: float) -> list[float] | None:
    return [a, b] if math.isfinite(a) and math.isfinite(b) else None


def truth_samples(truth: TruthLog, run: RunLog) -> list[dict[str, Any]]:
    """One truth sample per run tick, in the run log's frame (gcs.web.replay documents the shape)."""
    t_s = run.ticks.t_s[np.isfinite(run.ticks.t_s)]
    tg = truth.target
    e, n, _ = ned_to_enu(tg.north_m, tg.east_m, np.zeros_like(tg.north_m), truth.origin, run.origin)
    target_e, target_n = _at(t_s, tg.t_s, e), _at(t_s, tg.t_s, n)
    vel_e, vel_n = _at(t_s, tg.t_s, tg.v_east_mps), _at(t_s, tg.t_s, tg.v_north_mps)
    wind_n, wind_e = float(truth.wind_ned_mps[0]), float(truth.wind_ned_mps[1])
    aircraft = []
    for sysid, track in truth.aircraft.items():
        ae, an, _ = ned_to_enu(track.north_m, track.east_m, track.down_m, truth.origin, run.origin)
        aircraft.append((sysid, _at(t_s, track.t_s, ae), _at(t_s, track.t_s, an)))
    out = []
    for i, t in enumerate(t_s):
        out.append({
            "t_s": float(t),
            "target_en_m": _pair(float(target_e[i]), float(target_n[i])),
            "target_velocity_en_mps": _pair(float(vel_e[i]), float(vel_n[i])),
            "wind_en_mps": [wind_e, wind_n],
            "aircraft": [
                {"sysid": s, "east_m": float(ae[i]), "north_m": float(an[i])}
                for s, ae, an in aircraft
                if math.isfinite(ae[i]) and math.isfinite(an[i])
            ],
        })
    return out


def view_run_folder(folder: Path, host: str, port: int, with_truth: bool = True) -> int:
    """Serve the view of a run folder until Ctrl-C (exit status)."""
    from gcs.web.replay import read_replay, serve_replay

    paths = CasePaths(folder)
    if not paths.run_log.is_file():
        raise LogFormatError(f"{paths.run_log} does not exist (is {folder} a run folder?)")
    samples = None
    if with_truth and paths.truth_log.is_file():
        samples = truth_samples(read_truth_log(paths.truth_log), read_run_log(paths.run_log))
    doc = read_replay(paths.run_log, samples)
    try:
        asyncio.run(serve_replay(doc, f"{folder.name}{' (with truth)' if samples else ''}", host, port))
    except KeyboardInterrupt:
        return 0
    except OSError as exc:
        print(f"experiments: cannot serve the view: {exc}", file=sys.stderr)
        return 1
    return 0
