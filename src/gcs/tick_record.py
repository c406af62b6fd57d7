"""The record of one tick: what the tracker measured, planned and commanded at tick k, as one immutable
value, and its two serialisations: the run log's ``tick`` line (docs/INTERFACES.md section 4) and the
payloads of the per-tick MQTT topics (docs/MQTT.md, which documents :data:`TICK_TOPIC_FIELDS`).

:meth:`gcs.tracker.TrackerCore.finish_tick` builds the record once, with everything the shell knows
about the tick passed in (its trigger, the clock offsets, whether its planner was still building);
only the latency, measured by the shell when the first command went out, is added afterwards, with
:func:`dataclasses.replace`. :func:`tick_payloads` takes the run-log form of a record, live (numpy
arrays) or read back from a run log (lists, ``None`` for non-finite numbers), so the MQTT bridge, the
live view and the replay of a recorded run all show the same numbers.

Frames: planner frame, East-North about the daemon's origin [m]; angles in the paper's convention
(psi from East, counter-clockwise; phi positive left), except ``roll_cmd_mav_rad`` (MAVLink: positive
right wing down), what goes on the wire.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from gcs import frames
from gcs.detections import DetectionView
from gcs.recorder import jsonable

__all__ = [
    "AIRCRAFT_FIELDS",
    "DETECTION_FIELDS",
    "TICK_TOPICS",
    "TICK_TOPIC_FIELDS",
    "TickRecord",
    "tick_payloads",
]

FloatArray = NDArray[np.float64]

#: the per-tick topics, in publishing order.
TICK_TOPICS = ("state", "plan", "wind", "metrics")
#: the fields of each per-tick topic's payload, in order (the MQTT bridge adds ``"v"``): the schema
#: docs/MQTT.md documents.
TICK_TOPIC_FIELDS: Mapping[str, tuple[str, ...]] = {
    "state": (
        "k",
        "t_s",
        "phase",
        "aircraft",
        "target_estimate_en_m",
        "target_velocity_en_mps",
        "fused_target_en_m",
        "fused_cov_en_m2",
        "detections",
    ),
    "plan": (
        "k",
        "t_s",
        "status",
        "sysids",
        "roll_cmd_mav_rad",
        "worst_case_accel_en_mps2",
        "planned_paths_en_m",
        "worst_case_target_path_en_m",
    ),
    "wind": ("k", "t_s", "wind_estimate_en_mps"),
    "metrics": ("k", "t_s", "solve_time_s", "latency_s", "iterations", "attempts"),
}
#: the fields of each entry of ``state.aircraft``.
AIRCRAFT_FIELDS = ("sysid", "east_m", "north_m", "psi_rad", "phi_rad", "commanded")
#: the fields of each entry of ``state.detections`` (and of the run log's ``detections``).
DETECTION_FIELDS = ("sysid", "east_m", "north_m", "cov_en_m2", "age_s", "source")


@dataclass(frozen=True, slots=True)
class TickRecord:
    """Tick k (at ``t_s`` on the reference timeline [s]) as the tracker saw and decided it: built once
    (its arrays are the tracker's and the planner's results of the tick, which nothing writes after).

    Attributes:
        k, t_s: the tick and its instant k T_s [s].
        phase: the engagement phase after the tick (``idle``, ``engaged``, ``latched``).
        sysids: the aircraft planned for (the measurement's order); empty when nothing was planned.
        commanded_sysids: those a roll command went to.
        uav_states: per planned aircraft its eq. (8) output (east [m], north [m], psi [rad], phi [rad]).
        detections: the fresh camera geolocations of the tick, each with its eq. (6) covariance.
        fused_target_en_m, fused_cov_en_m2: their eq. (7) fusion [m], [m^2] (None: target not seen).
        target_measured: False when no detection belongs to the tick's period and the target output is
            the previous plan's prediction (gcs.tracker.TrackerCore.gap_fill_target).
        state_estimate: x_hat_{k|k} of the planner ([uav_1 .. uav_N (e, n, psi, phi), target (e, n,
            ve, vn)]), None without a plan.
        wind_estimate_en_mps, worst_case_accel_en_mps2: the planner's wind estimate and worst-case
            target acceleration d* (East-North).
        predicted_states: x_{k:k+K|k}, one row per step, as ``state_estimate``.
        roll_cmd_mav_rad: the commands sent, in ``sysids`` order, when every planned aircraft was
            commanded (else None).
        status: the PlanStatus value, or ``no_measurement`` (nothing to plan) or ``planner_building``
            (its planner was not loaded yet).
        iterations, attempts, solve_time_s, first_attempt_converged, first_order_stationary,
            verified_minmax: the solver's statistics (0 / False without a plan).
        evasive_accel_source: where the d* sent to an evasive target comes from: the PlanStatus value
            of its plan, ``held`` (none this tick: the last one again), None (nothing sent).
        latency_s: wall time from the tick's trigger to its first command sent [s], None if none.
        tick_trigger: ``telemetry`` (every aircraft reported the instant) or ``wall`` (some lagged).
        clock_offsets_ms: (sysid, boot-clock offset [ms]) of each aircraft whose offset is known.
    """

    k: int
    t_s: float
    phase: str
    sysids: tuple[int, ...]
    commanded_sysids: tuple[int, ...]
    uav_states: tuple[tuple[float, ...], ...]
    detections: tuple[DetectionView, ...]
    fused_target_en_m: FloatArray | None
    target_measured: bool
    fused_cov_en_m2: FloatArray | None
    state_estimate: FloatArray | None
    wind_estimate_en_mps: FloatArray | None
    worst_case_accel_en_mps2: FloatArray | None
    predicted_states: FloatArray | None
    roll_cmd_mav_rad: tuple[float, ...] | None
    status: str
    iterations: int
    attempts: int
    solve_time_s: float
    first_attempt_converged: bool
    first_order_stationary: bool
    verified_minmax: bool
    evasive_accel_source: str | None
    latency_s: float | None
    tick_trigger: str
    clock_offsets_ms: tuple[tuple[int, int], ...]

    @property
    def engaged(self) -> bool:
        """Some aircraft was commanded at this tick."""
        return bool(self.commanded_sysids)

    @property
    def target_estimate_en_m(self) -> FloatArray | None:
        """The target's position in ``state_estimate`` [m]."""
        n, est = len(self.sysids), self.state_estimate
        return None if est is None or len(est) < 4 * n + 2 else est[4 * n : 4 * n + 2]

    @property
    def roll_cmd_paper_rad(self) -> list[float] | None:
        """``roll_cmd_mav_rad`` in the paper's convention."""
        roll = self.roll_cmd_mav_rad
        return None if roll is None else [frames.paper_roll_from_mav(r) for r in roll]

    def log_fields(self) -> dict[str, Any]:
        """The run log's ``tick`` record (docs/INTERFACES.md section 4; its keys, their order and
        values are what experiments.logs reads), numpy arrays as they are: ``gcs.recorder.RunLog``
        writes it as one JSON line."""
        return {
            "kind": "tick",
            "k": self.k,
            "t_s": self.t_s,
            "engaged": self.engaged,
            "phase": self.phase,
            "sysids": list(self.sysids),
            "commanded_sysids": list(self.commanded_sysids),
            "uav_states": [list(row) for row in self.uav_states],
            "detections": [
                {
                    "sysid": d.sysid,
                    "east_m": d.east_m,
                    "north_m": d.north_m,
                    "cov_en_m2": d.cov_en_m2,
                    "age_s": d.age_s,
                    "source": d.source,
                }
                for d in self.detections
            ],
            "fused_target_en_m": self.fused_target_en_m,
            "target_measured": self.target_measured,
            "fused_cov_en_m2": self.fused_cov_en_m2,
            "state_estimate": self.state_estimate,
            "target_estimate_en_m": self.target_estimate_en_m,
            "wind_estimate_en_mps": self.wind_estimate_en_mps,
            "worst_case_accel_en_mps2": self.worst_case_accel_en_mps2,
            # x_{k:k+K|k}: the planned aircraft paths and the target's path under the worst case d*
            "predicted_states": self.predicted_states,
            "roll_cmd_paper_rad": self.roll_cmd_paper_rad,
            "roll_cmd_mav_rad": None if self.roll_cmd_mav_rad is None else list(self.roll_cmd_mav_rad),
            "status": self.status,
            "iterations": self.iterations,
            "attempts": self.attempts,
            "solve_time_s": self.solve_time_s,
            "first_attempt_converged": self.first_attempt_converged,
            "first_order_stationary": self.first_order_stationary,
            "verified_minmax": self.verified_minmax,
            "evasive_accel_source": self.evasive_accel_source,
            "latency_s": self.latency_s,
            "tick_trigger": self.tick_trigger,
            "clock_offsets_ms": {str(s): offset for s, offset in self.clock_offsets_ms},
        }

    def payloads(self) -> dict[str, dict[str, Any]]:
        """The payloads of the per-tick MQTT topics (:func:`tick_payloads`)."""
        return tick_payloads(self.log_fields())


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
    """The ``state``, ``plan``, ``wind`` and ``metrics`` payloads (:data:`TICK_TOPIC_FIELDS`,
    JSON-ready) of a tick record in its run-log form (:meth:`TickRecord.log_fields`, or a line read
    back from a run log).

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
                dict(zip(AIRCRAFT_FIELDS, (s, x[0], x[1], x[2], x[3], s in commanded), strict=True))
                for s, x in zip(sysids, rec.get("uav_states") or [], strict=True)
            ],
            "target_estimate_en_m": rec.get("target_estimate_en_m"),
            "target_velocity_en_mps": velocity,
            "fused_target_en_m": rec.get("fused_target_en_m"),
            "fused_cov_en_m2": rec.get("fused_cov_en_m2"),
            "detections": [{k: d.get(k) for k in DETECTION_FIELDS} for d in rec.get("detections") or []],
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
