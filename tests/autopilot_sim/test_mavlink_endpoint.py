"""The vehicle endpoint, sans-I/O: parameters, commands, streams, missions, target ids, junk input.

Messages are built and decoded by pymavlink (as a GCS would send them) and fed to the world's
endpoints at a fixed world time; replies are checked field by field."""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot_sim.modes import Profile, px4_custom_mode, quaternion_from_euler
from autopilot_sim.world import EmulatorConfig, TargetConfig, World

_GCS = mav.MAVLink(None, srcSystem=255, srcComponent=190)


def received(msg: Any) -> Any:
    """``msg`` as the vehicle receives it (packed by a GCS, parsed back: header fields set)."""
    parser = mav.MAVLink(None)
    out = parser.parse_buffer(msg.pack(_GCS))
    assert out
    assert len(out) == 1
    return out[0]


def make_world(**kw: Any) -> World:
    kw.setdefault("airframe", "kinematic")
    return World(EmulatorConfig(**kw))


def deliver(world: World, msg: Any, link: int = 0) -> list[Any]:
    return [m for _, _, m in world.deliver(link, received(msg))]


def command(world: World, cmd: int, *params: float, sysid: int = 1, compid: int = 1) -> list[Any]:
    p = [*params, *([0.0] * (7 - len(params)))]
    return deliver(world, mav.MAVLink_command_long_message(sysid, compid, cmd, 0, *p), sysid - 1)


def ack_of(replies: list[Any], cmd: int) -> int:
    acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1
    assert acks[0].command == cmd
    assert acks[0].target_system == 255
    assert acks[0].target_component == 190
    return int(acks[0].result)


# -- parameters --------------------------------------------------------------------------------
def test_param_list_is_consistent_and_complete() -> None:
    w = make_world()
    values = deliver(w, mav.MAVLink_param_request_list_message(1, 1))
    assert values
    assert all(v.get_type() == "PARAM_VALUE" for v in values)
    count = values[0].param_count
    assert [v.param_index for v in values] == list(range(count))
    assert all(v.param_count == count for v in values)
    names = [v.param_id for v in values]
    assert len(set(names)) == count
    assert all(len(n) <= 16 for n in names)
    table = {v.param_id: v.param_value for v in values}
    for required in ("ROLL_LIMIT_DEG", "SYSID_THISMAV", "TRIM_ARSPD_CM", "AIRSPEED_CRUISE", "WP_LOITER_RAD"):
        assert required in table
    assert table["ROLL_LIMIT_DEG"] == pytest.approx(35.0)
    assert table["SYSID_THISMAV"] == 1
    assert table["TRIM_ARSPD_CM"] == 1500
    assert table["AIRSPEED_CRUISE"] == pytest.approx(15.0)
    assert table["WP_LOITER_RAD"] == 60
    # Aircraft 2's table says so.
    v2 = deliver(w, mav.MAVLink_param_request_list_message(2, 1), 1)
    assert {v.param_id: v.param_value for v in v2}["SYSID_THISMAV"] == 2


def test_param_read_by_name_and_by_index() -> None:
    w = make_world()
    by_name = deliver(w, mav.MAVLink_param_request_read_message(1, 1, b"WP_LOITER_RAD", -1))
    assert len(by_name) == 1
    assert by_name[0].param_id == "WP_LOITER_RAD"
    idx = by_name[0].param_index
    by_index = deliver(w, mav.MAVLink_param_request_read_message(1, 1, b"", idx))
    assert by_index[0].param_id == "WP_LOITER_RAD"
    assert by_index[0].param_value == 60
    assert deliver(w, mav.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)) == []
    assert deliver(w, mav.MAVLink_param_request_read_message(1, 1, b"", 9999)) == []


