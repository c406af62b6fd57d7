"""The daemon flying two genuine ArduPlane SITL aircraft (ArduPilot's flight code), judged by the
autopilots' own telemetry.

One team for the whole module (start, take-off and the planner's warm-up are the expensive part): the
project's launcher takes two SITL aircraft off into a loiter at 40 / 45 m, the payload plays the
ground target (7.5 m/s East after a warm-up) and the cameras, and the daemon (in this process, real
UDP on loopback) engages. The tests run in order on that one flight: connection and origin,
engagement in GUIDED, roll setpoints honoured, TECS holding altitude, bounded tracking over >= 120
simulated seconds, an operator's mode change, stale detections, the cameras switched to MQTT (a real
broker between payload and daemon), and a killed and restarted autopilot. Each check reads the
autopilot's own messages on the launcher's port (SERIAL2), never the daemon's view of them. Bounds
are on vehicle time; waits are on conditions with wall bounds that scale with the speed-up.
"""

from __future__ import annotations

import asyncio
import math
import statistics
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import pytest_asyncio
from sitl_kit import SITL_PATHS, SPEEDUP, STEP_TIMEOUT_SCALE, requires_sitl

from autopilot_sim.config import TargetConfig
from autopilot_sim.sitl import MODE_GUIDED, MODE_LOITER, SitlAircraftConfig, SitlTeam, SitlTeamConfig
from autopilot_sim.sitl.identify import fit_heading_rate
from autopilot_sim.sitl.measured import SITL_HEADING_RATE_GAIN_MPS2
from autopilot_sim.sitl.mqtt_cameras import MqttBroker
from autopilot_sim.sitl.payload import Payload, PayloadConfig
from experiments.sitl import SITL_ALTITUDES_M, gcs_overrides_for_sitl, sitl_team_defaults
from gcs.config import GcsConfig, LinkConfig
from gcs.daemon import Daemon
from mavlink_io import dialect
from mqtt_broker import running_broker

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.slow,
    requires_sitl,
    pytest.mark.asyncio(loop_scope="module"),
    pytest.mark.timeout(1800),  # the first test includes the team's start (and a cold planner build)
]

WARMUP_S = 15.0  # the target waits this long after the hand-over [s of vehicle time]


@dataclass
class Flight:
    """The module's one flight."""

    daemon: Daemon
    team: SitlTeam
    payload: Payload
    handover_ref_s: float
    ticks: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    truth: list[tuple[float, dict[int, float], float | None]] = field(default_factory=list)

    def link(self, sysid: int) -> Any:
        return self.team.aircraft[sysid].link

    def ref_now_s(self) -> float:
        t = self.payload.reference_time_s()
        assert t is not None
        return t

    async def wait(
        self, what: str, condition: Callable[[], bool], vehicle_s: float, wall_base_s: float = 30.0
    ) -> None:
        """Wait until ``condition()``; fail naming ``what`` after a wall bound worth ``vehicle_s``."""
        bound = STEP_TIMEOUT_SCALE * (wall_base_s + 4.0 * vehicle_s / SPEEDUP)
        deadline = time.monotonic() + bound
        while not condition():
            if time.monotonic() > deadline:
                pytest.fail(f"{what}: not within {bound:.0f} s wall ({vehicle_s:.0f} s of vehicle time)")
            await asyncio.sleep(0.05)

    async def wait_vehicle_s(self, seconds: float) -> None:
        """Let ``seconds`` of reference (vehicle) time pass."""
        end = self.ref_now_s() + seconds
        await self.wait(f"{seconds:.0f} s of vehicle time", lambda: self.ref_now_s() >= end, seconds)

    def mode(self, sysid: int) -> int | None:
        hb = self.link(sysid).heartbeat
        return None if hb is None else hb.custom_mode

    async def both_tracking(self) -> None:
        """Precondition of the tests that change something: both aircraft in GUIDED and commanded
        (the operator re-engages if an earlier test left one out)."""
        def tracking() -> bool:
            streamer = self.daemon.streamer
            return all(self.mode(s) == MODE_GUIDED and streamer.command(s) is not None for s in (1, 2))

        if not tracking():
            self.payload.send_detections = True
            self.daemon.operator_command("engage")
        await self.wait("both aircraft in GUIDED and commanded", tracking, 60.0)

    def engaged_ticks(self, since_s: float) -> list[dict[str, Any]]:
        return [r for r in self.ticks if r["t_s"] >= since_s and r["phase"] == "engaged"]


