"""The emulator over real loopback UDP against pymavlink peers: heartbeats, the full parameter list,
GUIDED + SET_ATTITUDE_TARGET, answering whoever writes, signing, and garbage datagrams."""

from __future__ import annotations

import asyncio
import gc
import itertools
import math
import os
import time

import pytest
from mavpeer import MavPeer, ephemeral, free_udp_port
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot_sim.modes import quaternion_from_euler
from autopilot_sim.world import Emulator, EmulatorConfig
from gcs.vehicle import SAME_INSTANT_MS
from mavlink_io import UdpTransport, signing_key_from_passphrase


def kinematic(**kw: object) -> EmulatorConfig:
    return EmulatorConfig(airframe="kinematic", **kw)  # type: ignore[arg-type]


async def test_pymavlink_mavutil_reads_heartbeats_and_the_full_parameter_list() -> None:
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        async with Emulator(ephemeral(kinematic(real_time_factor=2.0), port)) as emu:
            heartbeats: dict[tuple[int, int], object] = {}
            deadline = time.monotonic() + 5.0
            while len(heartbeats) < 5 and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
                while (m := conn.recv_match(type="HEARTBEAT", blocking=False)) is not None:
                    heartbeats[(m.get_srcSystem(), m.get_srcComponent())] = m
            assert set(heartbeats) == {(1, 1), (2, 1), (1, 100), (2, 100), (50, 1)}
            for s in (1, 2):
                hb = heartbeats[(s, 1)]
                assert hb.type == mav.MAV_TYPE_FIXED_WING  # type: ignore[attr-defined]
                assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA  # type: ignore[attr-defined]
                assert hb.custom_mode == 12  # type: ignore[attr-defined]  # LOITER (warm-up)
                assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED  # type: ignore[attr-defined]
                assert heartbeats[(s, 100)].type == mav.MAV_TYPE_CAMERA  # type: ignore[attr-defined]
            assert heartbeats[(50, 1)].type == mav.MAV_TYPE_GROUND_ROVER  # type: ignore[attr-defined]
            # pymavlink's udpin answers the last sender: point it at aircraft 2 explicitly.
            conn.port.sendto(mav.MAVLink_param_request_list_message(2, 1).pack(conn.mav), emu.addresses[1])
            params: dict[int, object] = {}
            count = None
            deadline = time.monotonic() + 5.0
            while (count is None or len(params) < count) and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
                while (m := conn.recv_match(type="PARAM_VALUE", blocking=False)) is not None:
                    if m.get_srcSystem() == 2:
                        params[m.param_index] = m
                        count = m.param_count
            assert count is not None
            assert sorted(params) == list(range(count))
            names = {p.param_id: p.param_value for p in params.values()}  # type: ignore[attr-defined]
            assert names["SYSID_THISMAV"] == 2
            assert names["ROLL_LIMIT_DEG"] == pytest.approx(35.0)
    finally:
        conn.close()


async def test_guided_roll_command_over_udp_turns_the_aircraft_right() -> None:
    peer = MavPeer()
    port = await peer.open()
    try:
        # Exact telemetry: this checks the roll response itself, not the navigation noise.
        async with Emulator(ephemeral(kinematic(real_time_factor=10.0, nav_noise="none"), port)):
            assert await peer.wait_for(lambda p: 1 in p.addresses and 2 in p.addresses)
            addr = peer.addresses[1]
            peer.send(
                mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0), addr
            )
            assert await peer.wait_for(
                lambda p: any(
                    m.command == mav.MAV_CMD_DO_SET_MODE for m in p.messages("COMMAND_ACK", sysid=1)
                )
            )
            ack = next(iter(peer.messages("COMMAND_ACK", sysid=1)))
            assert ack.result == mav.MAV_RESULT_ACCEPTED
            assert ack.target_system == 255
            n0 = len(peer.messages("HEARTBEAT", sysid=1, compid=1))
            assert await peer.wait_for(lambda p: len(p.messages("HEARTBEAT", sysid=1, compid=1)) > n0 + 1)
            assert peer.messages("HEARTBEAT", sysid=1, compid=1)[-1].custom_mode == 15
            q = quaternion_from_euler(math.radians(25.0), 0.0, 0.0)
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:  # 5 Hz on the wall = 0.5 Hz... at 10x: still within 3 s hold
                peer.send(mav.MAVLink_set_attitude_target_message(0, 1, 1, 198, q, 0, 0, 0, 0), addr)
                await asyncio.sleep(0.1)
            atts = peer.messages("ATTITUDE", sysid=1)[-20:]
            assert all(a.roll == pytest.approx(math.radians(25.0), abs=math.radians(1.5)) for a in atts[-5:])
            yaws = [a.yaw for a in atts]
            dyaw = sum(math.remainder(b - a, 2 * math.pi) for a, b in itertools.pairwise(yaws))
            assert dyaw > 0.5  # turning right: yaw increases
            # Aircraft 2, not in GUIDED, ignores the same command.
            atts2 = peer.messages("ATTITUDE", sysid=2)[-1]
            assert atts2.roll == pytest.approx(math.atan(15.0**2 / (9.81 * 60.0)), abs=math.radians(3.0))
    finally:
        peer.close()


