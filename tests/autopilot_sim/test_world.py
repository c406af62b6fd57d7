"""The world: the MAVLink roll sign convention, one clock for all vehicles, camera ordering, truth
log, and lockstep runs that are deterministic for a seed whatever the GCS's wall-clock timing."""

from __future__ import annotations

import asyncio
import json
import math
import random
from pathlib import Path

import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mavpeer import MavPeer, ephemeral
from pymavlink.dialects.v20 import ardupilotmega as mav
from test_mavlink_endpoint import command, deliver

from autopilot_sim.mavlink.geo import DEFAULT_ORIGIN, LocalGeodetic
from autopilot_sim.modes import quaternion_from_euler
from autopilot_sim.world import Emulator, EmulatorConfig, TargetConfig, World


def unwrap(angles: list[float]) -> list[float]:
    out = [angles[0]]
    for a in angles[1:]:
        out.append(out[-1] + math.remainder(a - out[-1], 2 * math.pi))
    return out


@pytest.mark.parametrize("airframe", ["kinematic", "6dof"])
@pytest.mark.parametrize("roll_deg", [20.0, -20.0])
def test_positive_mavlink_roll_turns_right(airframe: str, roll_deg: float) -> None:
    """A positive roll command (right wing down) makes the heading (yaw from North, clockwise) grow."""
    w = World(EmulatorConfig(airframe=airframe))  # type: ignore[arg-type]
    w.initial_output()
    command(w, mav.MAV_CMD_DO_SET_MODE, 1, 15)
    q = quaternion_from_euler(math.radians(roll_deg), 0.0, 0.0)
    yaws: list[float] = []
    for k in range(8):  # 8 s, a fresh setpoint every second (the 3 s hold never lapses)
        deliver(w, mav.MAVLink_set_attitude_target_message(w.time_boot_ms, 1, 1, 198, q, 0, 0, 0, 0))
        for _ in range(100):
            w.step()
            yaws.append(w.slots[0].state.yaw_rad)
        if k >= 3:
            assert w.slots[0].state.roll_rad == pytest.approx(math.radians(roll_deg), abs=math.radians(2.0))
    y = unwrap(yaws[300:])
    rate = (y[-1] - y[0]) / (len(y) * 0.01)
    expected = 9.81 / 15.0 * math.tan(math.radians(roll_deg))  # coordinated turn, psi' = g tan(phi) / V
    assert math.copysign(1.0, rate) == math.copysign(1.0, roll_deg)
    assert rate == pytest.approx(expected, rel=0.15)


def test_all_vehicles_share_one_clock_and_detections_follow_position() -> None:
    w = World(EmulatorConfig(airframe="kinematic", n_aircraft=3, altitudes_m=(40.0, 45.0, 50.0)))
    outputs = w.initial_output()
    seen_gpi_at: dict[int, int] = {}
    detections = 0
    for _ in range(300):
        t_ms = w.time_boot_ms + 10
        outputs = w.step()
        last_gpi: dict[int, bool] = {}
        for link, comp, m in outputs:
            mt = m.get_type()
            if mt in ("ATTITUDE", "GLOBAL_POSITION_INT"):
                assert m.time_boot_ms == t_ms
            if mt == "GLOBAL_POSITION_INT":
                last_gpi[link] = True
                seen_gpi_at[link] = t_ms
            if mt == "CAMERA_TRACKING_GEO_STATUS":
                assert comp == 100
                assert last_gpi.get(link)
                assert m.tracking_status == mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
                assert 40.0 < m.dist < 200.0
                assert math.isnan(m.vel_n)
                detections += 1
    assert detections == 3 * 15
    assert set(seen_gpi_at.values()) == {3000}


