"""Telemetry rates held against another party's stream requests, with the real emulator in lockstep:

- beside another GCS: a second GCS's REQUEST_DATA_STREAM (all streams at 4 Hz) sent straight to the
  aircraft mid-run;
- behind a router: a real MAVProxy (PyPI, a dev dependency) between the emulator and the daemon, which
  sends the same request to every vehicle it detects every 15 s of wall time (its default), while the
  daemon engages two aircraft through it.

Either way the daemon notices on each aircraft's clock, re-asserts SET_MESSAGE_INTERVAL, and the
rates it receives (its own .tlog) are back at the configured 10 Hz and stay there. Each run waits (on
vehicle time, bounded on the wall) until every stream was lowered, restored and then held for a few
seconds with no new lowering, so a slow host stretches the run but cannot change the verdict.
"""

from __future__ import annotations

import asyncio
import collections
import functools
import itertools
from pathlib import Path
from typing import Any

import pytest
from emulator_kit import LOOPBACK, Rig, RunResult
from mavproxy_kit import mavproxy, mavproxy_script
from pymavlink import mavutil

from mavlink_io import MavlinkCodec, UdpTransport, dialect

pytestmark = pytest.mark.slow

STREAMS = ("ATTITUDE", "GLOBAL_POSITION_INT")
REASSERTED = "telemetry rate below the requested one: SET_MESSAGE_INTERVAL re-asserted"
RESTORED = "telemetry rate restored"
RATE_HZ = 10.0
HOLD_S = 5.0
#: the daemon finds a lowered stream once most of its window (2 s) is at the new rate, plus a judging
#: period (0.25 s) of aircraft time, and judges it restored one settle (1 s) and one window after
#: re-asserting, plus a judging period; 0.5 s of slack for telemetry late through a loaded router
FIND_MAX_S = 2.0 + 0.25 + 0.5
RESTORE_MAX_S = 1.0 + 2.0 + 0.25 + 0.5
#: the re-assertion reaches the emulator, which applies input at its next tick (lockstep), plus
#: 0.75 s of wall time in a loaded router at a real-time factor of 2
APPLY_MAX_S = 1.0 + 1.5
#: at 4 Hz ATTITUDE comes every 250 ms (and at each tick); at 10 Hz on a 100 ms grid (a lost message
#: makes 200 ms): 250 ms intervals are the signature of the other party's request
LOWERED_INTERVAL_MS = 250


def rate_events(
    events: list[dict[str, Any]], after_s: float
) -> dict[tuple[int, str], list[tuple[float, str, float]]]:
    """(t_s, what, stream_hz) of the rate verdicts per (sysid, message) from ``after_s`` on."""
    out: dict[tuple[int, str], list[tuple[float, str, float]]] = collections.defaultdict(list)
    for e in events:
        if e["what"] in (REASSERTED, RESTORED) and e["t_s"] is not None and e["t_s"] >= after_s:
            out[(e["sysid"], e["message"])].append((e["t_s"], e["what"], e["stream_hz"] or 0.0))
    return out


def at_4_hz(what: str, stream_hz: float) -> bool:
    """A re-assertion against a stream that came at 4 Hz (the request), not one that lost packets."""
    return what == REASSERTED and stream_hz <= 6.0


def engaged_since_s(rig: Rig, sysids: tuple[int, ...]) -> float | None:
    """t_s of the first tick that commanded every aircraft."""
    assert rig.daemon is not None
    return next((r["t_s"] for r in rig.daemon.tick_records if r["commanded_sysids"] == list(sysids)), None)


async def hold_after_lowering(rig: Rig, sysids: tuple[int, ...], after_s: float | None = None) -> float:
    """Scenario end: after ``after_s`` (None: engagement) every aircraft's ATTITUDE was found at 4 Hz
    and re-asserted, every stream's latest verdict is "restored", and that held ``HOLD_S`` s; returns
    ``after_s``. (GLOBAL_POSITION_INT comes at each detection too, so at 4 Hz it may not look low.)"""
    while True:
        await asyncio.sleep(0.05)
        assert rig.daemon is not None
        since = engaged_since_s(rig, sysids) if after_s is None else after_s
        if since is None:
            continue
        by_stream = rate_events(rig.daemon.events, since)
        if not all(any(at_4_hz(w, hz) for _, w, hz in by_stream[(s, "ATTITUDE")]) for s in sysids):
            continue
        keys = [k for k in by_stream if k[0] in sysids]
        if not all(by_stream[k][-1][1] == RESTORED for k in keys):
            continue
        if rig.vehicle_time_s() - max(by_stream[k][-1][0] for k in keys) >= HOLD_S:
            assert rig.emu is not None
            rig.emu.request_stop()
            return since


