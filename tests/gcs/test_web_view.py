"""The operator's view (gcs.web): payloads, the server's authority and back-pressure rules, and the page
itself in Debian's headless chromium (Playwright): what it draws is checked against the tick records'
numbers through the SVG's attributes; engage/disengage through the page against a real daemon; its
reconnection after a daemon restart; its memory over a long run; replay of a run log; and the view of
the real emulator + daemon. Loopback only, ephemeral ports."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np
import pytest
import pytest_asyncio
from emulator_kit import Rig
from test_daemon_memory import Harness
from web_kit import (
    assert_geometry_matches,
    dom_geometry,
    needs_browser,
    open_browser,
    open_page,
    synthetic_aircraft,
    synthetic_record,
    web_config,
)

from gcs.cli import build_parser, config_from_args
from gcs.errors import ConfigError
from gcs.recorder import RunLog, jsonable
from gcs.tick_record import tick_payloads
from gcs.web import ViewHub, open_replay, read_replay, tick_message

TOKEN = "a-test-token-0123456789"
LIVE_HELLO = {"mode": "live", "sysids": [1, 2, 3], "sample_period_s": 1.0, "future_horizon": 10,
              "planner": "minmax"}


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# one browser for the module (a launch costs seconds on a loaded machine): the tests share its loop
pytestmark = pytest.mark.asyncio(loop_scope="module")


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def browser() -> AsyncIterator[Any]:
    async for b in open_browser():
        yield b


@pytest_asyncio.fixture(loop_scope="module")
async def page(browser: Any) -> AsyncIterator[Any]:
    async for p in open_page(browser):
        yield p
        assert p.errors == [], p.errors


@pytest_asyncio.fixture(loop_scope="module")
async def hub() -> AsyncIterator[ViewHub]:
    commands: list[str] = []
    h = ViewHub(LIVE_HELLO, on_command=lambda c: commands.append(c) or {"phase": "engaged"}, token=TOKEN)
    h.commands = commands  # type: ignore[attr-defined]
    await h.start("127.0.0.1", 0)
    try:
        yield h
    finally:
        await h.close()


async def command_status(page: Any, status: str) -> None:
    """Wait until the page shows the answer to its last command with this HTTP status."""
    await page.wait_for_function(
        "(s) => document.getElementById('command-result').dataset.status === s", arg=status, timeout=10_000
    )


def event_shown(text: str) -> str:
    """A page predicate: some event row contains ``text``."""
    rows = "[...document.querySelectorAll('#events li')]"
    return f"() => {rows}.some((li) => li.textContent.includes({text!r}))"


async def wait_connected(page: Any, session: str | None = None) -> str:
    await page.wait_for_function(
        "(s) => document.getElementById('conn').dataset.state === 'live'"
        " && (s === null || document.body.dataset.session !== s)",
        arg=session,
        timeout=15_000,
    )
    return str(await page.evaluate("document.body.dataset.session"))


# -- pure parts ----------------------------------------------------------------------------------
async def test_payloads_are_the_same_from_the_live_record_and_the_run_log() -> None:
    record = synthetic_record(4, n=3)
    live = tick_payloads(record)
    logged = tick_payloads(json.loads(json.dumps(jsonable(record))))
    assert live == logged
    assert list(live) == ["state", "plan", "wind", "metrics"]
    predicted = record["predicted_states"]
    assert np.allclose(live["plan"]["planned_paths_en_m"][1], predicted[:, 4:6])
    assert np.allclose(live["plan"]["worst_case_target_path_en_m"], predicted[:, 12:14])
    assert [a["commanded"] for a in live["state"]["aircraft"]] == [True, True, False]
    assert live["state"]["target_velocity_en_mps"] == pytest.approx([5.0, 0.2])
    no_plan = tick_payloads({**record, "predicted_states": None, "state_estimate": None})
    assert no_plan["plan"]["planned_paths_en_m"] is None
    assert no_plan["state"]["target_velocity_en_mps"] is None


async def test_web_flag_and_section() -> None:
    args = build_parser().parse_args(["run", "--web", "127.0.0.1:8181"])
    web = config_from_args(args).web
    assert (web.enabled, web.bind, web.port) == (True, "127.0.0.1", 8181)
    assert not config_from_args(build_parser().parse_args(["run"])).web.enabled
    with pytest.raises(ConfigError, match="token"):
        config_from_args(build_parser().parse_args(["run", "--web", "0.0.0.0:8181"]))
    args = build_parser().parse_args(["run", "--web", "0.0.0.0:8181", "--web-token", TOKEN])
    assert config_from_args(args).web.bind == "0.0.0.0"
    with pytest.raises(ConfigError, match="HOST:PORT"):
        config_from_args(build_parser().parse_args(["run", "--web", "8181"]))


async def test_a_taken_port_stops_the_daemon_at_start_with_os_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        h = Harness(overrides=web_config(port=taken.getsockname()[1]))
        with pytest.raises(OSError, match="address"):
            await h.daemon.run()
    assert not h.daemon.ready.is_set()


# -- the server ----------------------------------------------------------------------------------
async def test_commands_need_the_token_and_the_same_origin(hub: ViewHub) -> None:
    url = hub.url + "api/command"
    good = {"Authorization": f"Bearer {TOKEN}"}
    async with aiohttp.ClientSession() as http:
        cases: list[tuple[dict[str, str], Any, int]] = [
            ({}, {"command": "engage"}, 401),
            ({"Authorization": "Bearer wrong"}, {"command": "engage"}, 401),
            ({"Authorization": TOKEN}, {"command": "engage"}, 401),
            ({**good, "Origin": "http://evil.example"}, {"command": "engage"}, 403),
            (good, {"command": "take off"}, 400),
            (good, ["engage"], 400),
            (good, {"command": "engage"}, 200),
            (good, {"command": "disengage"}, 200),
        ]
        for headers, body, status in cases:
            async with http.post(url, json=body, headers=headers) as resp:
                assert resp.status == status, (headers, body)
    assert hub.commands == ["engage", "disengage"]  # type: ignore[attr-defined]
    assert hub.stats.commands_accepted == 2
    assert hub.stats.commands_refused == 6


async def test_a_replay_cannot_command(tmp_path: Path) -> None:
    log_path = tmp_path / "run.jsonl"
    write_run_log(log_path, 3)
    replay = await open_replay(read_replay(log_path), "run.jsonl", "127.0.0.1", 0)
    try:
        async with aiohttp.ClientSession() as http, http.post(
            replay.url + "api/command", json={"command": "engage"},
            headers={"Authorization": f"Bearer {replay.token}"},
        ) as resp:
            assert resp.status == 409
    finally:
        await replay.close()


async def test_a_new_browser_gets_the_hello_the_event_backlog_and_the_latest_tick(hub: ViewHub) -> None:
    for i in range(150):
        hub.publish("event", {"t_s": float(i), "level": "info", "what": f"event {i}"})
    for k in range(3):
        hub.publish("tick", tick_message(synthetic_record(k)))
    async with aiohttp.ClientSession() as http, http.ws_connect(hub.url + "ws") as ws:
        received = [json.loads((await ws.receive()).data) for _ in range(102)]
    assert received[0]["type"] == "hello"
    assert received[0]["session"] == hub.hello["session"]
    assert [m["what"] for m in received[1:101]] == [f"event {i}" for i in range(50, 150)]
    assert received[101]["type"] == "tick"
    assert received[101]["k"] == 2


async def stalled_websocket(port: int) -> socket.socket:
    """A WebSocket client that completes the handshake and then never reads (a frozen browser tab)."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    sock.sendall(
        b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    sock.setblocking(False)
    head = b""
    for _ in range(200):  # bounded: the 101 answer arrives within a few loop turns
        await asyncio.sleep(0.01)
        try:
            head += sock.recv(64)
        except BlockingIOError:
            continue
        if b"101" in head:
            return sock
    raise AssertionError(f"no WebSocket handshake: {head!r}")