def test_detection_geolocates_near_the_target() -> None:
    w = World(EmulatorConfig(airframe="kinematic"))
    w.initial_output()
    errs = []
    o = w.config.origin
    for _ in range(1000):
        for _, _, m in w.step():
            if m.get_type() == "CAMERA_TRACKING_GEO_STATUS":
                dn = (m.lat * 1e-7 - o.lat_deg) * 111_000.0
                de = (m.lon * 1e-7 - o.lon_deg) * 111_000.0 * math.cos(math.radians(o.lat_deg))
                errs.append(math.hypot(dn - w.target_state.north_m, de - w.target_state.east_m))
                assert m.alt == pytest.approx(o.alt_m, abs=0.01)
    assert len(errs) == 100
    assert 1.0 < sum(errs) / len(errs) < 15.0  # paper's noise at ~70 m range: a few metres


def test_truth_log_format(tmp_path: Path) -> None:
    path = tmp_path / "truth.jsonl"
    w = World(EmulatorConfig(airframe="kinematic", seed=3))
    w.open_truth_log(path)
    w.initial_output()
    for _ in range(250):
        w.step()
    w.close_truth_log()
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    meta = lines[0]
    assert meta["kind"] == "meta"
    assert meta["version"] == 1
    assert meta["n_aircraft"] == 2
    assert meta["origin"] == {"lat_deg": 35.7185, "lon_deg": -120.7623, "alt_m": 250.0}
    assert meta["seed"] == 3
    assert meta["airframe"] == "kinematic"
    assert meta["lockstep"] is False
    assert meta["roll_time_constant_s"] > 0
    assert meta["wind_ned_mps"] == [0.0, 0.0, 0.0]
    ac = [x for x in lines if x["kind"] == "aircraft"]
    tg = [x for x in lines if x["kind"] == "target"]
    det = [x for x in lines if x["kind"] == "detection"]
    assert len(ac) == 2 * 26
    assert len(tg) == 26
    assert {x["sysid"] for x in ac} == {1, 2}
    assert ac[0]["mode"] == "LOITER"
    assert len(det) == 2 * 13
    for d in det:
        assert math.hypot(d["error_north_m"], d["error_east_m"]) < 60.0
        assert d["range_m"] > 40.0
    # The warm-up loiter: 60 m about the target, phases opposite.
    a1 = next(x for x in ac if x["sysid"] == 1)
    a2 = next(x for x in ac if x["sysid"] == 2)
    assert math.hypot(a1["north_m"], a1["east_m"]) == pytest.approx(60.0, abs=0.5)
    assert a1["north_m"] == pytest.approx(-a2["north_m"], abs=0.5)
    assert a1["down_m"] == -40.0


def test_warm_up_loiter_keeps_circling_the_target() -> None:
    w = World(EmulatorConfig(airframe="6dof"))
    for _ in range(3000):  # 30 s
        w.step()
    for s in w.slots:
        r = math.hypot(s.state.north_m - w.target_state.north_m, s.state.east_m - w.target_state.east_m)
        assert r == pytest.approx(60.0, abs=8.0)
        assert s.modes.mode_name == "LOITER"
    a, b = (s.state for s in w.slots)
    assert math.hypot(a.north_m - b.north_m, a.east_m - b.east_m) > 80.0  # still well separated