async def _record(flight: Flight) -> None:
    ticks, events = flight.daemon.subscribe_ticks(), flight.daemon.subscribe_events()

    async def pump(q: asyncio.Queue[dict[str, Any]], out: list[dict[str, Any]], on: bool) -> None:
        while True:
            r = await q.get()
            out.append(r)
            if on:
                _truth_sample(flight, r)

    async with asyncio.TaskGroup() as tg:
        tg.create_task(pump(ticks, flight.ticks, True), name="record-ticks")
        tg.create_task(pump(events, flight.events, False), name="record-events")


def _truth_sample(flight: Flight, tick: dict[str, Any]) -> None:
    """At each tick: the true 3-D distance of each aircraft to the target, and the estimate's error."""
    tgt = flight.payload.target_state
    r: dict[int, float] = {}
    for s in (1, 2):
        a = flight.payload.aircraft_state(s)
        if a is not None:
            r[s] = math.sqrt((a.north_m - tgt.north_m) ** 2 + (a.east_m - tgt.east_m) ** 2 + a.down_m**2)
    est = tick.get("target_estimate_en_m")
    err = None if est is None else math.hypot(est[0] - tgt.east_m, est[1] - tgt.north_m)
    flight.truth.append((tick["t_s"], r, err))


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def flight(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[Flight]:
    assert not isinstance(SITL_PATHS, str)
    binary, defaults = SITL_PATHS
    run_dir = tmp_path_factory.mktemp("sitl")
    async with running_broker() as broker_port:
        async for f in _fly(run_dir, binary, defaults, broker_port):
            yield f


async def _fly(run_dir: Any, binary: Any, defaults: Any, broker_port: int) -> AsyncIterator[Flight]:
    overrides = gcs_overrides_for_sitl(SPEEDUP)
    config = GcsConfig(link=LinkConfig(listen=("127.0.0.1:0",))).with_overrides(
        {
            **overrides,
            "recorder": {"run_log": str(run_dir / "run.jsonl"), "tlog": str(run_dir / "gcs.tlog")},
            # a solve that overruns its wall budget on a loaded host falls back to the previous plan
            # (the paper's rule); the product's latch after 5 in a row would end the whole flight
            "safety": {"max_consecutive_failures": 1_000_000},
            "mqtt": {"enabled": True, "port": broker_port, "topic_prefix": "sitl"},
        }
    )
    daemon = Daemon(config)
    daemon_task = asyncio.get_running_loop().create_task(daemon.run(), name="daemon")
    await asyncio.wait_for(daemon.ready.wait(), 30.0)
    gcs = daemon.local_addresses[0]
    # the planners are compiled once per parameter set (cached on disk): wait for that first
    await asyncio.wait_for(daemon.planner_ready.wait(), 1800.0)
    team_cfg = SitlTeamConfig(
        binary=binary,
        defaults=defaults,
        aircraft=(
            SitlAircraftConfig(1, SITL_ALTITUDES_M[0]),
            SitlAircraftConfig(2, SITL_ALTITUDES_M[1], east_m=50.0),
        ),
        gcs=gcs,
        run_dir=run_dir,
        speedup=SPEEDUP,
        step_timeout_scale=STEP_TIMEOUT_SCALE,
        **sitl_team_defaults(),
    )
    payload = Payload(
        PayloadConfig(
            sysids=(1, 2),
            origin=team_cfg.origin,
            gcs=gcs,
            target=TargetConfig(speed_mps=0.0),
            speedup=SPEEDUP,
            send_detections=False,
            truth_log=run_dir / "truth.jsonl",
            mqtt=MqttBroker(port=broker_port, topic_prefix="sitl"),
        )
    )
    await payload.start()
    team = SitlTeam(team_cfg, payload.serial1_addresses)
    recorder: asyncio.Task[None] | None = None
    try:
        await team.__aenter__()
        for a in team.aircraft.values():
            await a.link.request_interval(dialect.MAVLINK_MSG_ID_ATTITUDE, 10.0)
        t0 = payload.reference_time_s()
        assert t0 is not None
        payload.restart_target(TargetConfig(speed_mps=7.5, heading_deg=90.0, start_time_s=t0 + WARMUP_S))
        payload.send_detections = True
        f = Flight(daemon, team, payload, t0)
        recorder = asyncio.get_running_loop().create_task(_record(f), name="recorder")
        yield f
    finally:
        daemon.request_stop()
        await asyncio.wait_for(daemon_task, 60.0)
        if recorder is not None:
            recorder.cancel()
        team.stop()
        await payload.stop()
        team.remove_logs()


async def test_connects_and_takes_the_origin_from_home_position(flight: Flight) -> None:
    link = flight.link(1)
    await link.command(dialect.MAV_CMD_REQUEST_MESSAGE, (dialect.MAVLINK_MSG_ID_HOME_POSITION,))
    await flight.wait("HOME_POSITION on the launcher's port", lambda: "HOME_POSITION" in link.latest, 10.0)
    await flight.wait("the daemon's origin", lambda: flight.daemon.core.frame is not None, 10.0)
    home = link.latest["HOME_POSITION"]
    origin = flight.daemon.core.frame.origin.as_dict()  # type: ignore[union-attr]
    # ArduPlane sets home again when it arms (the daemon may have heard the first one): a few cm
    assert origin["lat_deg"] == pytest.approx(home.latitude * 1e-7, abs=1e-6)
    assert origin["lon_deg"] == pytest.approx(home.longitude * 1e-7, abs=1e-6)
    assert origin["alt_m"] == pytest.approx(home.altitude * 1e-3, abs=0.5)
    # and it is where the launcher put aircraft 1 (the payload's truth frame)
    assert origin["lat_deg"] == pytest.approx(flight.team.config.origin.lat_deg, abs=2e-6)
    assert origin["lon_deg"] == pytest.approx(flight.team.config.origin.lon_deg, abs=2e-6)


async def test_engages_both_aircraft_in_guided_confirmed_by_their_heartbeats(flight: Flight) -> None:
    await flight.wait(
        "both autopilots report GUIDED (15) and the daemon streams setpoints to both",
        lambda: all(flight.mode(s) == MODE_GUIDED and flight.daemon.streamer.command(s) is not None
                    for s in (1, 2)),
        90.0,
    )
    assert any(e["what"] == "engaging" for e in flight.events)


def _best_lag(cmd_t: np.ndarray, cmd: np.ndarray, t: np.ndarray, roll: np.ndarray) -> tuple[float, float]:
    """Lag [s] minimising the RMS of roll(t) - cmd(t - lag) (zero-order hold), and that RMS [rad]."""
    best = (math.inf, math.nan)
    for lag in np.arange(0.0, 2.01, 0.05):
        idx = np.searchsorted(cmd_t, t - lag, side="right") - 1
        ok = idx >= 0
        rms = float(np.sqrt(np.mean((roll[ok] - cmd[idx[ok]]) ** 2)))
        if rms < best[0]:
            best = (rms, float(lag))
    return best[1], best[0]


async def test_roll_setpoints_are_honoured_with_the_right_sign_and_a_short_lag(flight: Flight) -> None:
    await flight.wait(
        "40 s of engaged ticks", lambda: len(flight.engaged_ticks(flight.handover_ref_s)) >= 40, 120.0
    )
    for s in (1, 2):
        offset = flight.daemon.clocks.offsets()[s]
        cmd_t, cmd = [], []
        for r in flight.engaged_ticks(flight.handover_ref_s):
            if s in r["commanded_sysids"] and r["roll_cmd_mav_rad"] is not None:
                # in force from when the daemon sent it (its wall latency after the tick, on vehicle time)
                cmd_t.append(r["t_s"] + (r["latency_s"] or 0.0) * SPEEDUP)
                cmd.append(r["roll_cmd_mav_rad"][r["sysids"].index(s)])
        assert len(cmd) >= 30, f"aircraft {s}: only {len(cmd)} commanded ticks"
        att = [(a.time_boot_ms - offset) * 1e-3 for a in flight.link(s).attitudes]
        roll = [a.roll_rad for a in flight.link(s).attitudes]
        t = np.array(att)
        keep = (t >= cmd_t[0] + 1.0) & (t <= cmd_t[-1])
        t, r_arr = t[keep], np.array(roll)[keep]
        lag, rms = _best_lag(np.array(cmd_t), np.array(cmd), t, r_arr)
        idx = np.searchsorted(np.array(cmd_t), t - lag, side="right") - 1
        c = np.array(cmd)[idx]
        big = np.abs(c) > math.radians(5.0)
        agree = float(np.mean(np.sign(c[big]) == np.sign(r_arr[big])))
        # ArduPlane's roll loop: ~0.2 s dead time, ~0.3 s time constant, 90 deg/s rate limit on the
        # planner's +-35 deg reversals (docs/SITL.md); 0.45-0.5 s measured at speed-up 1, up to 1.25 s
        # at speed-up 2 on a loaded host (the daemon's latency is estimated from the wall)
        assert 0.1 <= lag <= 1.5, f"aircraft {s}: best-fit lag {lag:.2f} s"
        assert agree >= 0.9, f"aircraft {s}: sign agreement {agree:.1%}"
        assert math.degrees(rms) <= 10.0, f"aircraft {s}: RMS {math.degrees(rms):.1f} deg at lag {lag:.2f} s"


async def test_tecs_holds_each_aircraft_at_its_altitude_while_engaged(flight: Flight) -> None:
    engaged = [r["t_s"] for r in flight.engaged_ticks(flight.handover_ref_s)]
    assert len(engaged) >= 30
    for s, h in zip((1, 2), SITL_ALTITUDES_M, strict=True):
        offset = flight.daemon.clocks.offsets()[s]
        alts = [p.relative_alt_m for p in flight.link(s).positions
                if engaged[0] + 5.0 <= (p.time_boot_ms - offset) * 1e-3 <= engaged[-1]]
        assert len(alts) >= 20
        span = f"aircraft {s}: altitude {min(alts):.1f}..{max(alts):.1f} m"
        assert max(abs(a - h) for a in alts) <= 8.0, span
        assert abs(statistics.fmean(alts) - h) <= 3.0


async def test_tracks_the_moving_target_for_120_simulated_seconds(flight: Flight) -> None:
    start = flight.handover_ref_s + WARMUP_S
    await flight.wait(
        "140 s of ticks after the target started",
        lambda: bool(flight.truth) and flight.truth[-1][0] >= start + 141.0,
        max(0.0, start + 141.0 - flight.ref_now_s()),
    )
    window = [(t, r, e) for t, r, e in flight.truth if start + 20.0 <= t]
    assert window[-1][0] - window[0][0] >= 120.0
    dist = [max(r.values()) for _, r, _ in window if len(r) == 2]
    errs = [e for _, _, e in window if e is not None]
    # the paper's constant-velocity case: max r 169 m, estimation error 5.7 m (Table 3); SITL's
    # 300 s runs: 156-169 m (docs/SITL.md). The bound leaves room for slow solves on a loaded host
    # (275 m seen at load average 15); a lost track would be 900 m behind the target by the end
    assert max(dist) <= 350.0, f"max distance {max(dist):.0f} m"
    assert statistics.fmean(dist) <= 130.0
    assert statistics.fmean(errs) <= 15.0, f"mean estimation error {statistics.fmean(errs):.1f} m"
    ticks = [r for r in flight.engaged_ticks(start + 20.0)]
    planned = [r for r in ticks if r["status"] not in ("warming_up", "no_measurement")]
    assert planned, "no planned tick"
    # no engaged tick without setpoints for the team
    assert all(set(r["commanded_sysids"]) == {1, 2} for r in planned), "a tick without setpoints"


async def test_the_planners_heading_rate_gain_is_what_arduplane_flies(flight: Flight) -> None:
    """alpha_g of eq. (2) as the SITL runs configure it (SITL_HEADING_RATE_GAIN_MPS2), against a fit
    of the autopilot's own course rate and roll over the engaged flight so far."""
    engaged = [r["t_s"] for r in flight.engaged_ticks(flight.handover_ref_s)]
    assert len(engaged) >= 100
    for s in (1, 2):
        link, offset = flight.link(s), flight.daemon.clocks.offsets()[s]
        pos = [p for p in link.positions if engaged[0] <= (p.time_boot_ms - offset) * 1e-3 <= engaged[-1]]
        t = np.array([p.time_boot_ms for p in pos]) * 1e-3
        att_t = np.array([a.time_boot_ms for a in link.attitudes]) * 1e-3
        roll = np.interp(t, att_t, [a.roll_rad for a in link.attitudes])
        fit = fit_heading_rate(t, [p.v_north_mps for p in pos], [p.v_east_mps for p in pos], roll)
        what = f"aircraft {s}: alpha_g {fit.gain_mps2:.2f} m/s^2, coordination {fit.coordination:.3f}"
        assert fit.gain_mps2 == pytest.approx(SITL_HEADING_RATE_GAIN_MPS2, rel=0.1), what
        # ArduPlane SITL's airframe turns markedly below the coordinated-turn rate (docs/SITL.md)
        assert 0.65 <= fit.coordination <= 0.85, what


async def test_detections_over_mqtt_keep_both_aircraft_commanded(flight: Flight) -> None:
    await flight.both_tracking()
    assert flight.daemon.mqtt is not None
    flight.payload.detections_via = "mqtt"
    t_switch = flight.ref_now_s()

    def fed_by_mqtt() -> list[dict[str, Any]]:
        return [r for r in flight.engaged_ticks(t_switch + 1.0)
                if r["detections"] and {d["source"] for d in r["detections"]} == {"mqtt"}]

    try:
        await flight.wait("15 engaged ticks fed only by MQTT detections",
                          lambda: len(fed_by_mqtt()) >= 15, 20.0)
    finally:
        flight.payload.detections_via = "mavlink"
    ticks = fed_by_mqtt()
    assert all(set(r["commanded_sysids"]) == {1, 2} for r in ticks), "a tick without setpoints"
    # both cameras are heard, each detection stamped on its aircraft's boot clock at the picture: its
    # age at the tick is about that of a 5 Hz camera's latest frame (one taken up to a fifth of the
    # camera's interval after the tick's instant, or after the aircraft state planned from, belongs to
    # the tick and is slightly younger; a later one, which a tick planned late on a loaded machine
    # had taken, is never put at k); a clock mapped wrong is seconds off
    assert {d["sysid"] for r in ticks for d in r["detections"]} == {1, 2}
    ages = [d["age_s"] for r in ticks for d in r["detections"]]
    assert min(ages) >= -0.5, f"detection ages from {min(ages):.2f} s"
    assert max(ages) <= 1.0, f"detection ages up to {max(ages):.2f} s"
    errs = [e for t, _, e in flight.truth if e is not None and ticks[0]["t_s"] <= t <= ticks[-1]["t_s"]]
    assert errs
    assert statistics.fmean(errs) <= 15.0, f"mean estimation error {statistics.fmean(errs):.1f} m"


async def test_an_operators_mode_change_stops_the_commanding_of_that_aircraft(flight: Flight) -> None:
    await flight.both_tracking()
    other = flight.link(2)
    since = time.monotonic()
    await other.command(dialect.MAV_CMD_DO_SET_MODE, (dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_LOITER))
    await flight.wait("aircraft 2 reports LOITER", lambda: flight.mode(2) == MODE_LOITER, 10.0)
    await flight.wait("the daemon stops streaming to aircraft 2",
                      lambda: flight.daemon.streamer.command(2) is None, 10.0)
    t_change = flight.ref_now_s()
    # aircraft 1 goes on alone (after a fresh planner warm-up on a daemon that restarts its estimator
    # on a team change: issue 9's estimation-window work removes that gap)
    await flight.wait(
        "aircraft 1 commanded alone",
        lambda: any(r["t_s"] > t_change + 1.0 and r["commanded_sysids"] == [1] for r in flight.ticks),
        20.0,
    )
    await flight.wait_vehicle_s(3.0)
    later = [r for r in flight.ticks if r["t_s"] > t_change + 1.0]
    assert all(2 not in r["commanded_sysids"] for r in later)
    assert all(h.custom_mode == MODE_LOITER for h in other.heartbeats if h.wall_s > since + 1.0)
    # the operator hands it back
    flight.daemon.operator_command("engage")
    await flight.wait("aircraft 2 back in GUIDED and commanded",
                      lambda: flight.mode(2) == MODE_GUIDED and flight.daemon.streamer.command(2) is not None,
                      60.0)


async def test_stale_detections_stop_all_commanding_and_arduplane_flies_its_own_navigation(
    flight: Flight,
) -> None:
    await flight.both_tracking()
    n_events = len(flight.events)
    flight.payload.send_detections = False
    await flight.wait(
        "the daemon reports the target lost and stops commanding",
        lambda: any(e["what"].startswith("target not seen") for e in flight.events[n_events:])
        and not flight.daemon.streamer.sysids,
        10.0,
    )
    last_cmd = {}
    for r in reversed(flight.ticks):
        if r["roll_cmd_mav_rad"] is not None:
            last_cmd = dict(zip(r["sysids"], r["roll_cmd_mav_rad"], strict=True))
            break
    sent = flight.daemon.setpoints_sent
    t_stop = flight.ref_now_s()
    await flight.wait_vehicle_s(20.0)
    assert flight.daemon.setpoints_sent == sent, "setpoints were sent after the stop"
    for s in (1, 2):
        offset = flight.daemon.clocks.offsets()[s]
        after = [a.roll_rad for a in flight.link(s).attitudes
                 if t_stop + 4.0 <= (a.time_boot_ms - offset) * 1e-3 <= t_stop + 20.0]
        assert len(after) >= 50
        # after its 3 s hold the roll is ArduPlane's own (guided loiter), not the last setpoint
        assert max(abs(r - last_cmd.get(s, 0.0)) for r in after) > math.radians(5.0)
        assert flight.mode(s) == MODE_GUIDED
    flight.payload.send_detections = True
    await flight.wait("commanding resumes", lambda: set(flight.daemon.streamer.sysids) == {1, 2}, 60.0)


async def test_a_killed_and_restarted_autopilot_is_reacquired(flight: Flight) -> None:
    flight.team.kill(2)
    await flight.wait("the daemon stops commanding the dead aircraft",
                      lambda: flight.daemon.streamer.command(2) is None, 10.0)
    craft = await flight.team.restart(2)
    assert craft.restarts == 1
    await flight.wait(
        "the restarted aircraft 2 is in GUIDED and commanded again",
        lambda: flight.mode(2) == MODE_GUIDED and flight.daemon.streamer.command(2) is not None,
        20.0,
        wall_base_s=10.0,
    )
