"""The live view of a running daemon: its ticks, events and aircraft pushed to :class:`ViewHub`.

Three loops, run as named tasks in the daemon's task group: ``web-ticks`` (every tick record, built
into the MQTT payloads by :func:`gcs.tick_record.tick_payloads`), ``web-events`` (every event record)
and ``web-aircraft`` (each aircraft's position, heading, mode, link state and authority sampled from
the vehicle states at ``aircraft_rate_hz``: the telemetry rate throttled to a few Hz, sent only when
something changed). None of them can delay a tick: they read queues the tick path fills without
waiting, and the hub never waits for a browser.
"""

from __future__ import annotations

import asyncio
import logging
import math
import sys
import time
from typing import TYPE_CHECKING, Any

from gcs.config import WebConfig
from gcs.frames import paper_heading_from_mav_yaw, paper_roll_from_mav
from gcs.tick_record import tick_payloads
from gcs.vehicle import VehicleState
from gcs.web.hub import ViewHub
from gcs.web.modes import mode_name

if TYPE_CHECKING:
    from gcs.daemon import Daemon

__all__ = ["LiveView", "tick_message"]

log = logging.getLogger("gcs.web")


def tick_message(record: dict[str, Any]) -> dict[str, Any]:
    """The view's ``tick`` message of a tick record: its MQTT payloads side by side."""
    return {"k": record["k"], "t_s": record["t_s"], **tick_payloads(record)}


class LiveView:
    """Serves the view of ``daemon`` (create before the daemon's first event, then :meth:`start`)."""

    def __init__(self, daemon: Daemon, config: WebConfig) -> None:
        self.daemon = daemon
        self.config = config
        planner = daemon.config.planner
        self.hub = ViewHub(
            {
                "mode": "live",
                "sysids": list(daemon.sysids),
                "sample_period_s": planner.sample_period_s,
                "future_horizon": planner.future_horizon,
                "planner": planner.kind,
            },
            on_command=self._command,
            token=config.token,
        )
        self._ticks = daemon.subscribe_ticks()
        self._events = daemon.subscribe_events()
        self._last_key: tuple[Any, ...] | None = None
        self._last_sent = -math.inf

    async def start(self) -> None:
        """Bind the HTTP address (OSError if it is taken) and announce the URL and token on stderr."""
        await self.hub.start(self.config.bind, self.config.port)
        log.info("live view at %s", self.hub.url)
        if not self.config.token:  # a generated token is only known from here
            print(f"gcs: live view at {self.hub.url}#token={self.hub.token}", file=sys.stderr, flush=True)
        else:
            print(f"gcs: live view at {self.hub.url} (token as configured)", file=sys.stderr, flush=True)

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._pump_ticks(), name="web-ticks")
            tg.create_task(self._pump_events(), name="web-events")
            tg.create_task(self._sample_aircraft(), name="web-aircraft")

    async def close(self) -> None:
        await self.hub.close()

    # -- loops -----------------------------------------------------------------------------------
    async def _pump_ticks(self) -> None:
        while True:
            record = await self._ticks.get()
            self.hub.publish("tick", tick_message(record))

    async def _pump_events(self) -> None:
        while True:
            record = await self._events.get()
            self.hub.publish("event", record)

    async def _sample_aircraft(self) -> None:
        period = 1.0 / self.config.aircraft_rate_hz
        while True:
            await asyncio.sleep(period)
            self.sample_aircraft()

    def sample_aircraft(self, force: bool = False) -> bool:
        """Publish the aircraft states if something changed (or a second passed); True if sent."""
        d = self.daemon
        now = time.monotonic()
        timeout = d.config.link.link_timeout_s
        rows = [self._aircraft_row(d.vehicles[s], now, timeout) for s in d.sysids]
        key = tuple((r["time_boot_ms"], r["mode"], r["link"], r["authority"], r["commanded"]) for r in rows)
        if not force and key == self._last_key and now - self._last_sent < 1.0:
            return False
        self._last_key = key
        self._last_sent = now
        frame = d.core.frame
        self.hub.publish(
            "aircraft",
            {
                "t_s": d._vehicle_time_s(),
                "phase": d.core.phase.value,
                "origin": None if frame is None else frame.origin.as_dict(),
                "aircraft": rows,
            },
        )
        return True

    def _aircraft_row(self, vs: VehicleState, now: float, timeout_s: float) -> dict[str, Any]:
        d = self.daemon
        frame = d.core.frame
        pos, att, hb = vs.position, vs.attitude, vs.heartbeat
        east = north = up = None
        if frame is not None and pos is not None:
            east, north, up = frame.enu_from_geodetic(pos.lat_deg, pos.lon_deg, pos.alt_m)
        link = "never" if math.isinf(vs.last_heard_s) else "up" if vs.connected(now, timeout_s) else "lost"
        authority = d.core.authority.get(vs.sysid)
        return {
            "sysid": vs.sysid,
            "time_boot_ms": vs.time_boot_ms,
            "east_m": east,
            "north_m": north,
            "up_m": up,
            "psi_rad": None if att is None else paper_heading_from_mav_yaw(att.yaw_rad),
            "phi_rad": None if att is None else paper_roll_from_mav(att.roll_rad),
            "ground_speed_mps": None if pos is None else math.hypot(pos.v_north_mps, pos.v_east_mps),
            "mode": None if hb is None else mode_name(d.core.profile.name, hb.custom_mode),
            "armed": None if hb is None else hb.armed,
            "link": link,
            "silence_s": None if math.isinf(vs.last_heard_s) else now - vs.last_heard_s,
            "authority": None if authority is None else authority.value,
            "commanded": d.streamer.command(vs.sysid) is not None,
        }

    def _command(self, command: str) -> dict[str, Any]:
        self.daemon.operator_command(command)
        self.sample_aircraft(force=True)
        return {"phase": self.daemon.core.phase.value}