async def test_a_stalled_browser_costs_bounded_memory_and_never_blocks(hub: ViewHub) -> None:
    assert hub.address is not None
    stalled = await stalled_websocket(hub.address[1])
    try:
        async with aiohttp.ClientSession() as http, http.ws_connect(hub.url + "ws") as healthy:
            assert json.loads((await healthy.receive()).data)["type"] == "hello"
            message = tick_message(synthetic_record(0))
            for k in range(3000):  # ~12 MB of ticks: far more than the socket buffers hold
                hub.publish("tick", {**message, "k": k})
                if k % 100 == 0:
                    await asyncio.sleep(0)
            clients = list(hub._clients)
            assert len(clients) == 2
            assert all(len(c.queue) <= 32 for c in clients)
            assert hub.stats.dropped > 0
            last = None
            async with asyncio.timeout(20):
                while last is None or last.get("k") != 2999:  # the healthy browser gets the latest tick
                    last = json.loads((await healthy.receive()).data)
    finally:
        stalled.close()


async def test_a_stalled_browser_does_not_delay_the_daemon_ticks() -> None:
    async with Harness(overrides=web_config()) as h:
        assert h.daemon.web is not None
        assert h.daemon.web.hub.address is not None
        stalled = await stalled_websocket(h.daemon.web.hub.address[1])
        try:
            for _ in range(60):  # 12 MB: more than the socket buffers hold, so the client's queue fills
                h.daemon.web.hub.publish("event", {"what": "padding", "blob": "x" * 200_000})
                await asyncio.sleep(0)
            records = await h.engage()  # every tick arrives within the harness's 5 s bound
            assert records[-1]["commanded_sysids"] == [1, 2]
            assert h.daemon.stats()["web"]["dropped"] > 0
        finally:
            stalled.close()