# -- lockstep ----------------------------------------------------------------------------------
async def _scripted_gcs_run(truth: Path, seed: int, jitter_seed: int) -> int:
    """A GCS that answers each tick k of both (GUIDED) aircraft with a roll that depends on k and on
    what it observed, with random wall-clock delays and extra repeats between ticks."""
    jitter = random.Random(jitter_seed)
    peer = MavPeer()
    port = await peer.open()
    cfg = ephemeral(
        EmulatorConfig(
            airframe="kinematic",
            seed=seed,
            lockstep=True,
            real_time_factor=None,
            duration_s=12.0,
            truth_log=truth,
            initial_mode="guided",
            target=TargetConfig(behaviour="evasive", start_time_s=0.0),
        ),
        port,
    )
    emu = Emulator(cfg)
    await emu.start()
    try:
        answered = 0
        k_next = 0
        while k_next <= 11:

            def tick_seen(p: MavPeer, k: int = k_next) -> bool:
                return all(
                    any(m.time_boot_ms >= k * 1000 for m in p.messages("GLOBAL_POSITION_INT", sysid=s)[-3:])
                    for s in (1, 2)
                )

            ok = await peer.wait_for(tick_seen, timeout_s=10.0)
            assert ok, f"no telemetry for tick {k_next}"
            await asyncio.sleep(jitter.uniform(0.0, 0.03))
            for sysid, addr in sorted(peer.addresses.items()):
                if sysid == 50:
                    acc = 1.5 * math.sin(0.7 * k_next)
                    peer.send(
                        mav.MAVLink_set_position_target_local_ned_message(
                            k_next * 1000,
                            50,
                            1,
                            mav.MAV_FRAME_LOCAL_NED,
                            3135,
                            0,
                            0,
                            0,
                            0,
                            0,
                            0,
                            acc,
                            -acc,
                            0,
                            0,
                            0,
                        ),
                        addr,
                    )
                    continue
                gpi = peer.messages("GLOBAL_POSITION_INT", sysid=sysid)[-1]
                roll = math.radians(25.0) * math.sin(0.5 * k_next + sysid) + 1e-9 * gpi.lat
                q = quaternion_from_euler(roll, 0.0, 0.0)
                msg = mav.MAVLink_set_attitude_target_message(k_next * 1000, sysid, 1, 198, q, 0, 0, 0, 0)
                for _ in range(jitter.randint(1, 3)):  # the 5 Hz repeats, at arbitrary wall times
                    peer.send(msg, addr)
                    await asyncio.sleep(jitter.uniform(0.0, 0.01))
            answered += 1
            k_next += 1
        await emu.wait_finished()
    finally:
        await emu.stop()
        peer.close()
    return emu.lockstep_timeouts


@pytest.mark.slow
async def test_lockstep_runs_are_deterministic_for_a_seed(tmp_path: Path) -> None:
    timeouts_a = await _scripted_gcs_run(tmp_path / "a.jsonl", seed=5, jitter_seed=1)
    timeouts_b = await _scripted_gcs_run(tmp_path / "b.jsonl", seed=5, jitter_seed=2)
    lines_a = (tmp_path / "a.jsonl").read_text().splitlines()
    lines_b = (tmp_path / "b.jsonl").read_text().splitlines()
    assert timeouts_a == 0
    assert timeouts_b == 0
    rec_a = [json.loads(x) for x in lines_a]
    rec_b = [json.loads(x) for x in lines_b]
    assert len(rec_a) == len(rec_b) > 300
    assert rec_a == rec_b
    # The commands did act: the aircraft left the warm-up circle and the target moved.
    last = [r for r in rec_a if r["kind"] == "target"][-1]
    assert math.hypot(last["v_north_mps"], last["v_east_mps"]) > 0.5
    ac = [r for r in rec_a if r["kind"] == "aircraft" and r["sysid"] == 1]
    assert {r["mode"] for r in ac} == {"GUIDED"}
    assert max(abs(r["roll_rad"]) for r in ac) > math.radians(15.0)


async def test_lockstep_holds_the_clock_for_guided_aircraft_until_timeout() -> None:
    peer = MavPeer()
    port = await peer.open()
    cfg = ephemeral(
        EmulatorConfig(
            airframe="kinematic",
            lockstep=True,
            lockstep_timeout_s=0.3,
            real_time_factor=None,
            initial_mode="guided",
        ),
        port,
    )
    async with Emulator(cfg) as emu:
        await asyncio.sleep(1.0)
        # Nobody answers: the world advances one tick per timeout only.
        assert 1 <= emu.world.tick_index <= 5
        assert emu.lockstep_timeouts >= 2
        t_before = emu.world.time_us
        addr = peer.addresses[1]
        # Answer tick k for aircraft 1 only: aircraft 2 still holds the clock.
        k = emu.world.tick_index
        q = quaternion_from_euler(0.1, 0.0, 0.0)
        peer.send(mav.MAVLink_set_attitude_target_message(k * 1000, 1, 1, 198, q, 0, 0, 0, 0), addr)
        await asyncio.sleep(0.05)
        assert emu.world.time_us == t_before
    assert emu.world.slots[0].endpoint.last_setpoint_time_boot_ms == k * 1000


