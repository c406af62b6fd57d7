"""Per-aircraft boot clocks (EmulatorConfig.boot_offsets_s, --boot-offsets): every time stamp an
aircraft sends is world time + its offset, SYSTEM_TIME carries the one world GPS/UTC clock, and
lockstep maps each aircraft's setpoint stamps back to world time (ticks on aircraft 1's clock)."""

from __future__ import annotations

import itertools
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from test_mavlink_endpoint import command, deliver

from autopilot_sim.cli import build_parser, config_from_args
from autopilot_sim.errors import InvalidConfigError
from autopilot_sim.modes import quaternion_from_euler
from autopilot_sim.world import EmulatorConfig, World

U0_US = 1_767_225_600_000_000  # the documented default GPS/UTC time at world time 0


def _stamps(outputs: list[tuple[int, int, object]]) -> dict[tuple[int, str], int]:
    out: dict[tuple[int, str], int] = {}
    for link, _comp, m in outputs:
        t = m.get_type()  # type: ignore[attr-defined]
        if t in ("ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME"):
            out[(link, t)] = int(m.time_boot_ms)  # type: ignore[attr-defined]
        if t == "GPS_RAW_INT":
            out[(link, t)] = int(m.time_usec)  # type: ignore[attr-defined]
    return out


def test_every_stamp_is_world_time_plus_the_aircrafts_offset() -> None:
    offsets = (0.0, 37.2, 5.013)
    w = World(EmulatorConfig(airframe="kinematic", n_aircraft=3, boot_offsets_s=offsets))
    w.initial_output()
    for s in (1, 2, 3):  # SYSTEM_TIME is off until asked for (as the daemon does)
        command(w, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_SYSTEM_TIME, 500_000, sysid=s)
    checked: set[tuple[int, str]] = set()
    for _ in range(200):
        outputs = w.step()
        world_us = w.time_us
        for (link, kind), stamp in _stamps(outputs).items():
            off_us = round(offsets[link] * 1e6)
            if kind == "GPS_RAW_INT":
                assert stamp == world_us + off_us
            else:
                assert stamp == (world_us + off_us) // 1000
            checked.add((link, kind))
        for link, _comp, m in outputs:
            if m.get_type() == "SYSTEM_TIME":
                # the world's one GPS clock; its difference to the boot clock is the boot epoch
                assert m.time_unix_usec == U0_US + world_us
                assert m.time_unix_usec - 1000 * m.time_boot_ms == U0_US - round(offsets[link] * 1e6)
    kinds = ("ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "GPS_RAW_INT")
    assert checked == {(link, k) for link in range(3) for k in kinds}
    # HOME_POSITION on request carries the boot clock in us too
    home = [m for m in command(w, mav.MAV_CMD_GET_HOME_POSITION, sysid=2) if m.get_type() == "HOME_POSITION"]
    assert home[0].time_usec == w.time_us + 37_200_000


def test_no_offsets_is_one_clock_for_all() -> None:
    w = World(EmulatorConfig(airframe="kinematic", n_aircraft=2))
    w.initial_output()
    for _ in range(100):
        outputs = w.step()
        for (_link, kind), stamp in _stamps(outputs).items():
            assert stamp == (w.time_us if kind == "GPS_RAW_INT" else w.time_boot_ms)


def _answer(w: World, link: int, stamp_ms: int) -> None:
    q = quaternion_from_euler(0.1, 0.0, 0.0)
    deliver(w, mav.MAVLink_set_attitude_target_message(stamp_ms, link + 1, 1, 198, q, 0, 0, 0, 0), link)


@pytest.mark.parametrize("offsets", [(0.0, 37.2), (2.35, 0.0)])
def test_lockstep_ticks_on_aircraft_1s_clock_and_maps_each_aircraft_back(
    offsets: tuple[float, float],
) -> None:
    cfg = EmulatorConfig(
        airframe="kinematic", n_aircraft=2, lockstep=True, initial_mode="guided", boot_offsets_s=offsets
    )
    w = World(cfg)
    w.initial_output()
    ticks = []
    while len(ticks) < 3:
        w.step()
        if w.is_tick():
            ticks.append(w.time_us)
    # ticks are 1 s apart, at multiples of 1 s on aircraft 1's clock
    assert [b - a for a, b in itertools.pairwise(ticks)] == [1_000_000, 1_000_000]
    assert all((t + round(offsets[0] * 1e6)) % 1_000_000 == 0 for t in ticks)
    k = w.tick_index
    assert k * 1_000_000 == w.time_us + round(offsets[0] * 1e6)
    own_ms = [(w.time_us + round(o * 1e6)) // 1000 for o in offsets]
    assert not w.tick_satisfied()
    # aircraft 1 answered on its clock; aircraft 2 answered with aircraft 1's stamp: not its instant
    _answer(w, 0, own_ms[0])
    if own_ms[1] != own_ms[0]:
        _answer(w, 1, min(own_ms[0], own_ms[1] - 1))
        assert not w.tick_satisfied()
    # one ms short of aircraft 2's instant on its own clock still holds; the instant itself answers
    _answer(w, 1, own_ms[1] - 1)
    assert not w.tick_satisfied()
    _answer(w, 1, own_ms[1])
    assert w.tick_satisfied()


def test_boot_offset_validation() -> None:
    with pytest.raises(InvalidConfigError, match="one per aircraft"):
        EmulatorConfig(n_aircraft=2, boot_offsets_s=(1.0,))
    with pytest.raises(InvalidConfigError, match="outside"):
        EmulatorConfig(n_aircraft=2, boot_offsets_s=(0.0, -1.0))
    with pytest.raises(InvalidConfigError, match="whole ms"):
        EmulatorConfig(n_aircraft=2, boot_offsets_s=(0.0, 1.0005))
    with pytest.raises(InvalidConfigError, match="finite"):
        EmulatorConfig(n_aircraft=2, boot_offsets_s=(0.0, math.nan))
    with pytest.raises(InvalidConfigError, match="physics steps"):
        EmulatorConfig(n_aircraft=2, lockstep=True, boot_offsets_s=(0.005, 0.0))
    EmulatorConfig(n_aircraft=2, lockstep=True, boot_offsets_s=(0.0, 0.005))  # only aircraft 1 matters


def test_cli_flag() -> None:
    parser = build_parser()
    cfg = config_from_args(parser.parse_args(["--boot-offsets", "0,37.2"]))
    assert cfg.boot_offsets_s == (0.0, 37.2)
    assert config_from_args(parser.parse_args([])).boot_offsets_s == ()
    cfg = config_from_args(parser.parse_args(["--unix-time-at-start", "1e9"]))
    assert cfg.unix_time_at_start_s == 1e9
    with pytest.raises(Exception, match="needs 3"):
        config_from_args(parser.parse_args(["--aircraft", "3", "--boot-offsets", "0,37.2"]))
