"""The estimation window of the tracker, kept across planner sessions (sans I/O).

The MHE of eq. (10)-(11) needs the outputs y_{k-L:k} (eq. 8) and the applied inputs u_{k-L:k-1} of
the last L + 1 consecutive ticks. A planner instance holds that window for one fixed team; without
this store every change of the team (an aircraft lost or back), a missed tick or a change of the
planner's parameters started a new planner from nothing: L ticks without commands (8 s with L = 8).

:class:`MeasurementWindow` records every tick's measurement of every fresh aircraft (whether or not
it is in the current plan) and of the target, so that a new planner session is seeded with the last
L ticks of its team, projected onto that team (the columns of the other aircraft dropped), and plans
at once. Two kinds of incomplete ticks are bridged, each with a bounded, documented approximation:

- a **missed tick** (no tick at k - 1 between two recorded ticks k - 2 and k: a late tick, a dropped
  queue entry) is filled by linear interpolation of the aircraft outputs and of the target between
  its neighbours. Its residual in eq. (10) then compares the model with a chord instead of a sample:
  for an aircraft turning at its maximum rate (0.46 rad/s at 15 m/s) the chord's midpoint is
  0.9 m from the arc, below the 2.5 m GPS noise sigma of Table 1; headings and rolls are
  interpolated on the unwrapped branch. At most :data:`MAX_INTERPOLATED` such ticks per window.
- a **missing target measurement** (no fresh detection at the tick but a recent one: see
  :meth:`gcs.tracker.TrackerCore.prepare_tick`) is recorded with the target output the tracker put
  in its place (the planner's own one-step prediction x_hat_{k|k-1}); it is flagged, and a seeding
  window may contain at most :data:`MAX_PREDICTED_RUN` of them in a row.

An aircraft that reboots loses its share of the window (:meth:`drop_aircraft`): nothing measured
before a reboot is ever stitched to what comes after it.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner import Measurement

__all__ = ["MAX_INTERPOLATED", "MAX_PREDICTED_RUN", "MeasurementWindow", "WindowEntry"]

FloatArray = NDArray[np.float64]

#: missed ticks (interpolated) allowed in one seeding window.
MAX_INTERPOLATED = 1
#: consecutive ticks without a target measurement allowed in one seeding window.
MAX_PREDICTED_RUN = 3


@dataclass(frozen=True, slots=True)
class WindowEntry:
    """What was measured at tick k.

    Attributes:
        k: the tick.
        rows: per aircraft, its output (east_m, north_m, psi_rad, phi_rad) of eq. (5), heading
            unwrapped continuously from tick to tick.
        applied_rad: per aircraft, the roll input u_{k-1} applied over [k-1, k] (paper convention).
        target_en_m: (2,) the target output y_g (eq. 7), East-North [m].
        target_cov_m2: (2, 2) its covariance, or None.
        target_measured: False when ``target_en_m`` stands in for a missing measurement.
    """

    k: int
    rows: Mapping[int, tuple[float, float, float, float]]
    applied_rad: Mapping[int, float]
    target_en_m: FloatArray
    target_cov_m2: FloatArray | None
    target_measured: bool = True


def _interpolate(a: WindowEntry, b: WindowEntry, team: Iterable[int]) -> WindowEntry:
    """The missed tick between ``a`` (k - 1) and ``b`` (k + 1): outputs at the midpoint; the input
    applied over [k-1, k] was the command of tick k - 1, which kept streaming until tick k + 1."""
    rows = {
        s: tuple(0.5 * (x + y) for x, y in zip(a.rows[s], b.rows[s], strict=True)) for s in team
    }
    cov = b.target_cov_m2 if a.target_cov_m2 is None else a.target_cov_m2
    return WindowEntry(
        a.k + 1,
        rows,  # type: ignore[arg-type]
        {s: b.applied_rad[s] for s in team},
        0.5 * (a.target_en_m + b.target_en_m),
        cov,
        target_measured=False,
    )


class MeasurementWindow:
    """The last ``capacity`` ticks' measurements (module docstring)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._entries: collections.deque[WindowEntry] = collections.deque(maxlen=capacity)

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def latest(self) -> WindowEntry | None:
        return self._entries[-1] if self._entries else None

    def record(self, entry: WindowEntry) -> None:
        """Add tick ``entry.k``; a tick not after the latest one (a restarted tick count) clears the
        window first: ticks of two timelines are never mixed."""
        if self._entries and entry.k <= self._entries[-1].k:
            self._entries.clear()
        self._entries.append(entry)

    def clear(self) -> None:
        self._entries.clear()

    def drop_aircraft(self, sysid: int) -> None:
        """Forget everything measured of ``sysid`` (it rebooted)."""
        self._entries = collections.deque(
            (
                WindowEntry(
                    e.k,
                    {s: r for s, r in e.rows.items() if s != sysid},
                    {s: u for s, u in e.applied_rad.items() if s != sysid},
                    e.target_en_m,
                    e.target_cov_m2,
                    e.target_measured,
                )
                for e in self._entries
            ),
            maxlen=self.capacity,
        )

    def history(self, team: tuple[int, ...], k: int, length: int) -> list[Measurement]:
        """The measurements of ticks k - length .. k - 1 for ``team`` (in that order), projected onto
        it: the longest run of such ticks ending at k - 1 in which every member was measured, with at
        most :data:`MAX_INTERPOLATED` missed ticks (interpolated, which needs tick k recorded too)
        and at most :data:`MAX_PREDICTED_RUN` ticks in a row without a target measurement. Empty when
        tick k - 1 cannot be had."""
        return [
            Measurement(
                np.array([e.rows[s] for s in team], dtype=np.float64),
                np.asarray(e.target_en_m, dtype=np.float64),
                np.array([e.applied_rad[s] for s in team], dtype=np.float64),
                e.target_cov_m2,
            )
            for e in self.history_entries(team, k, length)
        ]

    def history_entries(self, team: tuple[int, ...], k: int, length: int) -> list[WindowEntry]:
        """The entries of :meth:`history` (cheap: no Measurement built), oldest first."""
        by_k = {e.k: e for e in self._entries if all(s in e.rows for s in team)}
        out: list[WindowEntry] = []
        interpolated = 0
        predicted_run = 0
        j = k - 1
        while len(out) < length:
            e = by_k.get(j)
            if e is None and interpolated < MAX_INTERPOLATED and (j - 1) in by_k and (j + 1) in by_k:
                e = _interpolate(by_k[j - 1], by_k[j + 1], team)
                interpolated += 1
            if e is None:
                break
            predicted_run = 0 if e.target_measured else predicted_run + 1
            if predicted_run > MAX_PREDICTED_RUN:
                break
            out.append(e)
            j -= 1
        out.reverse()
        return out
