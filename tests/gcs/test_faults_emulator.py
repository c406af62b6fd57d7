"""Fault tests of the daemon against the real emulator over loopback UDP (lockstep, kinematic airframe,
in-process so emulator truth can be read): packet loss, a link outage, garbage datagrams, a detection
dropout, an operator mode change and an unsigned injector under signing. Assertions use the run log,
the truth log and the emulator's own counters, never printed output."""

from __future__ import annotations

import math
import os
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from emulator_kit import (
    ID_CAMERA_TRACKING_GEO_STATUS,
    LOOPBACK,
    Rig,
    RunResult,
    message_dropout,
    outage,
    random_loss,
)

from gcs.frames import quaternion_from_euler
from mavlink_io import MavlinkCodec, SigningConfig, dialect

# A run is bounded by Rig.wall_limit_s; the timeout turns any hang into a failure, not a stuck suite.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]

ROLL_LIMIT = math.radians(35.0) + 1e-9
GUIDED, LOITER = 15, 12


def distances_to_target(result: RunResult, t_from: float, t_to: float) -> list[float]:
    target = {round(r["t_s"], 1): r for r in result.truth if r["kind"] == "target"}
    out = []
    for r in result.truth:
        if r["kind"] == "aircraft" and t_from <= r["t_s"] < t_to:
            tgt = target.get(round(r["t_s"], 1))
            if tgt is not None:
                out.append(math.hypot(r["east_m"] - tgt["east_m"], r["north_m"] - tgt["north_m"]))
    return out


def dump(result: RunResult) -> None:
    if os.environ.get("GCS_TEST_DEBUG"):
        for e in result.events:
            print(
                "EV",
                e["t_s"],
                e["what"],
                {k: v for k, v in e.items() if k not in ("kind", "t_s", "what", "wall_time", "stats")},
            )
        for e in result.emulator_events():
            print("EMU", e)
        for t in result.ticks:
            print("TICK", t["k"], t["sysids"], t["commanded_sysids"], t["status"], t["latency_s"])
        print("lockstep timeouts", result.emulator.lockstep_timeouts, "wall", result.wall_s)


def assert_common_safety(result: RunResult) -> None:
    """Every command within the roll limit; the daemon logged its own clean stop."""
    for t in result.ticks:
        assert all(abs(u) <= ROLL_LIMIT for u in (t["roll_cmd_mav_rad"] or []))
    assert result.events[-1]["what"] == "daemon stopped"


def ticks_between(result: RunResult, t_from: float, t_to: float) -> list[dict[str, Any]]:
    return [t for t in result.ticks if t_from <= t["t_s"] < t_to]


def modes_between(result: RunResult, sysid: int, t_from: float, t_to: float) -> set[str]:
    return {r["mode"] for r in result.truth_aircraft(sysid) if t_from <= r["t_s"] < t_to}


async def test_twenty_percent_packet_loss_both_ways(tmp_path: Path) -> None:
    rig = Rig(
        tmp_path,
        duration_s=50.0,
        relay=True,
        drop=random_loss(0.2, seed=3),
        lockstep_timeout_s=1.0,
        daemon_overrides={"engagement": {"tick_wait_s": 0.15}},
    )
    result = await rig.run()
    dump(result)
    assert rig.relay_obj is not None
    stats = rig.relay_obj.stats
    # the link really lost a fifth of the packets each way: each datagram is dropped with probability
    # 0.2, so the observed fraction over n datagrams is within 4.5 binomial standard deviations of it
    # (a false alarm once in 10^5 runs; a fixed 0.15-0.25 band failed about 1 run in 20 on the ~400
    # downlink datagrams of a loaded run, whose count depends on the wall-clock setpoint repeats)
    for dropped, total in ((stats.dropped_up, stats.up), (stats.dropped_down, stats.down)):
        assert total >= 200
        assert abs(dropped / total - 0.2) < 4.5 * math.sqrt(0.2 * 0.8 / total), (dropped, total)
    # engagement over this link: each aircraft's GUIDED is confirmed once a DO_SET_MODE and a HEARTBEAT
    # get through (a lost one costs a retry or a new request at the next tick), after the warm-up
    confirmed = {e["sysid"]: e["t_s"] for e in reversed(result.events)
                 if e["what"] == "control mode confirmed by HEARTBEAT"}
    assert set(confirmed) == {1, 2}
    engaged_s = max(confirmed.values())
    assert engaged_s <= 25.0
    late = ticks_between(result, engaged_s + 1.0, 50.0)
    # a tick whose telemetry is partly lost is still planned (after the tick wait, with the latest
    # states), so nearly every tick from then on is planned and both aircraft commanded
    assert len(late) >= 0.94 * (50.0 - engaged_s - 1.0)
    assert sum(t["commanded_sysids"] == [1, 2] for t in late) >= 0.9 * len(late)
    # truth: the aircraft stayed in GUIDED (never fell back) and near the target
    for s in (1, 2):
        assert modes_between(result, s, engaged_s + 1.0, 50.0) == {"GUIDED"}
    assert max(distances_to_target(result, 15.0, 50.0)) < 200.0
    # lost setpoints are repeated on the wall clock, so once engaged lockstep almost never waits for its
    # timeout (without the repeats about a third of the ticks would: 1 - 0.8^2 of them lose a setpoint).
    # Engagement over this link costs a few timeouts (a lost mode HEARTBEAT or ACK delays the first
    # setpoints while the aircraft, already in GUIDED, holds the clock).
    held = [int(e["what"].rsplit(" ", 1)[1]) for e in result.emulator_events()
            if e["what"].startswith("lockstep timeout at tick")]
    assert len(held) == result.emulator.lockstep_timeouts
    assert sum(k >= engaged_s + 5.0 for k in held) <= 1, held
    assert len(held) <= 6, held
    assert_common_safety(result)


