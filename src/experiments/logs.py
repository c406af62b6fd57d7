"""Readers of the emulator's truth log and the daemon's run log (docs/INTERFACES.md sections 3 and 4).

Both are JSON Lines files whose first line is a ``meta`` object. The readers turn them into frozen
records of numpy arrays (one row per sample; ``NaN`` where the log has ``null``), so that the metrics
are pure functions of arrays. Frames are kept as logged: the truth log is NED about its origin, the
run log ENU (planner frame) about the daemon's origin; :mod:`experiments.frames` reconciles them.

A last line cut short (a process killed while writing) is ignored; any other malformed line raises
:class:`~experiments.errors.LogFormatError` naming the file and line.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from experiments.errors import LogFormatError

__all__ = [
    "AircraftTrack",
    "Detections",
    "Origin",
    "RunLog",
    "RunTicks",
    "TargetTrack",
    "TruthLog",
    "read_run_log",
    "read_truth_log",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Two samples closer than this are the same instant (the 10 Hz stream and the tick sample coincide).
_SAME_INSTANT_S = 1e-6


@dataclass(frozen=True, slots=True)
class Origin:
    """A local frame's origin: geodetic latitude and longitude [deg] and altitude AMSL [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def from_json(cls, obj: Any, where: str) -> Origin:
        try:
            return cls(float(obj["lat_deg"]), float(obj["lon_deg"]), float(obj["alt_m"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise LogFormatError(f"{where}: bad origin {obj!r}") from exc


@dataclass(frozen=True, slots=True)
class AircraftTrack:
    """One aircraft's true state (truth log, NED about the truth origin, MAVLink angles)."""

    sysid: int
    t_s: FloatArray
    north_m: FloatArray
    east_m: FloatArray
    down_m: FloatArray
    v_north_mps: FloatArray
    v_east_mps: FloatArray
    roll_rad: FloatArray
    yaw_rad: FloatArray
    airspeed_mps: FloatArray
    mode: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class TargetTrack:
    """The ground target's true state (truth log, NED; the target is on the ground plane, down = 0)."""

    t_s: FloatArray
    north_m: FloatArray
    east_m: FloatArray
    v_north_mps: FloatArray
    v_east_mps: FloatArray
    a_north_mps2: FloatArray
    a_east_mps2: FloatArray


@dataclass(frozen=True, slots=True)
class Detections:
    """Every camera detection the emulator sent (truth log, NED)."""

    t_s: FloatArray
    sysid: IntArray
    north_m: FloatArray
    east_m: FloatArray
    error_north_m: FloatArray
    error_east_m: FloatArray
    range_m: FloatArray


@dataclass(frozen=True, slots=True)
class TruthLog:
    """The emulator's truth log.

    Attributes:
        meta: the first line as logged.
        origin: the world origin.
        wind_ned_mps: (3,) constant wind, NED [m/s].
        aircraft: sysid -> track, time-sorted, duplicate instants removed.
        target: the target's track.
        detections: all detections, in log order.
    """

    meta: Mapping[str, Any]
    origin: Origin
    wind_ned_mps: FloatArray
    aircraft: Mapping[int, AircraftTrack]
    target: TargetTrack
    detections: Detections

    @property
    def end_time_s(self) -> float:
        """Latest time any record carries [s] (0 for an empty log)."""
        ends = [float(tr.t_s[-1]) for tr in self.aircraft.values() if tr.t_s.size]
        if self.target.t_s.size:
            ends.append(float(self.target.t_s[-1]))
        return max(ends, default=0.0)


@dataclass(frozen=True, slots=True)
class RunTicks:
    """Per-tick records of the run log as arrays (planner frame: ENU about the daemon origin).

    Shapes: n ticks, N aircraft. Null values are NaN (or False / "" for flags and strings).
    ``uav_states_en`` is (n, N, 4) with rows [east, north, psi, phi] ordered as ``RunLog.sysids``.
    """

    k: IntArray
    t_s: FloatArray
    engaged: BoolArray
    uav_states_en: FloatArray
    fused_target_en_m: FloatArray
    fused_cov_en_m2: FloatArray
    target_estimate_en_m: FloatArray
    wind_estimate_en_mps: FloatArray
    worst_case_accel_en_mps2: FloatArray
    status: tuple[str, ...]
    iterations: FloatArray
    attempts: FloatArray
    solve_time_s: FloatArray
    first_attempt_converged: BoolArray
    latency_s: FloatArray
    n_detections: IntArray
    #: per tick: the step reached a first-order stationary point (logs without the field: status
    #: "converged" or "stationary"); empty when built without it
    first_order_stationary: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __len__(self) -> int:
        return int(self.t_s.size)


@dataclass(frozen=True, slots=True)
class RunLog:
    """The daemon's run log: meta, ticks and events.

    Attributes:
        meta: the first meta record as logged (the run's origin and configured aircraft).
        params: the TrackingParams of the first planner flown (the first meta record that has them;
            a version-1 log's only meta record); empty if no planner was ever built.
        planners: every meta record that describes a planner, in log order: the daemon writes one
            before the first tick of each planner (first planner, team change, new parameters), with
            the ``team`` planned, the first tick ``k`` and ``t_s``, and the ``reason``.
    """

    meta: Mapping[str, Any]
    origin: Origin
    sysids: tuple[int, ...]
    planner: str
    params: Mapping[str, Any]
    ticks: RunTicks
    events: tuple[Mapping[str, Any], ...] = field(default=())
    planners: tuple[Mapping[str, Any], ...] = field(default=())


def _json_lines(path: Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """Yield (line number, object); a malformed *last* line is dropped (killed writer)."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise LogFormatError(f"cannot read {path}: {exc}") from exc
    last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            if i == last:
                return
            raise LogFormatError(f"{path}:{i + 1}: not JSON ({exc.msg})") from exc
        if not isinstance(obj, dict):
            raise LogFormatError(f"{path}:{i + 1}: a line must be a JSON object")
        yield i + 1, obj


def _num(value: Any) -> float:
    """A JSON number or null as float (null -> NaN)."""
    if value is None:
        return math.nan
    return float(value)


def _vector(value: Any, size: int) -> list[float]:
    if value is None:
        return [math.nan] * size
    values = [_num(v) for v in value]
    if len(values) != size:
        raise ValueError(f"expected {size} numbers, got {len(values)}")
    return values


def _sorted_unique(t: FloatArray) -> IntArray:
    """Indices that sort ``t`` and keep, of samples at the same instant, the last one logged."""
    order = np.argsort(t, kind="stable")
    ts = t[order]
    if ts.size == 0:
        return order.astype(np.int64)
    keep = np.ones(ts.size, dtype=bool)
    keep[:-1] = np.diff(ts) > _SAME_INSTANT_S
    return order[keep].astype(np.int64)


def _columns(rows: Sequence[dict[str, Any]], names: Sequence[str], where: str) -> dict[str, FloatArray]:
    try:
        return {n: np.array([_num(r[n]) for r in rows], dtype=np.float64) for n in names}
    except (KeyError, TypeError, ValueError) as exc:
        raise LogFormatError(f"{where}: missing or non-numeric field {exc}") from exc


def _read_meta(path: Path, lines: list[tuple[int, dict[str, Any]]]) -> dict[str, Any]:
    """The (first) meta object: the first line by INTERFACES.md; a writer that logs events before it
    knows the origin is accepted too. The daemon writes more meta records later (planner changes):
    see :func:`read_run_log`."""
    for _, obj in lines:
        if obj.get("kind") == "meta":
            return obj
    raise LogFormatError(f"{path}: no meta object (is the log empty, or did the run never tick?)")


def read_truth_log(path: str | Path) -> TruthLog:
    """Read an emulator truth log (INTERFACES.md section 3)."""
    path = Path(path)
    lines = list(_json_lines(path))
    meta = _read_meta(path, lines)
    origin = Origin.from_json(meta.get("origin"), f"{path}: meta")
    try:
        wind = np.array(_vector(meta.get("wind_ned_mps", [0.0, 0.0, 0.0]), 3), dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LogFormatError(f"{path}: meta.wind_ned_mps: {exc}") from exc
    by_sysid: dict[int, list[dict[str, Any]]] = {}
    target_rows: list[dict[str, Any]] = []
    detection_rows: list[dict[str, Any]] = []
    for lineno, obj in lines[1:]:
        kind = obj.get("kind")
        if kind == "aircraft":
            try:
                by_sysid.setdefault(int(obj["sysid"]), []).append(obj)
            except (KeyError, TypeError, ValueError) as exc:
                raise LogFormatError(f"{path}:{lineno}: aircraft record without sysid") from exc
        elif kind == "target":
            target_rows.append(obj)
        elif kind == "detection":
            detection_rows.append(obj)
    aircraft: dict[int, AircraftTrack] = {}
    for sysid, rows in sorted(by_sysid.items()):
        where = f"{path}: aircraft {sysid}"
        c = _columns(
            rows,
            ("t_s", "north_m", "east_m", "down_m", "v_north_mps", "v_east_mps", "roll_rad", "yaw_rad",
             "airspeed_mps"),
            where,
        )
        idx = _sorted_unique(c["t_s"])
        modes = tuple(str(rows[i].get("mode", "")) for i in idx)
        aircraft[sysid] = AircraftTrack(sysid=sysid, mode=modes, **{k: v[idx] for k, v in c.items()})
    c = _columns(
        target_rows,
        ("t_s", "north_m", "east_m", "v_north_mps", "v_east_mps", "a_north_mps2", "a_east_mps2"),
        f"{path}: target",
    )
    idx = _sorted_unique(c["t_s"])
    target = TargetTrack(**{k: v[idx] for k, v in c.items()})
    c = _columns(
        detection_rows,
        ("t_s", "sysid", "north_m", "east_m", "error_north_m", "error_east_m", "range_m"),
        f"{path}: detection",
    )
    detections = Detections(
        t_s=c["t_s"],
        sysid=c["sysid"].astype(np.int64),
        north_m=c["north_m"],
        east_m=c["east_m"],
        error_north_m=c["error_north_m"],
        error_east_m=c["error_east_m"],
        range_m=c["range_m"],
    )
    return TruthLog(meta=meta, origin=origin, wind_ned_mps=wind, aircraft=aircraft, target=target,
                    detections=detections)


def read_run_log(path: str | Path) -> RunLog:
    """Read a daemon run log (INTERFACES.md section 4)."""
    path = Path(path)
    lines = list(_json_lines(path))
    meta = _read_meta(path, lines)
    origin = Origin.from_json(meta.get("origin"), f"{path}: meta")
    try:
        sysids = tuple(int(s) for s in meta["sysids"])
    except (KeyError, TypeError, ValueError) as exc:
        raise LogFormatError(f"{path}: meta.sysids missing or not integers") from exc
    n = len(sysids)
    rows: list[dict[str, Any]] = []
    events: list[Mapping[str, Any]] = []
    planners: list[Mapping[str, Any]] = []
    for lineno, obj in lines:
        kind = obj.get("kind")
        if kind == "tick":
            rows.append(obj)
        elif kind == "event":
            events.append(obj)
        elif kind == "meta":
            if obj.get("sysids", meta["sysids"]) != meta["sysids"]:
                raise LogFormatError(f"{path}:{lineno}: a meta record with other sysids than the first")
            if obj.get("params") is not None:
                planners.append(obj)
    cols: dict[str, list[Any]] = {name: [] for name in RunTicks.__dataclass_fields__}
    for lineno, r in ((i, r) for i, r in enumerate(rows)):
        try:
            cols["k"].append(int(r.get("k", lineno)))
            cols["t_s"].append(_num(r["t_s"]))
            cols["engaged"].append(bool(r.get("engaged", False)))
            tick_ids = [int(s) for s in r.get("sysids", sysids)]
            states = r.get("uav_states") or []
            by_id = {sid: _vector(st, 4) for sid, st in zip(tick_ids, states, strict=False)}
            cols["uav_states_en"].append([by_id.get(sid, [math.nan] * 4) for sid in sysids])
            cols["fused_target_en_m"].append(_vector(r.get("fused_target_en_m"), 2))
            cov = r.get("fused_cov_en_m2")
            cols["fused_cov_en_m2"].append(
                [_vector(row, 2) for row in cov] if cov is not None else [[math.nan] * 2] * 2
            )
            cols["target_estimate_en_m"].append(_vector(r.get("target_estimate_en_m"), 2))
            cols["wind_estimate_en_mps"].append(_vector(r.get("wind_estimate_en_mps"), 2))
            cols["worst_case_accel_en_mps2"].append(_vector(r.get("worst_case_accel_en_mps2"), 2))
            cols["status"].append(str(r.get("status", "")))
            cols["iterations"].append(_num(r.get("iterations")))
            cols["attempts"].append(_num(r.get("attempts")))
            cols["solve_time_s"].append(_num(r.get("solve_time_s")))
            cols["first_attempt_converged"].append(bool(r.get("first_attempt_converged", False)))
            cols["first_order_stationary"].append(bool(r.get(
                "first_order_stationary", r.get("status") in ("converged", "stationary"))))
            cols["latency_s"].append(_num(r.get("latency_s")))
            cols["n_detections"].append(len(r.get("detections") or []))
        except (KeyError, TypeError, ValueError) as exc:
            raise LogFormatError(f"{path}: tick {lineno}: {exc!r}") from exc
    ticks = RunTicks(
        k=np.array(cols["k"], dtype=np.int64),
        t_s=np.array(cols["t_s"], dtype=np.float64),
        engaged=np.array(cols["engaged"], dtype=bool),
        uav_states_en=np.array(cols["uav_states_en"], dtype=np.float64).reshape(-1, n, 4),
        fused_target_en_m=np.array(cols["fused_target_en_m"], dtype=np.float64).reshape(-1, 2),
        fused_cov_en_m2=np.array(cols["fused_cov_en_m2"], dtype=np.float64).reshape(-1, 2, 2),
        target_estimate_en_m=np.array(cols["target_estimate_en_m"], dtype=np.float64).reshape(-1, 2),
        wind_estimate_en_mps=np.array(cols["wind_estimate_en_mps"], dtype=np.float64).reshape(-1, 2),
        worst_case_accel_en_mps2=np.array(cols["worst_case_accel_en_mps2"], dtype=np.float64).reshape(-1, 2),
        status=tuple(cols["status"]),
        iterations=np.array(cols["iterations"], dtype=np.float64),
        attempts=np.array(cols["attempts"], dtype=np.float64),
        solve_time_s=np.array(cols["solve_time_s"], dtype=np.float64),
        first_attempt_converged=np.array(cols["first_attempt_converged"], dtype=bool),
        latency_s=np.array(cols["latency_s"], dtype=np.float64),
        n_detections=np.array(cols["n_detections"], dtype=np.int64),
        first_order_stationary=np.array(cols["first_order_stationary"], dtype=bool),
    )
    return RunLog(
        meta=meta,
        origin=origin,
        sysids=sysids,
        planner=str(meta.get("planner", "")),
        params=dict(planners[0]["params"]) if planners else {},
        ticks=ticks,
        events=tuple(events),
        planners=tuple(planners),
    )
