"""The operator's view in a browser: the live daemon (``gcs run --web HOST:PORT``) or a recorded run
(``gcs view RUN_LOG``), served with aiohttp from the caller's event loop; docs/WEB.md.

Messages on ``/ws`` (JSON text frames, ``"type"`` first):

- ``hello``: ``{"mode": "live" | "replay", "session", "sysids", "sample_period_s", "future_horizon",
  "planner", "commands": bool}`` (also ``GET /api/config``); a new ``session`` means a new daemon.
- ``tick``: ``{"k", "t_s", "state", "plan", "wind", "metrics"}``, the MQTT payloads of the tick
  (:func:`gcs.tick_record.tick_payloads`), at the tick rate.
- ``aircraft``: ``{"t_s", "phase", "origin", "aircraft": [{"sysid", "east_m", "north_m", "up_m",
  "psi_rad", "phi_rad", "ground_speed_mps", "mode", "armed", "link", "silence_s", "authority",
  "commanded"}]}`` at the telemetry rate throttled to ``[web] aircraft_rate_hz``.
- ``event``: a run-log event record (mode changes, link loss, disengagements...).

Commands: ``POST /api/command`` ``{"command": "engage" | "disengage"}`` with ``Authorization: Bearer
<token>``, handed to :meth:`gcs.daemon.Daemon.operator_command` (the MQTT command path).
"""

from gcs.web.hub import CommandRefusedError, HubStats, ViewHub
from gcs.web.live import LiveView, tick_message
from gcs.web.replay import open_replay, read_replay, serve_replay

__all__ = [
    "CommandRefusedError",
    "HubStats",
    "LiveView",
    "ViewHub",
    "open_replay",
    "read_replay",
    "serve_replay",
    "tick_message",
]