# -- the page ------------------------------------------------------------------------------------
@needs_browser
async def test_page_shows_aircraft_and_target_within_2_s_and_draws_the_tick(page: Any, hub: ViewHub) -> None:
    await page.goto(hub.url)
    await wait_connected(page)
    record = synthetic_record(7, n=3)
    t0 = time.monotonic()
    hub.publish("aircraft", synthetic_aircraft(record))
    hub.publish("tick", tick_message(record))
    await page.wait_for_function(
        "() => document.querySelectorAll('g.aircraft[visibility=visible]').length === 3"
        " && document.getElementById('target-estimate').getAttribute('visibility') === 'visible'",
        timeout=2_000,
    )
    assert time.monotonic() - t0 < 2.0
    geom = await dom_geometry(page)
    assert_geometry_matches(geom, record)
    for sysid, x in zip(record["sysids"], record["uav_states"], strict=True):
        drawn = geom["aircraft"][str(sysid)]
        assert (drawn["east"], drawn["north"]) == pytest.approx((x[0], x[1]), abs=1e-6)
        assert drawn["psi_deg"] == pytest.approx(math.degrees(x[2]), abs=1e-3)
        assert drawn["commanded"] is (sysid in record["commanded_sysids"])
    assert await page.text_content("#solver-status") == "converged"
    assert await page.text_content("#solver-time") == "12.3 ms"
    assert await page.text_content("#row-3 td:nth-child(2)") == "GUIDED"
    hub.publish("event", {"t_s": 7.0, "level": "warning", "what": "aircraft link lost", "sysid": 2})
    await page.wait_for_function("() => document.querySelector('#events li.warning') !== null", timeout=5_000)


@needs_browser
async def test_a_silent_daemon_shows_as_stale_until_data_flows_again(page: Any, hub: ViewHub) -> None:
    await page.goto(hub.url)
    await wait_connected(page)
    state = "() => document.getElementById('conn').dataset.state"
    await page.wait_for_function(f"() => ({state})() === 'stale'", timeout=15_000)  # nothing for > 3 s
    assert "no data for" in (await page.text_content("#conn") or "")
    hub.publish("aircraft", synthetic_aircraft(synthetic_record(1)))
    await page.wait_for_function(f"() => ({state})() === 'live'", timeout=10_000)


@needs_browser
async def test_map_tiles_are_an_optional_layer_placed_about_the_origin(page: Any, hub: ViewHub) -> None:
    await page.goto(hub.url)
    await wait_connected(page)
    record = synthetic_record(3, n=3)
    hub.publish("aircraft", synthetic_aircraft(record))
    hub.publish("tick", tick_message(record))
    await page.wait_for_function(
        "() => document.querySelectorAll('g.aircraft[visibility=visible]').length === 3"
    )
    assert await page.evaluate("document.querySelectorAll('#tiles image').length") == 0  # off by default
    await page.fill("#tiles-url", "/no-tiles-here/{z}/{x}/{y}.png")  # loopback: nothing leaves the machine
    await page.check("#tiles-on")
    await page.wait_for_function("() => document.querySelectorAll('#tiles image').length > 0")
    tiles = await page.evaluate(
        """() => ({
            world: document.getElementById('world').getAttribute('transform'),
            images: [...document.querySelectorAll('#tiles image')].map((im) => ({
                href: im.getAttribute('href'), x: +im.getAttribute('x'), y: +im.getAttribute('y'),
                w: +im.getAttribute('width'), h: +im.getAttribute('height')})),
        })"""
    )
    # matrix(s 0 0 -s e f): (e, f) is the screen position of the local origin
    ox, oy = (float(v) for v in tiles["world"].removeprefix("matrix(").removesuffix(")").split()[4:6])
    here = [im for im in tiles["images"]
            if im["x"] <= ox < im["x"] + im["w"] and im["y"] <= oy < im["y"] + im["h"]]
    assert len(here) == 1
    z, x, y = (int(v) for v in here[0]["href"].removesuffix(".png").split("/")[-3:])
    lat, lon = math.radians(35.7185), -120.7623  # the origin of synthetic_aircraft
    n = 2**z
    assert x == math.floor((lon + 180.0) / 360.0 * n)
    assert y == math.floor((1.0 - math.asinh(math.tan(lat)) / math.pi) / 2.0 * n)
    # the zoom level is the first whose 256 px tiles are drawn at 256 px or less (never upscaled 2x)
    assert 128.0 < here[0]["w"] <= 256.0 + 1e-6
    assert len(tiles["images"]) <= 64


