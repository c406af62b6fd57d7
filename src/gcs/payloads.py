"""What the daemon publishes about each tick: one builder for the MQTT topics and the live view.

:func:`tick_payloads` turns a tick record (:meth:`gcs.tracker.TrackerCore.finish_tick`, as written
to the run log, docs/INTERFACES.md section 4) into the payloads of the ``state``, ``plan``, ``wind``
and ``metrics`` topics. It accepts the live record (numpy arrays) and a record read back from a run
log (lists, ``None`` for non-finite numbers) alike, so the MQTT bridge, the live view and the replay
of a recorded run all show the same numbers. Frames: planner frame, East-North about the daemon's
origin [m]; angles in the paper's convention (psi from East, counter-clockwise; phi positive left).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

from gcs.recorder import jsonable

__all__ = ["TOPICS", "tick_payloads"]

#: the per-tick topics, in publishing order.
TOPICS = ("state", "plan", "wind", "metrics")


def _paths(predicted: Any, n: int) -> tuple[list[Any] | None, list[Any] | None]:
    """Per aircraft its planned path [[e, n], ...] over the horizon, and the worst-case target path,
    from the predicted states x_{k:k+K|k} (rows [uav_1 .. uav_N (e, n, psi, phi), target (e, n, ve,
    vn)])."""
    if not isinstance(predicted, list) or not predicted:
        return None, None
    if any(not isinstance(row, list) or len(row) < 4 * n + 2 for row in predicted):
        return None, None
    aircraft = [[[row[4 * j], row[4 * j + 1]] for row in predicted] for j in range(n)]
    target = [[row[4 * n], row[4 * n + 1]] for row in predicted]
    return aircraft, target


def tick_payloads(record: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The ``state``, ``plan``, ``wind`` and ``metrics`` payloads of one tick record (JSON-ready).

    Fields beyond the original schema v1 (all additive): ``state.phase``, ``state.aircraft[].commanded``,
    ``state.target_velocity_en_mps`` (the MHE estimate), ``state.detections`` (each camera's
    geolocation with its eq. (6) covariance); ``plan.planned_paths_en_m`` (per aircraft, its predicted
    positions over the horizon K) and ``plan.worst_case_target_path_en_m`` (the target's predicted path
    under the worst-case input d*), both null when the planner gives no prediction.
    """
    rec = cast(dict[str, Any], jsonable(dict(record)))  # one pass: numpy arrays -> lists, NaN -> None
    sysids: Sequence[int] = rec.get("sysids") or []
    n = len(sysids)
    commanded = set(rec.get("commanded_sysids") or [])
    estimate = rec.get("state_estimate")
    velocity = (
        estimate[4 * n + 2 : 4 * n + 4] if isinstance(estimate, list) and len(estimate) >= 4 * n + 4 else None
    )
    planned, worst = _paths(rec.get("predicted_states"), n)
    base = {"k": rec["k"], "t_s": rec["t_s"]}
    return {
        "state": {
            **base,
            "phase": rec.get("phase"),
            "aircraft": [
                {
                    "sysid": s,
                    "east_m": x[0],
                    "north_m": x[1],
                    "psi_rad": x[2],
                    "phi_rad": x[3],
                    "commanded": s in commanded,
                }
                for s, x in zip(sysids, rec.get("uav_states") or [], strict=True)
            ],
            "target_estimate_en_m": rec.get("target_estimate_en_m"),
            "target_velocity_en_mps": velocity,
            "fused_target_en_m": rec.get("fused_target_en_m"),
            "fused_cov_en_m2": rec.get("fused_cov_en_m2"),
            "detections": [
                {k: d.get(k) for k in ("sysid", "east_m", "north_m", "cov_en_m2", "age_s", "source")}
                for d in rec.get("detections") or []
            ],
        },
        "plan": {
            **base,
            "status": rec.get("status"),
            "sysids": list(sysids),
            "roll_cmd_mav_rad": rec.get("roll_cmd_mav_rad"),
            "worst_case_accel_en_mps2": rec.get("worst_case_accel_en_mps2"),
            "planned_paths_en_m": planned,
            "worst_case_target_path_en_m": worst,
        },
        "wind": {**base, "wind_estimate_en_mps": rec.get("wind_estimate_en_mps")},
        "metrics": {
            **base,
            "solve_time_s": rec.get("solve_time_s"),
            "latency_s": rec.get("latency_s"),
            "iterations": rec.get("iterations"),
            "attempts": rec.get("attempts"),
        },
    }