def received_times_ms(tlog: Path) -> dict[tuple[int, str], list[int]]:
    """time_boot_ms of every ATTITUDE / GLOBAL_POSITION_INT the daemon received, per aircraft."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    out: dict[tuple[int, str], list[int]] = collections.defaultdict(list)
    try:
        for _ in range(2_000_000):
            msg = conn.recv_match()
            if msg is None:
                break
            if msg.get_type() in STREAMS and msg.get_srcComponent() == 1:
                out[(msg.get_srcSystem(), msg.get_type())].append(int(msg.time_boot_ms))
    finally:
        conn.close()
    return {k: sorted(set(v)) for k, v in out.items()}


def lowered_stretches_s(times_ms: list[int], since_s: float) -> list[tuple[float, float]]:
    """(first, last) instants of each cluster of 250 ms intervals after ``since_s`` (clusters more
    than 3 s apart), from the ATTITUDE times the daemon received [s]."""
    out: list[tuple[float, float]] = []
    for a, b in itertools.pairwise(times_ms):
        if b - a != LOWERED_INTERVAL_MS or a < 1000 * since_s:
            continue
        if out and a * 1e-3 - out[-1][1] <= 3.0:
            out[-1] = (out[-1][0], b * 1e-3)
        else:
            out.append((a * 1e-3, b * 1e-3))
    return out


def assert_rates_held(result: RunResult, tmp_path: Path, sysids: tuple[int, ...], since_s: float) -> None:
    """After ``since_s`` the other party lowered the streams (the daemon's .tlog shows ATTITUDE at 4 Hz),
    the daemon found each lowering and re-asserted it promptly, and it received the configured rates
    at the end."""
    by_stream = rate_events(result.events, since_s)
    times = received_times_ms(tmp_path / "run.tlog")
    for s in sysids:
        stretches = lowered_stretches_s(times[(s, "ATTITUDE")], since_s)
        assert stretches, (s, "ATTITUDE never at 4 Hz after", since_s)
        found = [t for t, w, hz in by_stream[(s, "ATTITUDE")] if at_4_hz(w, hz)]
        assert found, (s, by_stream[(s, "ATTITUDE")])
        for first, last in stretches:
            # every 4 Hz stretch was undone promptly: found, re-asserted and applied by the emulator
            # (or undone sooner by a re-assertion against packets lost on a loaded host)
            assert last - first <= FIND_MAX_S + APPLY_MAX_S, (s, stretches, found)
        for m in STREAMS:
            history = by_stream[(s, m)]
            for (t0, w0, hz0), (t1, w1, _) in itertools.pairwise(history):
                if at_4_hz(w0, hz0):  # one re-assertion undid the request
                    assert w1 == RESTORED, (s, m, history)
                    assert t1 - t0 <= RESTORE_MAX_S, (s, m, history)
            assert not history or history[-1][1] == RESTORED, (s, m, history)
            # the daemon received the configured rate over the last HOLD_S s of the aircraft's time
            t = times[(s, m)]
            held = sum(1 for x in t if t[-1] - 1000 * HOLD_S < x <= t[-1]) / HOLD_S
            assert held >= 0.9 * RATE_HZ, (s, m, held)
    assert sum(1 for r in result.ticks if r["commanded_sysids"] == list(sysids)) >= 10
    assert result.daemon.link is not None
    stats = result.daemon.link.stats
    assert stats.unroutable_sends == 0
    assert stats.routes.conflicts == 0
    assert stats.routes.conflicting_packets == 0
    assert result.daemon.stats()["telemetry_rates"][sysids[0]]["ATTITUDE"]["reasserts"] >= 1


async def second_gcs_requests_4_hz(rig: Rig, at_s: float) -> None:
    """Another GCS (its own socket, sysid 254) asks every aircraft for all streams at 4 Hz."""
    await rig.wait_vehicle_time(at_s)
    assert rig.emu is not None
    codec = MavlinkCodec(254, 190)
    sock = await UdpTransport.open((LOOPBACK, 0))
    try:
        for sysid, address in enumerate(rig.emu.addresses, start=1):
            msg = dialect.MAVLink_request_data_stream_message(sysid, 1, dialect.MAV_DATA_STREAM_ALL, 4, 1)
            sock.send_to(codec.pack(msg), address)
    finally:
        sock.close()


async def test_rates_lowered_by_a_second_gcs_are_reasserted_and_held(tmp_path: Path) -> None:
    # a moderate real-time factor: the in-process emulator's free run (warm-up) at 12x loses packets
    rig = Rig(tmp_path, duration_s=300.0, real_time_factor=4.0, wall_limit_s=150.0)
    inject_s = 40.0

    async def scenario(r: Rig) -> None:
        await second_gcs_requests_4_hz(r, inject_s)
        await hold_after_lowering(r, (1, 2), inject_s)

    result = await rig.run(scenario)
    assert_rates_held(result, tmp_path, (1, 2), inject_s)


@pytest.mark.skipif(
    mavproxy_script() is None,
    reason="MAVProxy is not installed (a dev dependency: scripts/install.sh dev, or pip install MAVProxy)",
)
async def test_two_aircraft_engaged_through_mavproxy_with_rates_held(tmp_path: Path) -> None:
    # MAVProxy's request comes every 15 s of WALL time: a moderate real-time factor makes it land
    # after engagement (about 10 s of wall time), and the run ends as soon as the rates were held
    # after it; at most 2x real time, so that a loaded router's wall delays stay short on the
    # aircraft's clock
    rig = Rig(
        tmp_path,
        duration_s=600.0,
        real_time_factor=2.0,
        wall_limit_s=240.0,
        router=functools.partial(mavproxy, workdir=tmp_path / "mavproxy"),
        # MAVProxy handles a packet per loop turn: on a loaded host a command's round trip through it
        # exceeds the kit's 0.3 s (a routed link wants the longer timeouts a radio does)
        daemon_overrides={"link": {"command_timeout_s": 1.0}},
    )
    since: list[float] = []

    async def scenario(r: Rig) -> None:
        since.append(await hold_after_lowering(r, (1, 2)))

    result = await rig.run(scenario)
    assert_rates_held(result, tmp_path, (1, 2), since[0])
    # both aircraft were heard behind MAVProxy's one address, and commanded through it
    link = result.daemon.link
    assert link is not None
    assert link.routes[1].address == link.routes[2].address
    assert result.emulator.world.slots[0].modes.mode_name == "GUIDED"
    assert result.emulator.world.slots[1].modes.mode_name == "GUIDED"
