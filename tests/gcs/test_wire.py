"""Our bytes through pymavlink's own parser and log reader: setpoints, commands, heartbeat, .tlog."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as reference
from pymavlink.quaternion import Quaternion

from gcs.config import SetpointConfig
from gcs.errors import CommandTimeoutError
from gcs.link import MavlinkLink
from gcs.recorder import TlogWriter
from gcs.setpoints import ARDUPILOT, PX4, SetpointStreamer, attitude_setpoint, target_acceleration_setpoint
from mavlink_io import MavlinkCodec, MemoryNetwork, dialect


def parse_with_pymavlink(data: bytes) -> list[object]:
    mav = reference.MAVLink(None)
    return mav.parse_buffer(data) or []


def test_setpoint_bytes_decode_in_pymavlink() -> None:
    codec = MavlinkCodec(255, 190)
    data = codec.pack(attitude_setpoint(ARDUPILOT, 2, 0.3, 12_000, SetpointConfig()))
    (msg,) = parse_with_pymavlink(data)
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (255, 190)
    assert (msg.target_system, msg.target_component, msg.type_mask, msg.time_boot_ms) == (2, 1, 198, 12_000)
    roll, pitch, yaw = Quaternion(list(msg.q)).euler
    assert (roll, pitch, yaw) == pytest.approx((0.3, 0.0, 0.0), abs=1e-6)
    px4 = parse_with_pymavlink(codec.pack(attitude_setpoint(PX4, 1, -0.2, 5, SetpointConfig())))[0]
    assert px4.type_mask == 7
    assert px4.thrust == pytest.approx(SetpointConfig().px4_thrust)
    accel = parse_with_pymavlink(codec.pack(target_acceleration_setpoint(50, 1.5, -0.5, 3000)))[0]
    assert (accel.type_mask, accel.coordinate_frame, accel.afx, accel.afy) == (3135, 1, 1.5, -0.5)


def test_streamer_repeats_on_vehicle_time_with_the_tick_stamp() -> None:
    s = SetpointStreamer(5.0)
    s.set(1, 0.1, 1000)
    assert s.due(1, 1100) is None
    assert s.due(1, 1200) == (0.1, 1000)
    assert s.due(1, 1300) is None
    assert s.due(1, 1400) == (0.1, 1000)
    s.stop(1)
    assert s.due(1, 1600) is None


async def test_command_retries_with_confirmation_then_times_out() -> None:
    net = MemoryNetwork()
    gcs_t, vehicle_t = net.open(("127.0.0.1", 0)), net.open(("127.0.0.1", 0))
    link = MavlinkLink(
        [gcs_t], MavlinkCodec(255, 190), [1], lambda m, t: None, connect_peers=[(0, vehicle_t.local_address)]
    )
    with pytest.raises(CommandTimeoutError):
        await link.command_long(1, dialect.MAV_CMD_DO_SET_MODE, (1, 15), timeout_s=0.01, retries=2)
    vehicle_codec = MavlinkCodec(1, 1)
    seen = []
    while len(seen) < 3:
        dg = await asyncio.wait_for(vehicle_t.receive(), 1)
        seen.extend(vehicle_codec.parse(dg.data, dg.source))
    assert [m.confirmation for m in seen] == [0, 1, 2]
    assert all((m.target_system, m.target_component) == (1, 1) for m in seen)


async def test_command_ack_resolves_the_pending_command() -> None:
    net = MemoryNetwork()
    gcs_t, vehicle_t = net.open(("127.0.0.1", 0)), net.open(("127.0.0.1", 0))
    link = MavlinkLink(
        [gcs_t], MavlinkCodec(255, 190), [1], lambda m, t: None, connect_peers=[(0, vehicle_t.local_address)]
    )
    rx = asyncio.create_task(link.receive_forever(0))
    vehicle_codec = MavlinkCodec(1, 1)

    async def vehicle() -> None:
        dg = await vehicle_t.receive()
        (cmd,) = vehicle_codec.parse(dg.data, dg.source)
        vehicle_t.send_to(vehicle_codec.pack(dialect.MAVLink_command_ack_message(cmd.command, 0)), dg.source)

    v = asyncio.create_task(vehicle())
    ack = await link.command_long(1, dialect.MAV_CMD_SET_MESSAGE_INTERVAL, (30, 1e5), timeout_s=1.0)
    assert ack.result == dialect.MAV_RESULT_ACCEPTED
    await v
    link.close()
    await rx


def test_tlog_is_readable_by_mavutil(tmp_path: Path) -> None:
    path = tmp_path / "run.tlog"
    tlog = TlogWriter(path)
    codec = MavlinkCodec(255, 190)
    vehicle = MavlinkCodec(1, 1)
    hb = MavlinkLink([], codec, [], lambda m, t: None).gcs_heartbeat()
    tlog.write("out", codec.pack(hb))
    tlog.write("in", vehicle.pack(dialect.MAVLink_attitude_message(1000, 0.1, 0.0, 0.2, 0, 0, 0)))
    tlog.write("out", codec.pack(attitude_setpoint(ARDUPILOT, 1, 0.2, 1000, SetpointConfig())))
    tlog.close()
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    kinds = []
    while (msg := log.recv_match()) is not None:
        kinds.append((msg.get_type(), msg.get_srcSystem()))
        assert abs(msg._timestamp - time.time()) < 60
    assert kinds == [("HEARTBEAT", 255), ("ATTITUDE", 1), ("SET_ATTITUDE_TARGET", 255)]


async def test_messages_carry_their_datagrams_arrival_through_the_link() -> None:
    """The daemon's link hands each message over with the time its datagram reached the socket (the
    kernel's stamp), not the time a busy event loop got to read it."""
    from mavlink_io import UdpTransport

    gcs_t = await UdpTransport.open(("127.0.0.1", 0))
    vehicle_t = await UdpTransport.open(("127.0.0.1", 0))
    got: list[tuple[str, float]] = []
    heard = asyncio.Event()

    def on_message(msg: object, arrived: float) -> None:
        got.append((msg.get_type(), arrived))  # type: ignore[attr-defined]
        heard.set()

    link = MavlinkLink([gcs_t], MavlinkCodec(255, 190), [1], on_message)
    rx = asyncio.create_task(link.receive_forever(0))
    try:
        await asyncio.sleep(0)
        sent = time.monotonic()
        vehicle_t.send_to(MavlinkCodec(1, 1).pack(dialect.MAVLink_attitude_message(1000, 0, 0, 0, 0, 0, 0)),
                          gcs_t.local_address)
        time.sleep(0.2)  # noqa: ASYNC251  (a busy daemon: the loop does not read meanwhile)
        await asyncio.wait_for(heard.wait(), 2.0)
        ((kind, arrived),) = got
        assert kind == "ATTITUDE"
        assert sent - 0.002 <= arrived < sent + 0.05
    finally:
        link.close()
        vehicle_t.close()
        await rx