def test_param_set_echoes_and_takes_effect() -> None:
    w = make_world()
    echo = deliver(w, mav.MAVLink_param_set_message(1, 1, b"ROLL_LIMIT_DEG", 20.0, mav.MAV_PARAM_TYPE_REAL32))
    assert len(echo) == 1
    assert echo[0].param_id == "ROLL_LIMIT_DEG"
    assert echo[0].param_value == pytest.approx(20.0)
    # The new limit clamps a forced roll of 30 deg in GUIDED.
    assert (
        ack_of(command(w, mav.MAV_CMD_DO_SET_MODE, 1, 15), mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED
    )
    q = quaternion_from_euler(math.radians(30.0), 0.0, 0.0)
    deliver(w, mav.MAVLink_set_attitude_target_message(0, 1, 1, 198, q, 0, 0, 0, 0))
    s = w.slots[0]
    lt = s.modes.loop_targets(s.state, w.time_s)
    assert lt.roll_rad == pytest.approx(math.radians(20.0))
    # Aliases stay in step.
    deliver(w, mav.MAVLink_param_set_message(1, 1, b"TRIM_ARSPD_CM", 1700, mav.MAV_PARAM_TYPE_INT32))
    v = deliver(w, mav.MAVLink_param_request_read_message(1, 1, b"AIRSPEED_CRUISE", -1))
    assert v[0].param_value == pytest.approx(17.0)
    assert s.modes.params.cruise_airspeed_mps == pytest.approx(17.0)
    # WP_LOITER_RAD changes the loiter radius.
    deliver(w, mav.MAVLink_param_set_message(1, 1, b"WP_LOITER_RAD", 80, mav.MAV_PARAM_TYPE_INT16))
    assert s.modes.orbit.radius_m == 80


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 500.0, 0.0])
def test_param_set_out_of_range_is_refused_with_the_old_value(value: float) -> None:
    w = make_world()
    echo = deliver(
        w, mav.MAVLink_param_set_message(1, 1, b"ROLL_LIMIT_DEG", value, mav.MAV_PARAM_TYPE_REAL32)
    )
    assert echo[0].param_value == pytest.approx(35.0)
    assert w.slots[0].endpoint.stats.param_sets_refused == 1


def test_read_only_and_unknown_params() -> None:
    w = make_world()
    echo = deliver(w, mav.MAVLink_param_set_message(1, 1, b"SYSID_THISMAV", 7, mav.MAV_PARAM_TYPE_INT16))
    assert echo[0].param_value == 1
    assert deliver(w, mav.MAVLink_param_set_message(1, 1, b"NOPE", 1, mav.MAV_PARAM_TYPE_REAL32)) == []


def test_px4_params_are_bytewise_encoded() -> None:
    w = make_world(profile=Profile.PX4)
    values = deliver(w, mav.MAVLink_param_request_list_message(1, 1))
    table = {v.param_id: v for v in values}
    sysid = table["MAV_SYS_ID"]
    assert sysid.param_type == mav.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    assert table["NAV_LOITER_RAD"].param_value == pytest.approx(60.0)
    assert table["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)


# -- commands ----------------------------------------------------------------------------------
def test_unknown_commands_are_unsupported() -> None:
    w = make_world()
    for cmd in (mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_DO_SET_SERVO, mav.MAV_CMD_PREFLIGHT_CALIBRATION, 31000):
        assert ack_of(command(w, cmd), cmd) == mav.MAV_RESULT_UNSUPPORTED


def test_arm_disarm_like_arduplane_in_flight() -> None:
    w = make_world()
    c = mav.MAV_CMD_COMPONENT_ARM_DISARM
    assert ack_of(command(w, c, 1), c) == mav.MAV_RESULT_ACCEPTED
    assert ack_of(command(w, c, 0), c) == mav.MAV_RESULT_FAILED  # flying: needs force
    assert w.slots[0].modes.armed
    assert ack_of(command(w, c, 0, 21196), c) == mav.MAV_RESULT_ACCEPTED
    assert not w.slots[0].modes.armed
    hb = w.slots[0].endpoint.heartbeat()
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert ack_of(command(w, c, 1), c) == mav.MAV_RESULT_ACCEPTED
    assert w.slots[0].endpoint.heartbeat().base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize(
    ("mode", "result"),
    [
        (15, mav.MAV_RESULT_ACCEPTED),
        (12, mav.MAV_RESULT_ACCEPTED),
        (11, mav.MAV_RESULT_ACCEPTED),
        (1, mav.MAV_RESULT_ACCEPTED),
        (5, mav.MAV_RESULT_FAILED),
        (99, mav.MAV_RESULT_FAILED),
    ],
)
def test_do_set_mode_and_heartbeat_custom_mode(mode: int, result: int) -> None:
    w = make_world()
    c = mav.MAV_CMD_DO_SET_MODE
    assert ack_of(command(w, c, 1, mode), c) == result
    hb = w.slots[0].endpoint.heartbeat()
    assert hb.custom_mode == (mode if result == mav.MAV_RESULT_ACCEPTED else 12)
    assert hb.type == mav.MAV_TYPE_FIXED_WING
    assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    # Without the custom-mode flag the request is not understood.
    assert ack_of(command(w, c, 0, 15), c) == mav.MAV_RESULT_FAILED


def test_set_mode_message_is_acked() -> None:
    w = make_world()
    replies = deliver(w, mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15))
    assert replies[0].get_type() == "COMMAND_ACK"
    assert replies[0].result == mav.MAV_RESULT_ACCEPTED
    assert w.slots[0].modes.custom_mode == 15


