"""The view's web server (aiohttp, in the caller's event loop) and its fan-out to browsers.

Routes: ``GET /`` (the page), ``GET /static/<file>`` (its script and style, shipped in the package),
``GET /api/config`` (the hello: mode, aircraft, horizon...), ``GET /ws`` (live updates, JSON text
frames, see :mod:`gcs.web`), ``GET /api/replay`` (a recorded run, replay mode only) and
``POST /api/command`` (engage / disengage; live mode only, with the token).

Publishing never waits for a browser: each message is encoded once and handed to every client's
bounded buffer (:class:`_Client`): aircraft positions are latest-wins, ticks and events wait in a
short queue that drops the oldest; one sender task per client writes them out. A stalled browser
therefore costs a few kilobytes, never a delayed tick.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hmac
import json
import logging
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from typing import Any

from aiohttp import WSMsgType, web

from gcs.recorder import jsonable

__all__ = ["CommandRefusedError", "HubStats", "ViewHub"]

log = logging.getLogger("gcs.web")

#: files of the page, served from memory (read once from the package).
_STATIC = {
    "index.html": "text/html",
    "app.js": "text/javascript",
    "style.css": "text/css",
}
#: the page loads nothing from elsewhere; map tiles (an optional layer) are images from any https host.
_CSP = (
    "default-src 'self'; img-src 'self' data: https:; connect-src 'self'; "
    "style-src 'self'; script-src 'self'; frame-ancestors 'none'"
)
#: the commands the page may send (the same as MQTT's ``<prefix>/command``).
COMMANDS = ("engage", "disengage")


class CommandRefusedError(Exception):
    """Raised by a command handler to answer 409 with its message."""


@dataclass(slots=True)
class HubStats:
    clients: int = 0
    connections: int = 0
    published: int = 0
    sent: int = 0
    dropped: int = 0
    commands_accepted: int = 0
    commands_refused: int = 0
    #: CPU time spent on the event loop's thread encoding and queueing messages [s].
    publish_cpu_s: float = 0.0


class _Client:
    """One browser: a latest-wins aircraft slot and a bounded queue of ticks and events."""

    def __init__(self, ws: web.WebSocketResponse, queue_size: int) -> None:
        self.ws = ws
        self.aircraft: str | None = None
        self.queue: collections.deque[str] = collections.deque(maxlen=queue_size)
        self.wake = asyncio.Event()
        self.dropped = 0

    def offer(self, text: str, latest_wins: bool) -> None:
        if latest_wins:
            if self.aircraft is not None:
                self.dropped += 1
            self.aircraft = text
        else:
            if len(self.queue) == self.queue.maxlen:
                self.dropped += 1
            self.queue.append(text)
        self.wake.set()

    async def pump(self, stats: HubStats) -> None:
        while True:
            await self.wake.wait()
            self.wake.clear()
            while self.aircraft is not None or self.queue:
                if self.aircraft is not None:
                    text, self.aircraft = self.aircraft, None
                else:
                    text = self.queue.popleft()
                await self.ws.send_str(text)
                stats.sent += 1


def _encode(message: dict[str, Any]) -> str:
    """Compact JSON; numpy values and non-finite floats (as null) go the slow way, through jsonable."""
    try:
        return json.dumps(message, allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError):
        return json.dumps(jsonable(message), allow_nan=False, separators=(",", ":"))


def _static_files() -> dict[str, bytes]:
    root = resources.files("gcs.web").joinpath("static")
    return {name: root.joinpath(name).read_bytes() for name in _STATIC}


class ViewHub:
    """Serves the page and pushes messages to every connected browser.

    Args:
        hello: the ``/api/config`` document (``mode`` "live" or "replay", ``sysids``, ...); a
            ``session`` id is added so that a page can tell a restarted daemon from a reconnect.
        on_command: called with ``"engage"`` or ``"disengage"`` from an authorised request (None: the
            page cannot command, as in a replay); may raise :class:`CommandRefusedError`.
        token: the secret a command must carry as ``Authorization: Bearer <token>`` (empty: random).
        replay: the ``/api/replay`` document (replay mode).
        queue_size: ticks and events waiting per browser before the oldest is dropped.
        backlog: events kept to send to a browser when it connects.
    """

    def __init__(
        self,
        hello: dict[str, Any],
        *,
        on_command: Callable[[str], dict[str, Any] | None] | None = None,
        token: str = "",
        replay: dict[str, Any] | None = None,
        queue_size: int = 32,
        backlog: int = 100,
    ) -> None:
        self.token = token or secrets.token_urlsafe(18)
        self.hello = {**hello, "session": secrets.token_hex(8), "commands": on_command is not None}
        self._on_command = on_command
        self._replay = None if replay is None else json.dumps(jsonable(replay), allow_nan=False)
        self._queue_size = queue_size
        self._events: collections.deque[str] = collections.deque(maxlen=backlog)
        self._last_tick: str | None = None
        self._last_aircraft: str | None = None
        self._clients: set[_Client] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self._files = _static_files()
        self._runner: web.AppRunner | None = None
        self.stats = HubStats()
        self._dropped_gone = 0
        self.address: tuple[str, int] | None = None

    # -- publishing (never blocks, never raises for a client) ------------------------------------
    def publish(self, kind: str, payload: dict[str, Any]) -> None:
        """Send ``{"type": kind, **payload}`` to every browser; ``aircraft`` is latest-wins."""
        t0 = time.thread_time()
        text = _encode({"type": kind, **payload})
        latest = kind == "aircraft"
        if kind == "tick":
            self._last_tick = text
        elif latest:
            self._last_aircraft = text
        elif kind == "event":
            self._events.append(text)
        for client in self._clients:
            client.offer(text, latest)
        self.stats.published += 1
        self.stats.dropped = sum(c.dropped for c in self._clients) + self._dropped_gone
        self.stats.publish_cpu_s += time.thread_time() - t0

    # -- lifecycle -------------------------------------------------------------------------------
    async def start(self, host: str, port: int) -> tuple[str, int]:
        """Bind and serve (OSError if the address is taken); returns the bound (host, port)."""
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/api/config", self._config)
        app.router.add_get("/api/replay", self._replay_doc)
        app.router.add_get("/ws", self._websocket)
        app.router.add_post("/api/command", self._command)
        runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0)
        await runner.setup()
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except BaseException:
            await runner.cleanup()
            raise
        self._runner = runner
        bound = runner.addresses[0] if runner.addresses else (host, port)
        self.address = (str(bound[0]), int(bound[1]))
        return self.address

    @property
    def url(self) -> str:
        if self.address is None:
            raise RuntimeError("the view is not started")
        host, port = self.address
        return f"http://{f'[{host}]' if ':' in host else host}:{port}/"

    async def close(self) -> None:
        for c in list(self._clients):
            with contextlib.suppress(Exception):
                await c.ws.close()
        for task in list(self._tasks):
            task.cancel()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    # -- handlers --------------------------------------------------------------------------------
    def _headers(self, content_type: str) -> dict[str, str]:
        return {
            "Content-Type": content_type,
            "Cache-Control": "no-cache",
            "Content-Security-Policy": _CSP,
            "X-Content-Type-Options": "nosniff",
            "Referrer-Policy": "no-referrer",
        }

    async def _index(self, _request: web.Request) -> web.Response:
        return web.Response(body=self._files["index.html"], headers=self._headers("text/html; charset=utf-8"))

    async def _static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in _STATIC or name == "index.html":
            raise web.HTTPNotFound()
        return web.Response(body=self._files[name], headers=self._headers(f"{_STATIC[name]}; charset=utf-8"))

    async def _config(self, _request: web.Request) -> web.Response:
        return web.json_response(jsonable(self.hello), headers={"Cache-Control": "no-cache"})

    async def _replay_doc(self, _request: web.Request) -> web.Response:
        if self._replay is None:
            raise web.HTTPNotFound(text="not a replay")
        return web.Response(text=self._replay, content_type="application/json")

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0, compress=False, max_msg_size=4096)
        await ws.prepare(request)
        # the hello and the backlog go first, straight out; what is published meanwhile waits in the
        # client's buffer (registered before the first await, so nothing falls between the two)
        backlog = [_encode({"type": "hello", **self.hello}), *self._events]
        if self._last_tick is not None:
            backlog.append(self._last_tick)
        client = _Client(ws, self._queue_size)
        client.aircraft = self._last_aircraft
        self._clients.add(client)
        self.stats.clients = len(self._clients)
        self.stats.connections += 1
        try:
            for text in backlog:
                await ws.send_str(text)
        except ConnectionError:
            self._clients.discard(client)
            self.stats.clients = len(self._clients)
            return ws
        client.wake.set()
        task = asyncio.create_task(client.pump(self.stats), name="web-client")
        self._tasks.add(task)
        try:
            async for msg in ws:  # the page sends nothing we act on; this loop sees the close
                if msg.type is WSMsgType.ERROR:
                    break
        finally:
            self._clients.discard(client)
            self._dropped_gone += client.dropped
            self.stats.clients = len(self._clients)
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError, RuntimeError):
                await task
            self._tasks.discard(task)
        return ws

    def _authorised(self, request: web.Request) -> bool:
        header = request.headers.get("Authorization", "")
        scheme, _, given = header.partition(" ")
        return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(), self.token.encode())

    async def _command(self, request: web.Request) -> web.Response:
        origin = request.headers.get("Origin")
        if origin is not None and origin not in (f"http://{request.host}", f"https://{request.host}"):
            self.stats.commands_refused += 1
            return web.json_response({"ok": False, "error": "cross-origin request"}, status=403)
        if self._on_command is None:
            self.stats.commands_refused += 1
            return web.json_response({"ok": False, "error": "this view cannot command"}, status=409)
        if not self._authorised(request):
            self.stats.commands_refused += 1
            log.warning("web command refused: missing or wrong token (from %s)", request.remote)
            return web.json_response({"ok": False, "error": "missing or wrong token"}, status=401)
        try:
            body = await request.json()
            command = body["command"]
        except (ValueError, KeyError, TypeError):
            self.stats.commands_refused += 1
            return web.json_response({"ok": False, "error": 'expected {"command": str}'}, status=400)
        if command not in COMMANDS:
            self.stats.commands_refused += 1
            return web.json_response({"ok": False, "error": f"unknown command {command!r}"}, status=400)
        try:
            extra = self._on_command(command) or {}
        except CommandRefusedError as exc:
            self.stats.commands_refused += 1
            return web.json_response({"ok": False, "error": str(exc)}, status=409)
        self.stats.commands_accepted += 1
        return web.json_response(jsonable({"ok": True, "command": command, **extra}))
