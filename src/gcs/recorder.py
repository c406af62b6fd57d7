"""Recordings: the .tlog of all MAVLink traffic, the run log (docs/INTERFACES.md section 4) and the
structured log format.

The .tlog is what MAVProxy and QGroundControl write and pymavlink's ``mavutil.mavlink_connection``
/ ``mavlogdump.py`` read: for every packet, an 8-byte big-endian timestamp in microseconds since the
Unix epoch, then the raw packet.

One file holds one run: a log path that already holds a previous run is rotated first
(:func:`rotate_existing`: ``run.jsonl`` -> ``run.jsonl.1``, an older ``.1`` -> ``.2`` and so on, as
logrotate numbers them), so a restart never appends a second meta line or a second tick count to a file.
"""

from __future__ import annotations

import json
import logging
import math
import struct
import time
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["JsonLogFormatter", "RunLog", "TlogWriter", "jsonable", "rotate_existing"]

#: 2: a ``meta`` record is written again whenever the planner changes, and ``params`` is null in a
#: first record written before any planner exists (docs/INTERFACES.md section 4).
RUN_LOG_VERSION = 2


def rotate_existing(path: str | Path) -> Path | None:
    """Move a non-empty file at ``path`` to ``path.1`` (shifting ``.1`` to ``.2``...); where it went."""
    path = Path(path)
    try:
        if path.stat().st_size == 0:
            return None
    except FileNotFoundError:
        return None
    n = 1
    while path.with_name(f"{path.name}.{n}").exists():
        n += 1
    for i in range(n, 1, -1):
        path.with_name(f"{path.name}.{i - 1}").rename(path.with_name(f"{path.name}.{i}"))
    moved = path.with_name(f"{path.name}.1")
    path.rename(moved)
    return moved


class TlogWriter:
    """.tlog writer of one run (buffered; :meth:`flush` at least once a second); a previous run's file
    at ``path`` is rotated (``rotated``: where it went)."""

    def __init__(self, path: str | Path, clock: Any = time.time) -> None:
        self.rotated = rotate_existing(path)
        self._file: IO[bytes] = open(path, "ab")  # noqa: SIM115 - closed by close()
        self._clock = clock
        self.packets = 0

    def write(self, _direction: str, packet: bytes) -> None:
        if self._file.closed:
            return
        self._file.write(struct.pack(">Q", int(self._clock() * 1e6)) + packet)
        self.packets += 1

    def flush(self) -> None:
        if not self._file.closed:
            self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            self._file.close()


def jsonable(value: Any) -> Any:
    """``value`` with numpy arrays/scalars as lists/floats and non-finite floats as None."""
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


class RunLog:
    """JSON Lines run log of one run: a ``meta`` line first, then ``tick`` and ``event`` lines, and a
    new ``meta`` line before the first tick of every planner change; a previous run's file at ``path``
    is rotated (``rotated``: where it went)."""

    def __init__(self, path: str | Path) -> None:
        self.rotated = rotate_existing(path)
        self._file: IO[str] = open(path, "a", encoding="utf-8")  # noqa: SIM115 - closed by close()
        self.lines = 0

    def write(self, record: dict[str, Any]) -> None:
        if self._file.closed:
            return
        self._file.write(json.dumps(jsonable(record), allow_nan=False, separators=(",", ":")) + "\n")
        self.lines += 1

    def meta(
        self,
        origin: dict[str, float],
        sysids: list[int],
        planner: str,
        params: dict[str, Any] | None,
        **planned: Any,
    ) -> None:
        """A meta record: ``params`` are the TrackingParams of the planner flown (None: none built
        yet); ``planned`` adds what says when and why (``team``, ``k``, ``t_s``, ``reason``)."""
        self.write(
            {
                "kind": "meta",
                "version": RUN_LOG_VERSION,
                "origin": origin,
                "sysids": sysids,
                "planner": planner,
                "params": params,
                **planned,
            }
        )

    def event(self, t_s: float | None, level: str, what: str, **extra: Any) -> None:
        self.write(
            {"kind": "event", "t_s": t_s, "wall_time": time.time(), "level": level, "what": what, **extra}
        )

    def flush(self) -> None:
        if not self._file.closed:
            self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            self._file.close()


class JsonLogFormatter(logging.Formatter):
    """One JSON object per log record (structured logs for journald / log shippers)."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": record.created,
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key in ("sysid", "event", "tick"):
            if hasattr(record, key):
                out[key] = getattr(record, key)
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(jsonable(out))