async def test_five_second_outage_of_one_aircraft_and_recovery(tmp_path: Path) -> None:
    rig = Rig(tmp_path, duration_s=75.0, relay=True, drop=outage(2, 30_000, 35_000))
    result = await rig.run()
    dump(result)
    events = result.events
    assert [e for e in events if e["what"] == "control mode confirmed by HEARTBEAT"][-1]["t_s"] < 30.0
    stale = [e for e in events if e["what"].startswith("aircraft telemetry stale") and e["sysid"] == 2]
    assert stale
    assert 30.0 <= stale[0]["t_s"] <= 32.5
    # aircraft 1 kept being served: ticks kept coming during the outage, planned for aircraft 1 alone
    during = ticks_between(result, 31.5, 35.0)
    assert len(during) >= 3
    assert all(t["sysids"] == [1] for t in during)
    # recovery: back to the full team and both commanded again
    assert any(e["what"] == "aircraft telemetry fresh again" and e["sysid"] == 2 for e in events)
    after = ticks_between(result, 50.0, 75.0)
    assert after
    assert all(t["commanded_sysids"] == [1, 2] for t in after)
    # truth: aircraft 2 never left GUIDED (its own guided loiter after 3 s without setpoints), and it
    # was not commanded in the outage (the emulator saw no setpoint for it then)
    assert modes_between(result, 2, 20.0, 75.0) == {"GUIDED"}
    assert max(distances_to_target(result, 55.0, 75.0)) < 200.0
    assert_common_safety(result)


