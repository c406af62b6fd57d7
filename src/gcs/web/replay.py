"""Replay of a recorded run: ``gcs view RUN_LOG`` serves the live page over the run log's ticks.

The page receives the whole run once (``/api/replay``: the same ``tick`` messages as live, built by
:func:`gcs.web.live.tick_message`, and the events) and plays it itself: play / pause, speed and a time
slider need no server round trip. A caller that knows the truth (``experiments view``, which reads the
emulator's truth log) adds ``truth`` samples: ``{"t_s", "target_en_m", "target_velocity_en_mps",
"wind_en_mps", "aircraft": [{"sysid", "east_m", "north_m"}]}`` in the run log's frame.
"""

from __future__ import annotations

import asyncio
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from gcs.errors import ConfigError
from gcs.web.hub import ViewHub
from gcs.web.live import tick_message

__all__ = ["ReplayDocument", "open_replay", "read_replay", "replay_hello", "serve_replay"]

ReplayDocument = dict[str, Any]


def read_replay(path: str | Path, truth: Sequence[Mapping[str, Any]] | None = None) -> ReplayDocument:
    """The replay document of a run log (docs/INTERFACES.md section 4). A last line cut short (a
    killed daemon) is ignored; any other bad line raises ConfigError naming the line. ``meta`` is the
    first meta record, with the params of the first planner flown (the first record may precede any
    planner: its params are then null)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise ConfigError(f"cannot read run log {path}: {exc.strerror or exc}") from exc
    meta: dict[str, Any] | None = None
    planner_params: dict[str, Any] | None = None
    ticks: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
            kind = obj.get("kind")
            if kind == "meta":
                meta = obj if meta is None else meta
                planner_params = obj.get("params") if planner_params is None else planner_params
            elif kind == "tick":
                ticks.append(tick_message(obj))
            elif kind == "event":
                events.append(obj)
        except (ValueError, AttributeError, KeyError, TypeError) as exc:
            if i == last:
                break
            raise ConfigError(f"{path}:{i + 1}: not a run log line ({exc})") from exc
    if meta is None:
        raise ConfigError(f"{path}: no meta line (not a run log, or the run never ticked)")
    if meta.get("params") is None and planner_params is not None:
        meta = {**meta, "params": planner_params}
    return {"meta": meta, "ticks": ticks, "events": events, "truth": list(truth) if truth else None}


def replay_hello(doc: ReplayDocument, title: str) -> dict[str, Any]:
    meta = doc["meta"]
    params = meta.get("params") or {}
    return {
        "mode": "replay",
        "title": title,
        "sysids": list(meta.get("sysids") or []),
        "sample_period_s": params.get("sample_period_s", 1.0),
        "future_horizon": params.get("future_horizon"),
        "planner": meta.get("planner"),
        "origin": meta.get("origin"),
        "truth": doc["truth"] is not None,
    }


async def open_replay(doc: ReplayDocument, title: str, bind: str = "127.0.0.1", port: int = 8080) -> ViewHub:
    """A started hub serving the replay of ``doc`` (the page cannot command); close it when done."""
    hub = ViewHub(replay_hello(doc, title), replay=doc)
    await hub.start(bind, port)
    return hub


async def serve_replay(doc: ReplayDocument, title: str, bind: str = "127.0.0.1", port: int = 8080) -> None:
    """Serve the replay of ``doc`` until cancelled (Ctrl-C)."""
    hub = await open_replay(doc, title, bind, port)
    print(f"gcs: replay of {title} at {hub.url}", file=sys.stderr, flush=True)
    try:
        await asyncio.Event().wait()
    finally:
        await hub.close()