@needs_browser
@pytest.mark.slow
async def test_page_memory_stays_bounded_over_a_10_minute_run(page: Any) -> None:
    hub = ViewHub(LIVE_HELLO, queue_size=1024)  # room for 50 s of messages between two waits
    await hub.start("127.0.0.1", 0)
    await page.goto(hub.url)
    await wait_connected(page)
    cdp = await page.context.new_cdp_session(page)
    await cdp.send("Performance.enable")
    base = synthetic_record(0, n=3)

    async def run_seconds(start: int, stop: int) -> None:
        for k in range(start, stop):  # 1 Hz ticks, 5 Hz aircraft, an event a second (compressed time)
            shift = 5.0 * k
            record = {**base, "k": k, "t_s": float(k),
                      "uav_states": [[x[0] + shift, *x[1:]] for x in base["uav_states"]],
                      "target_estimate_en_m": base["target_estimate_en_m"] + [shift, 0.0]}
            for i in range(5):
                msg = synthetic_aircraft(record)
                for row in msg["aircraft"]:
                    row["east_m"] += 1.0 * i
                hub.publish("aircraft", msg)
                await asyncio.sleep(0)
            hub.publish("tick", tick_message(record))
            hub.publish("event", {"t_s": float(k), "level": "info", "what": f"event {k}"})
            if k % 50 == 49:  # let the page keep up, so that it really holds every message
                await page.wait_for_function(
                    "(k) => window.gcsView.model.tick && window.gcsView.model.tick.k >= k",
                    arg=k, timeout=20_000,
                )

    async def measure() -> tuple[int, float]:
        await page.evaluate("() => new Promise((r) => requestAnimationFrame(() => r()))")
        await cdp.send("HeapProfiler.collectGarbage")
        metrics = {m["name"]: m["value"] for m in (await cdp.send("Performance.getMetrics"))["metrics"]}
        # every element but the grid's lines and labels, whose number depends on the zoom
        elements = await page.evaluate("document.querySelectorAll('body *:not(#grid *)').length")
        return int(elements), float(metrics["JSHeapUsedSize"])

    try:
        await run_seconds(0, 150)  # the event list is full now, the target trail half
        elements0, heap0 = await measure()
        await run_seconds(150, 600)
        elements1, heap1 = await measure()
        snap = await page.evaluate("window.gcsView.snapshot()")
    finally:
        await hub.close()
    assert snap["tick"] == 599
    assert all(a["trail"] == 600 for a in snap["aircraft"])  # full rings: 2 min at 5 Hz
    assert snap["targetTrail"] == 300
    assert snap["events"] == 100
    assert elements1 == elements0, (elements0, elements1)
    assert heap1 - heap0 < 3e6, (heap0, heap1)


@needs_browser
async def test_engage_and_disengage_reach_the_daemon_only_with_the_token(page: Any) -> None:
    overrides = {**web_config(token=TOKEN), "engagement": {"auto_engage": False}}
    async with Harness(overrides=overrides) as h:
        assert h.daemon.web is not None
        await page.goto(h.daemon.web.hub.url)
        await wait_connected(page)
        status = page.locator("#command-result")
        await page.click("#engage")
        await command_status(page, "401")
        assert "refused" in (await status.text_content() or "")
        assert h.daemon.core.operator_engage is False
        await page.fill("#token", "not-the-token")
        await page.click("#engage")
        await command_status(page, "401")
        assert h.daemon.core.operator_engage is False
        await page.fill("#token", TOKEN)
        await page.click("#engage")
        await command_status(page, "200")
        assert h.daemon.core.operator_engage is True
        records = await h.engage()
        assert records[-1]["commanded_sysids"] == [1, 2]
        await page.evaluate("document.getElementById('command-result').dataset.status = ''")
        await page.click("#disengage")
        await command_status(page, "200")
        assert h.daemon.core.phase.value == "latched"
        assert h.daemon.core.operator_engage is False
        await page.wait_for_function(
event_shown("operator disengage"), timeout=5_000)