def test_px4_offboard_is_refused_without_setpoints() -> None:
    w = make_world(profile=Profile.PX4)
    c = mav.MAV_CMD_DO_SET_MODE
    assert ack_of(command(w, c, 1, 6), c) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    hb = w.slots[0].endpoint.heartbeat()
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == px4_custom_mode(4, 3)


def test_request_message_autopilot_version_and_home() -> None:
    w = make_world()
    r = command(w, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack_of(r, mav.MAV_CMD_REQUEST_MESSAGE) == mav.MAV_RESULT_ACCEPTED
    av = [m for m in r if m.get_type() == "AUTOPILOT_VERSION"]
    assert len(av) == 1
    assert av[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av[0].flight_sw_version >> 24 == 4  # ArduPlane 4.x
    r = command(w, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
    home = [m for m in r if m.get_type() == "HOME_POSITION"]
    o = w.config.origin
    assert home[0].latitude == round(o.lat_deg * 1e7)
    assert home[0].longitude == round(o.lon_deg * 1e7)
    assert home[0].altitude == round(o.alt_m * 1000)
    r = command(w, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert [m.get_type() for m in r] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    r = command(w, mav.MAV_CMD_REQUEST_MESSAGE, 12345)
    assert ack_of(r, mav.MAV_CMD_REQUEST_MESSAGE) == mav.MAV_RESULT_FAILED


def count_due(w: World, mtype: str, seconds: float, sysid: int = 1) -> int:
    n = 0
    for _ in range(round(seconds * w.config.physics_rate_hz)):
        n += sum(1 for link, _, m in w.step() if link == sysid - 1 and m.get_type() == mtype)
    return n


def test_default_stream_rates() -> None:
    w = make_world()
    w.initial_output()
    counts: dict[str, int] = {}
    for _ in range(1000):  # 10 s
        for link, comp, m in w.step():
            if link == 0:
                key = f"{comp}:{m.get_type()}"
                counts[key] = counts.get(key, 0) + 1
    assert counts["1:HEARTBEAT"] == 10
    assert counts["100:HEARTBEAT"] == 10
    assert counts["1:ATTITUDE"] == 100
    assert counts["1:GLOBAL_POSITION_INT"] == 100
    assert counts["1:SYS_STATUS"] == 10
    assert counts["1:GPS_RAW_INT"] == 20
    assert counts["1:VFR_HUD"] == 40
    assert counts["100:CAMERA_TRACKING_GEO_STATUS"] == 50


def test_set_message_interval_and_request_data_stream() -> None:
    w = make_world()
    c = mav.MAV_CMD_SET_MESSAGE_INTERVAL
    assert ack_of(command(w, c, mav.MAVLINK_MSG_ID_ATTITUDE, 50_000), c) == mav.MAV_RESULT_ACCEPTED
    assert count_due(w, "ATTITUDE", 10.0) == 200
    assert ack_of(command(w, c, mav.MAVLINK_MSG_ID_ATTITUDE, -1), c) == mav.MAV_RESULT_ACCEPTED
    assert count_due(w, "ATTITUDE", 2.0) == 0
    assert ack_of(command(w, c, mav.MAVLINK_MSG_ID_ATTITUDE, 0), c) == mav.MAV_RESULT_ACCEPTED
    assert count_due(w, "ATTITUDE", 10.0) == 100
    assert ack_of(command(w, c, 12345, 100_000), c) == mav.MAV_RESULT_FAILED
    assert ack_of(command(w, c, mav.MAVLINK_MSG_ID_ATTITUDE, math.nan), c) == mav.MAV_RESULT_DENIED
    # Aircraft 2 is untouched by aircraft 1's settings.
    assert count_due(w, "ATTITUDE", 1.0, sysid=2) == 10
    # REQUEST_DATA_STREAM EXTRA1 (ATTITUDE) at 2 Hz.
    deliver(w, mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 2, 1))
    assert count_due(w, "ATTITUDE", 10.0) == 20
    # The camera's detection rate through its own component.
    r = command(w, c, mav.MAVLINK_MSG_ID_CAMERA_TRACKING_GEO_STATUS, 1_000_000, compid=100)
    assert ack_of(r, c) == mav.MAV_RESULT_ACCEPTED
    assert count_due(w, "CAMERA_TRACKING_GEO_STATUS", 10.0) == 10


@pytest.mark.parametrize(
    "mission_type", [mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY]
)
def test_mission_request_list_answers_count_zero(mission_type: int) -> None:
    w = make_world()
    r = deliver(w, mav.MAVLink_mission_request_list_message(1, 1, mission_type))
    assert len(r) == 1
    assert r[0].get_type() == "MISSION_COUNT"
    assert r[0].count == 0
    assert r[0].mission_type == mission_type
    assert r[0].target_system == 255


def test_messages_for_other_systems_or_components_are_ignored_and_counted() -> None:
    w = make_world()
    assert command(w, mav.MAV_CMD_DO_SET_MODE, 1, 15, sysid=2) != []  # sanity: aircraft 2 answers
    r = deliver(
        w, mav.MAVLink_command_long_message(7, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0), 0
    )
    assert r == []
    assert w.slots[0].modes.custom_mode == 12
    r = deliver(
        w, mav.MAVLink_command_long_message(1, 42, mav.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0), 0
    )
    assert r == []
    assert w.slots[0].endpoint.stats.wrong_target == 2


def test_attitude_target_only_in_guided_and_nan_rejected() -> None:
    w = make_world()
    ep = w.slots[0].endpoint
    q = quaternion_from_euler(0.3, 0.0, 0.0)
    deliver(w, mav.MAVLink_set_attitude_target_message(0, 1, 1, 198, q, 0, 0, 0, 0))
    assert ep.stats.setpoints_ignored_mode == 1
    assert ep.last_setpoint_time_boot_ms is None
    command(w, mav.MAV_CMD_DO_SET_MODE, 1, 15)
    deliver(w, mav.MAVLink_set_attitude_target_message(0, 1, 1, 198, [math.nan, 0, 0, 0], 0, 0, 0, 0))
    deliver(w, mav.MAVLink_set_attitude_target_message(0, 1, 1, 198, [0, 0, 0, 0], 0, 0, 0, 0))
    deliver(w, mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, q, 0, 0, 0, math.inf))  # thrust used
    assert ep.stats.invalid_fields == 3
    assert ep.stats.setpoints_accepted == 0
    deliver(
        w, mav.MAVLink_set_attitude_target_message(1234, 1, 1, 198, q, 0, 0, 0, math.nan)
    )  # thrust ignored
    assert ep.stats.setpoints_accepted == 1
    assert ep.last_setpoint_time_boot_ms == 1234


def test_target_takes_acceleration_only_setpoints_when_evasive() -> None:
    w = make_world(
        target=__import__("autopilot_sim.world", fromlist=["TargetConfig"]).TargetConfig(behaviour="evasive")
    )
    link = w.target_index
    good = mav.MAVLink_set_position_target_local_ned_message(
        5000, 50, 1, mav.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0, 1.0, -0.5, 0, 0, 0
    )
    assert deliver(w, good, link) == []
    te = w.target_endpoint
    assert te.stats.inputs_accepted == 1
    assert te.last_input_time_boot_ms == 5000
    for _ in range(100):
        w.step()
    assert w.target_state.v_north_mps == pytest.approx(1.0, rel=1e-6)
    assert w.target_state.v_east_mps == pytest.approx(-0.5, rel=1e-6)
    # Position-mask, wrong frame, NaN and wrong system are all dropped.
    for bad in (
        mav.MAVLink_set_position_target_local_ned_message(
            0, 50, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, 1, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mav.MAVLink_set_position_target_local_ned_message(
            0, 50, 1, mav.MAV_FRAME_BODY_NED, 3135, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0
        ),
        mav.MAVLink_set_position_target_local_ned_message(
            0, 50, 1, mav.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0, math.nan, 0, 0, 0, 0
        ),
        mav.MAVLink_set_position_target_local_ned_message(
            0, 51, 1, mav.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0
        ),
    ):
        deliver(w, bad, link)
    assert te.stats.inputs_accepted == 1
    # Accelerations beyond Table 1 are limited by the behaviour.
    deliver(
        w,
        mav.MAVLink_set_position_target_local_ned_message(
            6000, 50, 1, mav.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0, 50.0, 0, 0, 0, 0
        ),
        link,
    )
    for _ in range(1000):
        w.step()
    s = w.target_state
    assert math.hypot(s.v_north_mps, s.v_east_mps) <= 10.0 + 1e-9
    assert abs(s.a_north_mps2) <= 3.0 / math.sqrt(2.0) + 1e-9


# -- junk --------------------------------------------------------------------------------------
_floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
_u8 = st.integers(0, 255)


@st.composite
def hostile_messages(draw: st.DrawFn) -> Any:
    kind = draw(st.sampled_from(["att", "cmd", "cmdint", "param", "read", "stream", "mode", "mission"]))
    ts, tc = draw(st.sampled_from([0, 1, 2, 255])), draw(st.sampled_from([0, 1, 100, 7]))
    if kind == "att":
        return mav.MAVLink_set_attitude_target_message(
            draw(st.integers(0, 2**32 - 1)),
            ts,
            tc,
            draw(_u8),
            [draw(_floats) for _ in range(4)],
            draw(_floats),
            draw(_floats),
            draw(_floats),
            draw(_floats),
        )
    if kind == "cmd":
        cmd = draw(st.sampled_from([176, 400, 510, 511, 512, 520, 410, 519, 20, 22, 0, 65535]))
        return mav.MAVLink_command_long_message(ts, tc, cmd, draw(_u8), *[draw(_floats) for _ in range(7)])
    if kind == "cmdint":
        cmd = draw(st.sampled_from([176, 400, 511, 512]))
        return mav.MAVLink_command_int_message(
            ts,
            tc,
            draw(_u8),
            cmd,
            0,
            0,
            *[draw(_floats) for _ in range(4)],
            draw(st.integers(-(2**31), 2**31 - 1)),
            draw(st.integers(-(2**31), 2**31 - 1)),
            draw(_floats),
        )
    if kind == "param":
        name = draw(
            st.sampled_from([b"ROLL_LIMIT_DEG", b"WP_LOITER_RAD", b"TRIM_ARSPD_CM", b"\xff\xfe", b""])
        )
        return mav.MAVLink_param_set_message(ts, tc, name, draw(_floats), draw(_u8))
    if kind == "read":
        return mav.MAVLink_param_request_read_message(
            ts, tc, b"X" * draw(st.integers(0, 16)), draw(st.integers(-32768, 32767))
        )
    if kind == "stream":
        return mav.MAVLink_request_data_stream_message(
            ts, tc, draw(_u8), draw(st.integers(0, 65535)), draw(_u8)
        )
    if kind == "mode":
        return mav.MAVLink_set_mode_message(ts, draw(_u8), draw(st.integers(0, 2**32 - 1)))
    return mav.MAVLink_mission_request_list_message(ts, tc, draw(_u8))


@pytest.mark.slow
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(hostile_messages(), min_size=1, max_size=8))
def test_hostile_field_values_never_crash_or_corrupt(msgs: list[Any]) -> None:
    w = make_world(target=TargetConfig(behaviour="evasive"))
    for m in msgs:
        w.deliver(0, received(m))
        w.deliver(w.target_index, received(m))
        w.step()
    ep = w.slots[0].endpoint
    assert ep.stats.handler_errors == 0
    assert w.target_endpoint.stats.handler_errors == 0
    for _ in range(50):
        w.step()
    s = w.slots[0].state
    assert all(math.isfinite(v) for v in (s.north_m, s.east_m, s.down_m, s.roll_rad, s.yaw_rad))
    assert abs(s.roll_rad) <= math.radians(35.0) + 0.2


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_datagrams_decode_to_nothing_harmful(data: bytes) -> None:
    from mavlink_io import MavlinkCodec

    codec = MavlinkCodec(1, 1)
    w = make_world()
    for m in codec.parse(data, ("127.0.0.1", 1)):
        w.deliver(0, m)
    assert w.slots[0].endpoint.stats.handler_errors == 0


def test_px4_profile_offboard_through_the_endpoint() -> None:
    """PX4: setpoints stream (5 Hz) in Hold, OFFBOARD accepted after > 1 s, loss -> Hold after ~1 s."""
    w = make_world(profile=Profile.PX4)
    w.initial_output()
    q = quaternion_from_euler(0.2, 0.05, 0.0)
    for _ in range(7):  # 1.4 s at 5 Hz
        deliver(w, mav.MAVLink_set_attitude_target_message(w.time_boot_ms, 1, 1, 0, q, 0, 0, 0, 0.6))
        for _ in range(20):
            w.step()
    c = mav.MAV_CMD_DO_SET_MODE
    assert ack_of(command(w, c, 1, 6), c) == mav.MAV_RESULT_ACCEPTED
    assert w.slots[0].endpoint.heartbeat().custom_mode == px4_custom_mode(6)
    assert w.slots[0].modes.is_externally_steered
    for _ in range(5):
        deliver(w, mav.MAVLink_set_attitude_target_message(w.time_boot_ms, 1, 1, 0, q, 0, 0, 0, 0.6))
        for _ in range(20):
            w.step()
    assert w.slots[0].state.roll_rad == pytest.approx(0.2, abs=0.03)
    for _ in range(150):  # 1.5 s without setpoints
        w.step()
    assert w.slots[0].endpoint.heartbeat().custom_mode == px4_custom_mode(4, 3)
    assert any("failsafe" in text for _, text in w.events)