async def test_endpoints_answer_whoever_writes_to_them_without_a_gcs_address() -> None:
    peer = MavPeer()
    await peer.open()
    try:
        async with Emulator(ephemeral(kinematic(real_time_factor=5.0), None)) as emu:
            await asyncio.sleep(0.3)
            assert peer.received == []  # nothing configured, nobody wrote yet
            peer.send(
                mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
                emu.addresses[0],
            )
            assert await peer.wait_for(lambda p: len(p.messages("ATTITUDE", sysid=1)) >= 3)
            assert peer.messages(sysid=2) == []
            assert emu.world.slots[0].endpoint.last_gcs_heartbeat_us is not None
    finally:
        peer.close()


async def test_signing_rejects_unsigned_input_and_signs_telemetry() -> None:
    key = signing_key_from_passphrase("correct horse")
    signed = MavPeer(signing_key=key)
    unsigned = MavPeer()
    port = await signed.open()
    await unsigned.open()
    try:
        cfg = ephemeral(kinematic(real_time_factor=5.0, signing_passphrase="correct horse"), port)
        async with Emulator(cfg) as emu:
            assert await signed.wait_for(lambda p: bool(p.messages("ATTITUDE", sysid=1)))
            addr = emu.addresses[0]
            set_guided = mav.MAVLink_command_long_message(
                1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0
            )
            unsigned.send(set_guided, addr)
            await asyncio.sleep(0.3)
            assert emu.world.slots[0].modes.custom_mode == 12
            assert emu.links[0].codec.stats.signature_rejected >= 1
            assert unsigned.messages("COMMAND_ACK") == []
            signed.send(set_guided, addr)
            assert await signed.wait_for(lambda p: bool(p.messages("COMMAND_ACK", sysid=1)))
            assert emu.world.slots[0].modes.custom_mode == 15
        # Telemetry is signed: a parser with a wrong key rejects it.
        wrong = mav.MAVLink(None)
        wrong.signing.secret_key = signing_key_from_passphrase("wrong")
        wrong.signing.allow_unsigned_callback = lambda *_: False
        raw = emu.links[0].codec.pack(mav.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3))
        assert raw[0] == 0xFD
        assert raw[2] & 0x01
        with pytest.raises(mav.MAVError, match="signature"):
            wrong.parse_buffer(raw)
    finally:
        signed.close()
        unsigned.close()


async def test_garbage_and_hostile_datagrams_do_not_stop_the_emulator() -> None:
    peer = MavPeer()
    port = await peer.open()
    try:
        async with Emulator(ephemeral(kinematic(real_time_factor=5.0), port)) as emu:
            assert await peer.wait_for(lambda p: 1 in p.addresses)
            rng = os.urandom
            for i in range(300):
                peer.send_raw(rng(i % 280 + 1), emu.addresses[i % 2])
                peer.send_raw(b"\xfd" + rng(40), emu.target_address)
            bad = mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [math.nan] * 4, 0, 0, 0, math.nan)
            peer.send(bad, emu.addresses[0])
            n = len(peer.messages("ATTITUDE", sysid=1))
            assert await peer.wait_for(lambda p: len(p.messages("ATTITUDE", sysid=1)) > n + 10)
            assert emu.links[0].codec.stats.bad_data > 0
            assert all(s.endpoint.stats.handler_errors == 0 for s in emu.world.slots)
    finally:
        peer.close()


async def test_an_instants_position_and_detection_leave_together_through_collector_pauses() -> None:
    """A detection carries no time: the daemon takes it as sampled at its aircraft's telemetry
    instant when it reaches the socket within SAME_INSTANT_MS of that telemetry. So the emulator
    packs an instant's messages before sending any and keeps the garbage collector from running
    between the sends. Here every collection lasts 40 ms (a gc callback that sleeps; in a large
    process a full collection takes tens of ms) and collections run often; still each detection
    reaches the GCS socket (timed by the kernel) within SAME_INSTANT_MS of its aircraft's
    GLOBAL_POSITION_INT of the same instant."""
    gcs = await UdpTransport.open(("127.0.0.1", 0))
    assert gcs.receive_stamps
    parser = mav.MAVLink(None)
    parser.robust_parsing = True

    def slow_collection(phase: str, info: dict[str, int]) -> None:
        if phase == "stop":
            time.sleep(0.04)

    thresholds = gc.get_threshold()
    gc.set_threshold(20, 10, 10)
    gc.callbacks.append(slow_collection)
    position_at: dict[int, float] = {}
    gaps: list[float] = []
    try:
        cfg = ephemeral(kinematic(real_time_factor=None, camera_rate_hz=10.0), gcs.local_address[1])
        async with Emulator(cfg), asyncio.timeout(60.0):
            while len(gaps) < 20:
                dgram = await gcs.receive()
                for m in parser.parse_buffer(dgram.data) or []:
                    if m.get_type() == "GLOBAL_POSITION_INT":
                        position_at[m.get_srcSystem()] = dgram.received_s
                    elif m.get_type() == "CAMERA_TRACKING_GEO_STATUS":
                        gaps.append(dgram.received_s - position_at[m.get_srcSystem()])
    finally:
        gc.callbacks.remove(slow_collection)
        gc.set_threshold(*thresholds)
        gcs.close()
    # (without the held collector, a pause lands between the two sends: a gap of 40 ms)
    assert max(gaps) < SAME_INSTANT_MS / 1000.0, sorted(gaps)[-3:]