@needs_browser
async def test_the_token_printed_at_start_works_from_the_url(
    page: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    async with Harness(overrides={**web_config(), "engagement": {"auto_engage": False}}) as h:
        printed = capsys.readouterr().err
        url = next(w for w in printed.split() if w.startswith("http://") and "#token=" in w)
        assert h.daemon.web is not None
        assert url.endswith(h.daemon.web.hub.token)
        await page.goto(url)
        await wait_connected(page)
        assert "#token" not in page.url  # taken from the address bar into the session's storage
        await page.click("#engage")
        await command_status(page, "200")
        assert h.daemon.core.operator_engage is True


@needs_browser
async def test_page_reconnects_after_the_daemon_restarts(page: Any) -> None:
    port = free_tcp_port()
    async with Harness(overrides=web_config(port=port)) as h:
        await page.goto(f"http://127.0.0.1:{port}/")
        first = await wait_connected(page)
        await h.tick()
    await page.wait_for_function(
        "() => document.getElementById('conn').dataset.state === 'lost'", timeout=10_000
    )
    async with Harness(overrides=web_config(port=port)) as h:
        second = await wait_connected(page, first)
        assert second != first
        record = await h.tick()
        await page.wait_for_function("(k) => window.gcsView.model.tick && window.gcsView.model.tick.k === k",
                                     arg=record["k"], timeout=10_000)


def write_run_log(path: Path, ticks: int) -> list[dict[str, Any]]:
    """A run log as the daemon writes it (RunLog), with synthetic ticks and a few events."""
    log = RunLog(path)
    log.meta({"lat_deg": 35.7185, "lon_deg": -120.7623, "alt_m": 250.0}, [1, 2], "minmax",
             {"sample_period_s": 1.0, "future_horizon": 10})
    log.event(None, "info", "daemon started")
    for k in range(ticks):
        log.write(synthetic_record(k, n=2, t0_s=100.0))
        if k == 5:
            log.event(105.0, "warning", "aircraft link lost", sysid=2)
    log.close()
    return [json.loads(line) for line in path.read_text().splitlines() if '"kind":"tick"' in line]


@needs_browser
async def test_replay_plays_the_run_log_and_draws_its_numbers_and_the_truth(
    page: Any, tmp_path: Path
) -> None:
    log_path = tmp_path / "run.jsonl"
    records = write_run_log(log_path, 40)
    truth = [
        {"t_s": r["t_s"], "target_en_m": [5.0 * r["t_s"] - 1.0, 21.0], "target_velocity_en_mps": [5.0, 0.0],
         "wind_en_mps": [1.8, -1.2], "aircraft": [{"sysid": 1, "east_m": 10.0, "north_m": r["t_s"]}]}
        for r in records
    ]
    replay = await open_replay(read_replay(log_path, truth), "run.jsonl", "127.0.0.1", 0)
    try:
        await page.goto(replay.url)
        await page.wait_for_function("() => document.getElementById('replay-bar').hidden === false")
        await page.wait_for_function("() => window.gcsView.player.ticks.length === 40")
        target = records[12]
        await page.evaluate(
            "(t) => { const s = document.getElementById('slider'); s.value = String(t);"
            " s.dispatchEvent(new Event('input')); }", target["t_s"])
        await page.evaluate("() => new Promise((r) => requestAnimationFrame(() => r()))")
        geom = await dom_geometry(page)
        assert_geometry_matches(geom, target)
        assert geom["truth_target"] == pytest.approx([5.0 * target["t_s"] - 1.0, 21.0])
        assert geom["truth_wind"] == {"east": 1.8, "north": -1.2}
        true_ac = await page.evaluate(
            "() => { const c = document.getElementById('truth-ac-1');"
            " return [+c.getAttribute('cx'), +c.getAttribute('cy')]; }"
        )
        assert true_ac == pytest.approx([10.0, target["t_s"]])
        assert len(geom["aircraft"]) == 2
        # back in time rebuilds the picture; the event of t = 105 s is shown only from then on
        await page.evaluate("() => window.gcsView.seek(102)")
        assert not await page.evaluate(event_shown("link lost"))
        await page.select_option("#speed", "30")
        await page.click("#play")
        await page.wait_for_function(
            f"() => window.gcsView.model.tick.k >= 20 && ({event_shown('link lost')})()", timeout=10_000
        )
        await page.select_option("#speed", "1")  # 1x: the 20 s left cannot run out during the check
        await page.evaluate("() => window.gcsView.seek(120)")
        if not await page.evaluate("window.gcsView.player.playing"):  # 30x may have reached the end
            await page.click("#play")
        assert await page.evaluate("window.gcsView.player.playing") is True
        await page.click("#play")  # pause
        assert await page.evaluate("window.gcsView.player.playing") is False
        k = await page.evaluate("window.gcsView.model.tick.k")
        await page.evaluate("() => new Promise((r) => setTimeout(r, 300))")
        assert await page.evaluate("window.gcsView.model.tick.k") == k  # paused means paused
    finally:
        await replay.close()


@pytest.mark.slow
async def test_gcs_view_serves_a_run_log_until_interrupted(tmp_path: Path) -> None:
    log_path = tmp_path / "run.jsonl"
    write_run_log(log_path, 5)
    port = free_tcp_port()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "gcs.cli", "view", str(log_path), "--web", f"127.0.0.1:{port}",
        env=env, stderr=subprocess.PIPE)
    try:
        doc = None
        async with aiohttp.ClientSession() as http:
            for _ in range(300):  # bounded: up to ~30 s for the interpreter to start on a loaded machine
                try:
                    async with http.get(f"http://127.0.0.1:{port}/api/replay") as resp:
                        doc = await resp.json()
                        break
                except aiohttp.ClientConnectionError:
                    await asyncio.sleep(0.1)
        assert doc is not None
        assert len(doc["ticks"]) == 5
        assert doc["ticks"][0]["state"]["fused_cov_en_m2"] is not None
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = await asyncio.wait_for(proc.communicate(), 20)
    assert proc.returncode == 0, err
    assert f"127.0.0.1:{port}".encode() in err
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"kind": "tick"}\n')
    check = await asyncio.create_subprocess_exec(sys.executable, "-m", "gcs.cli", "view", str(bad), env=env,
                                                 stderr=subprocess.DEVNULL)
    assert await asyncio.wait_for(check.wait(), 30) == 2


