"""The emulator's truth log (docs/INTERFACES.md section 3): JSON Lines, one object per line.

First a ``meta`` line, then ``aircraft`` and ``target`` records at 10 Hz (and at control ticks) and a
``detection`` record for every detection sent. Frames: NED about the origin [m, m/s], MAVLink angle
conventions [rad]. The file is flushed at least once per wall second and on close.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import IO, Any

from autopilot_sim.errors import TruthLogError
from autopilot_sim.messages import AircraftState, Detection, TargetState
from autopilot_sim.navigation import NavigationPose

__all__ = ["TRUTH_LOG_VERSION", "TruthLog", "TruthLogError"]

TRUTH_LOG_VERSION = 1
_FLUSH_PERIOD_S = 1.0


def _r(x: float, nd: int = 4) -> float:
    return round(x, nd)


class TruthLog:
    """Writer of one run's truth log.

    Args:
        path: file to create (parent directories are created; an existing file is replaced).
        meta: the ``meta`` fields besides ``kind`` and ``version`` (origin, n_aircraft, ...).
    """

    def __init__(self, path: Path, meta: dict[str, Any]) -> None:
        self.path = path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._f: IO[str] | None = path.open("w", encoding="utf-8")
        except OSError as exc:
            raise TruthLogError(f"cannot create truth log {path}: {exc.strerror or exc}") from exc
        self._last_flush = time.monotonic()
        self.records = 0
        self._write({"kind": "meta", "version": TRUTH_LOG_VERSION, **meta})
        self.flush()

    def _write(self, obj: dict[str, Any]) -> None:
        if self._f is None:
            return
        try:
            self._f.write(json.dumps(obj, separators=(",", ":"), allow_nan=True))
            self._f.write("\n")
        except OSError as exc:
            raise TruthLogError(f"cannot write truth log {self.path}: {exc.strerror or exc}") from exc
        self.records += 1
        now = time.monotonic()
        if now - self._last_flush >= _FLUSH_PERIOD_S:
            self.flush()

    def aircraft(
        self, t_s: float, sysid: int, s: AircraftState, mode: str, nav: NavigationPose | None = None
    ) -> None:
        """An ``aircraft`` record: the true state and, if given, the pose its navigation reported.

        ``nav`` adds ``nav_north_m``, ``nav_east_m``, ``nav_down_m``, ``nav_roll_rad``,
        ``nav_pitch_rad``, ``nav_yaw_rad`` (what ATTITUDE / GLOBAL_POSITION_INT carried at ``t_s``).
        """
        record: dict[str, Any] = {
            "kind": "aircraft",
            "t_s": _r(t_s, 3),
            "sysid": sysid,
            "north_m": _r(s.north_m),
            "east_m": _r(s.east_m),
            "down_m": _r(s.down_m),
            "v_north_mps": _r(s.v_north_mps),
            "v_east_mps": _r(s.v_east_mps),
            "v_down_mps": _r(s.v_down_mps),
            "roll_rad": _r(s.roll_rad, 6),
            "pitch_rad": _r(s.pitch_rad, 6),
            "yaw_rad": _r(s.yaw_rad, 6),
            "airspeed_mps": _r(s.airspeed_mps),
            "mode": mode,
        }
        if nav is not None:
            record["nav_north_m"] = _r(nav.north_m)
            record["nav_east_m"] = _r(nav.east_m)
            record["nav_down_m"] = _r(nav.down_m)
            record["nav_roll_rad"] = _r(nav.roll_rad, 6)
            record["nav_pitch_rad"] = _r(nav.pitch_rad, 6)
            record["nav_yaw_rad"] = _r(nav.yaw_rad, 6)
        self._write(record)

    def target(self, t_s: float, s: TargetState) -> None:
        self._write(
            {
                "kind": "target",
                "t_s": _r(t_s, 3),
                "north_m": _r(s.north_m),
                "east_m": _r(s.east_m),
                "v_north_mps": _r(s.v_north_mps),
                "v_east_mps": _r(s.v_east_mps),
                "a_north_mps2": _r(s.a_north_mps2),
                "a_east_mps2": _r(s.a_east_mps2),
            }
        )

    def detection(self, t_s: float, sysid: int, d: Detection) -> None:
        self._write(
            {
                "kind": "detection",
                "t_s": _r(t_s, 3),
                "sysid": sysid,
                "north_m": _r(d.north_m),
                "east_m": _r(d.east_m),
                "error_north_m": _r(d.error_north_m),
                "error_east_m": _r(d.error_east_m),
                "range_m": _r(d.range_m),
            }
        )

    def event(self, t_s: float, what: str, **fields: Any) -> None:
        """An extra ``event`` record (mode changes, lockstep timeouts); readers may skip unknown kinds."""
        self._write({"kind": "event", "t_s": _r(t_s, 3), "what": what, **fields})

    def flush(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
            except OSError as exc:
                raise TruthLogError(f"cannot flush truth log {self.path}: {exc.strerror or exc}") from exc
            self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
                self._f.close()
            finally:
                self._f = None