def _lockstep_ack(time_boot_ms: int) -> mav.MAVLink_message:
    return mav.MAVLink_named_value_int_message(time_boot_ms, b"LOCKSTEP", time_boot_ms // 1000)


def _guided(sysid: int) -> mav.MAVLink_message:
    return mav.MAVLink_command_long_message(
        sysid, 1, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15, 0, 0, 0, 0, 0
    )


async def test_acknowledged_lockstep_holds_the_warm_up_and_applies_each_link_up_to_its_ack() -> None:
    peer = MavPeer()
    port = await peer.open()
    cfg = ephemeral(
        EmulatorConfig(
            airframe="kinematic", lockstep=True, lockstep_acks=True, lockstep_timeout_s=60.0,
            real_time_factor=None,
        ),
        port,
    )

    async def held_at(t_us: int) -> None:
        """The world reaches ``t_us`` (within a generous bound) and does not leave it."""
        for _ in range(1500):
            if emu.world.time_us == t_us:
                await asyncio.sleep(0.1)  # and stays there
                assert emu.world.time_us == t_us
                return
            await asyncio.sleep(0.02)
        raise AssertionError(f"not held at {t_us} us (at {emu.world.time_us})")

    try:
        async with Emulator(cfg) as emu:
            # instant 0 is not held; tick 1 is, with both aircraft loitering: nobody acknowledged it
            await held_at(1_000_000)
            assert [s.modes.mode_name for s in emu.world.slots] == ["LOITER", "LOITER"]
            # GPS time from instant 0, so that a GCS has its clock offsets before its first tick
            assert {m.time_boot_ms for m in peer.messages("SYSTEM_TIME", sysid=1)} >= {0, 1000}
            a1, a2 = peer.addresses[1], peer.addresses[2]
            peer.send(_guided(1), a1)
            peer.send(_lockstep_ack(1000), a1)
            peer.send(_lockstep_ack(999), a2)  # short of aircraft 2's instant: the tick stays held
            await held_at(1_000_000)
            assert emu.world.slots[0].modes.mode_name == "LOITER"  # queued while held
            peer.send(_lockstep_ack(1000), a2)
            peer.send(_guided(2), a2)  # after aircraft 2's acknowledgement: acts at the next tick
            await held_at(2_000_000)
            assert [s.modes.mode_name for s in emu.world.slots] == ["GUIDED", "LOITER"]
            peer.send(_lockstep_ack(2000), a1)
            peer.send(_lockstep_ack(2000), a2)
            await held_at(3_000_000)
            assert [s.modes.mode_name for s in emu.world.slots] == ["GUIDED", "GUIDED"]
    finally:
        peer.close()
    assert emu.lockstep_timeouts == 0


async def test_free_run_keeps_the_requested_real_time_factor() -> None:
    cfg = ephemeral(EmulatorConfig(airframe="kinematic", real_time_factor=4.0), None)
    async with Emulator(cfg) as emu:
        await asyncio.sleep(1.0)
        t = emu.world.time_s
    assert 3.0 <= t <= 4.6


@settings(max_examples=200, deadline=None)
@given(st.floats(-6000, 6000), st.floats(-6000, 6000), st.floats(-1500, 200))
def test_fast_geodetic_conversion_matches_pymap3d(north: float, east: float, down: float) -> None:
    geo = LocalGeodetic(DEFAULT_ORIGIN)
    lat, lon, alt = geo.to_geodetic(north, east, down)
    o = DEFAULT_ORIGIN
    n2, e2, d2 = pymap3d.geodetic2ned(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m)
    assert math.dist((n2, e2, d2), (north, east, down)) < 0.01  # 1 cm