@needs_browser
@pytest.mark.slow
async def test_the_view_of_the_real_emulator_and_daemon(page: Any, tmp_path: Path) -> None:
    # On a loaded machine the in-process emulator's catch-up bursts can overflow the daemon's receive
    # buffer, and with it the acknowledgements of stream and HOME_POSITION requests: the origin is
    # configured (the emulator's, INTERFACES.md s.1) and the emulator's default streams are used.
    overrides = {
        **web_config(),
        "origin": {"lat_deg": 35.7185, "lon_deg": -120.7623, "alt_m": 250.0},
        "link": {"command_timeout_s": 1.0, "request_streams": False},
    }
    rig = Rig(tmp_path, duration_s=45.0, daemon_overrides=overrides, real_time_factor=6.0)
    checked: dict[str, Any] = {}

    async def look(rig: Rig) -> None:
        # the scenario starts once the daemon is ready, so its view is serving
        assert rig.daemon is not None
        assert rig.daemon.web is not None
        await page.goto(rig.daemon.web.hub.url)
        await wait_connected(page)
        await rig.wait_vehicle_time(35.0)
        await page.wait_for_function(
            "() => document.querySelectorAll('g.aircraft[visibility=visible]').length === 2"
            " && document.getElementById('fused-ellipse').getAttribute('visibility') === 'visible'",
            timeout=10_000,
        )
        geom = await dom_geometry(page)
        record = next(r for r in rig.daemon.tick_records if r["k"] == geom["tick"])
        assert_geometry_matches(geom, record)
        checked["k"] = geom["tick"]
        checked["rows"] = await page.evaluate(
            "() => [...document.querySelectorAll('#aircraft-table tbody tr')].map((tr) => tr.innerText)"
        )

    result = await rig.run(look)
    assert checked["k"] >= 25
    assert len(checked["rows"]) == 2
    assert all("GUIDED" in row and "up" in row for row in checked["rows"]), checked["rows"]
    assert result.daemon.stats()["web"]["connections"] == 1
