"""The daemon against the real emulator (in-process, loopback UDP, lockstep, kinematic): the frames
check of docs/DESIGN.md section 2 and the PX4 profile (OFFBOARD after a setpoint pre-stream)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from emulator_kit import Rig
from gcs_testkit import FakePlanner
from pymavlink import mavutil

from gcs.planning import PlannerSpec
from mavlink_io import dialect
from planner import Planner

# A run is bounded by Rig.wall_limit_s; the timeout turns any hang into a failure, not a stuck suite.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]


def tlog_messages(path: Path, types: list[str]) -> list[tuple[float, Any]]:
    """(wall time [s], message) of the given types in a .tlog, read back with pymavlink."""
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    for _ in range(2_000_000):
        msg = conn.recv_match(type=types)
        if msg is None:
            break
        out.append((float(msg._timestamp), msg))
    conn.close()
    return out


def constant_roll_factory(roll_paper_rad: float) -> Any:
    def factory(spec: PlannerSpec) -> Planner:
        return FakePlanner(spec.params.n_aircraft, spec.params.past_horizon, roll_paper=roll_paper_rad)

    return factory


async def test_positive_mavlink_roll_turns_right_and_the_planner_sees_psi_decreasing(tmp_path: Path) -> None:
    """u_paper = -0.3 rad is MAVLink roll +0.3 (right wing down): the emulated aircraft must turn right
    (ATTITUDE yaw increasing, read back from the .tlog with pymavlink) and the daemon's planner-frame
    heading psi (run log) must decrease, at the rate g tan(phi) / s of a coordinated turn."""
    rig = Rig(tmp_path, duration_s=40.0, n_aircraft=1, planner_factory=constant_roll_factory(-0.3))
    result = await rig.run()
    commanded = [t for t in result.ticks if t["commanded_sysids"] == [1]]
    assert len(commanded) >= 15
    assert all(t["roll_cmd_mav_rad"] == pytest.approx([0.3]) for t in commanded)
    assert all(t["roll_cmd_paper_rad"] == pytest.approx([-0.3]) for t in commanded)
    t_on = commanded[0]["t_s"] + 2.0  # roll settled (tau 0.46 s)
    steady = [t for t in commanded if t["t_s"] >= t_on]
    psi = np.array([t["uav_states"][0][2] for t in steady])
    phi = np.array([t["uav_states"][0][3] for t in steady])
    assert np.all(np.diff(psi) < 0.0)
    assert float(np.mean(phi)) == pytest.approx(-0.3, abs=0.02)  # phi_paper = -roll_mav (noisy ATTITUDE)
    rate = -np.mean(np.diff(psi))  # [rad/tick] = [rad/s] with T_s = 1 s
    assert rate == pytest.approx(9.81 * math.tan(0.3) / 15.0, rel=0.1)
    # what the emulator itself sent: ATTITUDE yaw increasing, roll +0.3
    atts = [m for _, m in tlog_messages(tmp_path / "run.tlog", ["ATTITUDE"]) if m.time_boot_ms >= t_on * 1000]
    assert len(atts) >= 50
    yaw = np.unwrap([m.yaw for m in atts])
    t = np.array([m.time_boot_ms * 1e-3 for m in atts])
    assert np.all(np.diff(yaw[::10]) > 0.0)  # over 1 s (10 Hz ATTITUDE has sensor noise)
    assert float(np.polyfit(t, yaw, 1)[0]) == pytest.approx(9.81 * math.tan(0.3) / 15.0, rel=0.1)
    assert float(np.mean([m.roll for m in atts])) == pytest.approx(0.3, abs=0.02)
    # and its truth log agrees
    truth = [r for r in result.truth_aircraft(1) if r["t_s"] >= t_on and r["mode"] == "GUIDED"]
    assert np.all(np.diff(np.unwrap([r["yaw_rad"] for r in truth])) > 0.0)
    assert len(truth) >= 100


async def test_px4_profile_prestreams_then_offboard(tmp_path: Path) -> None:
    """PX4: attitude + thrust setpoints streamed > 2 Hz for > 1 s before DO_SET_MODE(1, 6, 0), then
    OFFBOARD held (no COM_OF_LOSS_T failsafe). Free run at 2.5x real time (at 5x, a 0.2 s stall of a
    loaded machine is a 1 s gap of vehicle time and trips the 1 s failsafe), not lockstep: in lockstep the
    emulator applies input received between ticks at the next tick, so an aircraft in Hold sees the
    pre-stream as 1 Hz bursts and refuses OFFBOARD (reported to the emulator's owner)."""
    rig = Rig(
        tmp_path,
        duration_s=36.0,
        real_time_factor=2.5,
        daemon_overrides={"engagement": {"profile": "px4"}},
        emulator_options={"profile": "px4", "lockstep": False},
    )
    result = await rig.run()
    msgs = tlog_messages(tmp_path / "run.tlog", ["SET_ATTITUDE_TARGET", "COMMAND_LONG", "HEARTBEAT"])
    for sysid in (1, 2):
        mode_cmds = [
            (w, m)
            for w, m in msgs
            if m.get_type() == "COMMAND_LONG"
            and m.target_system == sysid
            and m.command == dialect.MAV_CMD_DO_SET_MODE
        ]
        assert mode_cmds
        w_mode, cmd = mode_cmds[0]
        assert (cmd.param1, cmd.param2, cmd.param3) == (1.0, 6.0, 0.0)  # DO_SET_MODE(1, 6, 0): OFFBOARD
        pre = [
            w
            for w, m in msgs
            if m.get_type() == "SET_ATTITUDE_TARGET" and m.target_system == sysid and w < w_mode
        ]
        # pre-stream: more than 1 s (wall, which here is slower than vehicle time) at more than 2 Hz
        assert pre
        assert w_mode - pre[0] > 1.0
        assert len(pre) / (w_mode - pre[0]) > 2.0
        sps = [m for _, m in msgs if m.get_type() == "SET_ATTITUDE_TARGET" and m.target_system == sysid]
        assert {m.type_mask for m in sps} == {7}  # attitude + thrust, body rates ignored
        assert {round(m.thrust, 3) for m in sps} == {0.55}
        # the emulated PX4 accepted OFFBOARD (its own pre-stream check) and stayed in it
        modes = [r["mode"] for r in result.truth_aircraft(sysid) if r["t_s"] >= 16.0]
        assert set(modes) == {"OFFBOARD"}
        assert result.emulator.world.slots[sysid - 1].modes.offboard_failsafes == 0
    engaged = [t for t in result.ticks if t["t_s"] >= 16.0]
    assert engaged
    assert all(t["commanded_sysids"] == [1, 2] for t in engaged)