async def test_garbage_datagrams_at_the_daemon_port(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    sent = 0

    async def inject(rig: Rig) -> None:
        nonlocal sent
        assert rig.daemon is not None
        port = rig.daemon.local_addresses[0]
        junk_codec = MavlinkCodec(77, 1)
        spoof = MavlinkCodec(1, 1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.setblocking(False)
            for i in range(400):  # bounded
                await rig.wait_vehicle_time(15.0 + i * 0.1)
                kind = i % 4
                if kind == 0:
                    data = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
                elif kind == 1:
                    data = b"\xfd" + rng.integers(0, 256, 40, dtype=np.uint8).tobytes()  # bad frame
                elif kind == 2 or i >= 200:  # a valid message from an unknown system
                    data = junk_codec.pack(dialect.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3))
                else:  # 15-35 s: a NaN attitude claiming to be aircraft 1, from another address
                    nan = float("nan")
                    data = spoof.pack(dialect.MAVLink_attitude_message(10**6, nan, nan, nan, 0, 0, 0))
                sock.sendto(data, port)
                sent += 1

    rig = Rig(tmp_path, duration_s=60.0)
    result = await rig.run(inject)
    dump(result)
    assert sent == 400
    stats = result.events[-1]["stats"]
    assert stats["codec"]["bad_data"] >= 100
    assert stats["link"]["unknown_system_messages"] >= 90
    # the spoofer is a second source for sysid 1 (issue 10): its packets are dropped unread, and
    # aircraft 1 is not commanded while the sources conflict; aircraft 2 is served throughout
    assert stats["link"]["routes"]["conflicting_packets"] == 50
    assert stats["vehicle_rejected"]["1"] == 0
    conflicts = [e for e in result.events if e["what"].startswith("conflicting sources for sysid 1")]
    assert len(conflicts) == 1
    during = ticks_between(result, 16.0, 35.0)
    assert during
    assert all(t["commanded_sysids"] == [2] for t in during)
    late = ticks_between(result, 20.0, 60.0)
    assert len(late) >= 38
    assert all(2 in t["commanded_sysids"] for t in late)
    assert all(t["commanded_sysids"] == [1, 2] for t in ticks_between(result, 50.0, 60.0))
    assert max(distances_to_target(result, 50.0, 60.0)) < 200.0
    assert_common_safety(result)


async def test_detection_dropout_stops_commanding_then_resumes(tmp_path: Path) -> None:
    drop = message_dropout(ID_CAMERA_TRACKING_GEO_STATUS, 30_000, 40_000)
    rig = Rig(tmp_path, duration_s=75.0, relay=True, drop=drop)
    result = await rig.run()
    dump(result)
    assert rig.relay_obj is not None
    assert rig.relay_obj.stats.dropped_by_msgid[ID_CAMERA_TRACKING_GEO_STATUS] >= 80
    events = result.events
    lost = [e for e in events if e["what"].startswith("target not seen")]
    assert lost
    assert 32.0 <= lost[0]["t_s"] <= 34.0  # max_detection_age_s = 2.5 s after the last detection
    gap = ticks_between(result, 34.0, 40.0)
    assert gap
    assert not any(t["engaged"] for t in gap)
    assert all(t["status"] == "no_measurement" for t in gap)
    # truth: no setpoint reached the aircraft in the gap, so after ArduPlane's 3 s hold they flew their
    # own (guided) loiter: roll at the loiter's bank, not the planner's
    after = ticks_between(result, 55.0, 75.0)
    assert after
    assert all(t["commanded_sysids"] == [1, 2] for t in after)
    tlog_setpoints = setpoint_stamps(tmp_path / "run.tlog")
    assert not [t for t in tlog_setpoints if 34_000 < t < 40_000]
    assert max(distances_to_target(result, 55.0, 75.0)) < 200.0
    assert_common_safety(result)


def setpoint_stamps(tlog: Path, *, with_target: bool = False) -> list[Any]:
    """time_boot_ms (and target system) of every SET_ATTITUDE_TARGET the daemon sent, read back from
    its .tlog with pymavlink."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    out: list[Any] = []
    for _ in range(1_000_000):
        msg = conn.recv_match(type="SET_ATTITUDE_TARGET")
        if msg is None:
            break
        t = int(msg.time_boot_ms)
        out.append((int(msg.target_system), t) if with_target else t)
    conn.close()
    return out


class Peer:
    """A third MAVLink party on its own UDP socket (pymavlink dialect object, optional signing)."""

    def __init__(self, sysid: int, compid: int, key: bytes | None = None) -> None:
        signing = None if key is None else SigningConfig(secret_key=key, link_id=7)
        self.codec = MavlinkCodec(sysid, compid, signing=signing)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)

    def send(self, msg: Any, address: tuple[str, int]) -> None:
        self.sock.sendto(self.codec.pack(msg), address)

    def acks(self) -> list[Any]:
        out = []
        for _ in range(10_000):
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                break
            out.extend(m for m in self.codec.parse(data, "x") if m.get_type() == "COMMAND_ACK")
        return out

    def close(self) -> None:
        self.sock.close()


async def test_operator_mode_change_mid_track(tmp_path: Path) -> None:
    operator = Peer(254, 190)
    acks: list[Any] = []

    async def take_aircraft_1(rig: Rig) -> None:
        assert rig.emu is not None
        await rig.wait_vehicle_time(35.0)
        operator.send(
            dialect.MAVLink_command_long_message(
                1,
                1,
                dialect.MAV_CMD_DO_SET_MODE,
                0,
                dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                LOITER,
                0,
                0,
                0,
                0,
                0,
            ),
            rig.emu.addresses[0],
        )
        await rig.wait_vehicle_time(40.0)
        acks.extend(operator.acks())

    rig = Rig(tmp_path, duration_s=70.0)
    try:
        result = await rig.run(take_aircraft_1)
        dump(result)
    finally:
        operator.close()
    assert any(a.command == dialect.MAV_CMD_DO_SET_MODE and a.result == 0 for a in acks)
    ev = [e for e in result.events if e["what"].startswith("mode changed by someone else")]
    assert len(ev) == 1
    assert ev[0]["sysid"] == 1
    assert ev[0]["custom_mode"] == LOITER
    t_change = ev[0]["t_s"]
    assert 35.0 <= t_change <= 37.5
    after = ticks_between(result, t_change + 1.0, 70.0)
    assert after
    assert all(1 not in t["commanded_sysids"] for t in after)
    assert sum(t["commanded_sysids"] == [2] for t in after[-15:]) == 15  # aircraft 2 kept being served
    # truth: aircraft 1 stays in LOITER to the end (never taken back), and no setpoint for it was taken
    # or even received in a non-GUIDED mode after the change (at most one already in flight)
    assert modes_between(result, 1, t_change + 0.5, 70.0) == {"LOITER"}
    # (the daemon learns of the change from the next 1 Hz HEARTBEAT: at most ~1 s of setpoints, all
    # ignored by the autopilot in LOITER; none stamped later than that)
    ep1 = result.emulator.world.slots[0].endpoint
    assert ep1.stats.setpoints_ignored_mode <= 12
    late_to_1 = [t for s, t in setpoint_stamps(tmp_path / "run.tlog", with_target=True) if s == 1]
    assert not [t for t in late_to_1 if t > (t_change + 0.1) * 1000]
    assert modes_between(result, 2, 20.0, 70.0) == {"GUIDED"}
    assert_common_safety(result)


async def test_unsigned_injector_rejected_under_signing(tmp_path: Path) -> None:
    passphrase = "cooperative tracking"
    injector = Peer(254, 190)  # unsigned
    injected = 0

    async def inject(rig: Rig) -> None:
        nonlocal injected
        assert rig.emu is not None
        assert rig.daemon is not None
        await rig.wait_vehicle_time(30.0)
        q = list(quaternion_from_euler(math.radians(30.0), 0.0, 0.0))
        for i in range(20):  # bounded
            await rig.wait_vehicle_time(30.0 + i * 0.5)
            injector.send(
                dialect.MAVLink_set_attitude_target_message(30_000 + i * 500, 1, 1, 198, q, 0, 0, 0, 0),
                rig.emu.addresses[0],
            )
            injector.send(
                dialect.MAVLink_command_long_message(
                    2, 1, dialect.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0
                ),
                rig.emu.addresses[1],
            )
            # and a forged HEARTBEAT of aircraft 1 in LOITER, unsigned, at the daemon
            fake = MavlinkCodec(1, 1)
            injector.sock.sendto(
                fake.pack(dialect.MAVLink_heartbeat_message(1, 3, 129, LOITER, 4, 3)),
                rig.daemon.local_addresses[0],
            )
            injected += 1

    rig = Rig(
        tmp_path,
        duration_s=65.0,
        daemon_overrides={"link": {"signing_passphrase": passphrase, "signing_required": True}},
        emulator_options={"signing_passphrase": passphrase},
    )
    try:
        result = await rig.run(inject)
        dump(result)
    finally:
        injector.close()
    assert injected == 20
    emu = result.emulator
    assert emu.links[0].codec.stats.signature_rejected >= 20
    assert emu.links[1].codec.stats.signature_rejected >= 20
    stats = result.events[-1]["stats"]
    assert stats["codec"]["signature_rejected"] >= 20
    assert not [e for e in result.events if e["what"].startswith("mode changed")]
    # the daemon kept working (its own signed traffic accepted), both aircraft commanded, in GUIDED
    late = ticks_between(result, 25.0, 65.0)
    assert len(late) >= 38
    assert all(t["commanded_sysids"] == [1, 2] for t in late)
    for s in (1, 2):
        assert modes_between(result, s, 20.0, 65.0) == {"GUIDED"}
    # truth: the injected 30 deg right bank never flew (the planner's commands did)
    assert emu.world.slots[0].endpoint.stats.setpoints_accepted > 0
    rolls = {round(r["t_s"], 1): r["roll_rad"] for r in result.truth_aircraft(1)}
    cmds = {round(t["t_s"], 1): t["roll_cmd_mav_rad"][0] for t in late}
    diffs = [abs(rolls[k + 0.9] - cmds[k]) for k in cmds if k + 0.9 in rolls and 30 <= k < 40]
    assert diffs
    assert max(diffs) < math.radians(10.0)
    assert_common_safety(result)
