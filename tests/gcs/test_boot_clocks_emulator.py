"""The daemon against the real emulator (loopback UDP, lockstep) with a separate boot clock per
aircraft: time_boot_ms of aircraft j = world time + its offset, as for SITL instances started at
different times. Three aircraft, offsets of both signs against the reference (aircraft 1), lockstep
ticks on and off the world's whole seconds, with GPS time (SYSTEM_TIME) as any aircraft with a
position fix has it. (The telemetry pairing alone is
tested against the emulator in its own process, test_boot_clocks_cli.py: in this one the emulator
shares the daemon's event loop, datagrams are read in batches and their wall times mean little.)

Checked against emulator truth: the offsets found are the configured ones to the ms; every tick is
detected by telemetry (never by the wall-clock fallback), once per second; every setpoint is stamped
with its tick's instant on its own aircraft's clock (read back from the tlog); the run log's t_s is
aircraft 1's clock at the tick's world instant, and the aircraft states and detections it used are
those of that instant (or, for detections, of the instant given by their age); and the fused target
measurement is as close to the truth as in the same run with one shared clock.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from emulator_kit import Rig, RunResult
from test_boot_clocks_cli import setpoint_stamps

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

DURATION_S = 55.0


def rig(tmp_path: Path, offsets: tuple[float, ...] | None, gps_time: bool = True) -> Rig:
    tmp_path.mkdir(parents=True, exist_ok=True)
    opts: dict[str, Any] = {}
    if offsets is not None:
        opts["boot_offsets_s"] = offsets
    if not gps_time:
        opts["unix_time_at_start_s"] = 0.0  # SYSTEM_TIME then says 1970: no GPS time, the daemon ignores it
    return Rig(tmp_path, duration_s=DURATION_S, n_aircraft=3, emulator_options=opts)


def fused_errors(result: RunResult, lockstep_offset_s: float) -> list[float]:
    target = {round(r["t_s"], 3): r for r in result.truth if r["kind"] == "target"}
    out = []
    for t in result.ticks:
        key = round(t["t_s"] - lockstep_offset_s, 3)
        if t["engaged"] and t["fused_target_en_m"] is not None and key in target:
            e, n = t["fused_target_en_m"]
            out.append(math.hypot(e - target[key]["east_m"], n - target[key]["north_m"]))
    return out


def rms(values: list[float]) -> float:
    return math.sqrt(float(np.mean(np.square(values))))


def check_against_truth(result: RunResult, offsets: tuple[float, ...]) -> None:
    off_ms = [round(o * 1000) for o in offsets]
    stats = result.events[-1]["stats"]
    assert result.events[-1]["what"] == "daemon stopped"
    # the offsets found are the configured ones, relative to aircraft 1 (the reference timeline)
    assert stats["clock"]["offsets_ms"] == {str(s): off_ms[s - 1] - off_ms[0] for s in (1, 2, 3)}
    # every tick by telemetry, one per second of vehicle time, and lockstep never waited for its timeout
    ticks = result.ticks
    assert sum(15.0 <= t["t_s"] - offsets[0] < DURATION_S for t in ticks) >= 36
    assert stats["clock"]["ticks_by_wall"] == 0
    # (the last one found may not be logged: the emulator's end stops the run while it is planned)
    assert len(ticks) <= stats["clock"]["ticks_by_telemetry"] <= len(ticks) + 1
    assert all(t["tick_trigger"] == "telemetry" for t in ticks)
    steps = [b["k"] - a["k"] for a, b in itertools.pairwise(ticks)]
    assert all(s >= 1 for s in steps)
    assert sum(s != 1 for s in steps) <= 2  # (a loaded machine may lose one)
    assert all(t["t_s"] == pytest.approx(t["k"] * 1.0) for t in ticks)
    # every setpoint carries its tick's instant on its own aircraft's clock (read back from the tlog)
    sent = setpoint_stamps(Path(result.daemon.config.recorder.tlog))
    tick_ms = {t["k"] * 1000 for t in ticks}
    for s in (1, 2, 3):
        own = {t for target, t in sent if target == s}
        assert len(own) >= 25
        assert {t - (off_ms[s - 1] - off_ms[0]) for t in own} <= tick_ms
    engaged = [t for t in ticks if t["commanded_sysids"] == [1, 2, 3]]
    assert len(engaged) >= 25
    assert all(t["clock_offsets_ms"] == stats["clock"]["offsets_ms"] for t in engaged)
    # the run log's t_s is aircraft 1's clock: the tick's world instant is t_s - offset 1, and the
    # aircraft states used at each tick are the ones every aircraft reported at that world instant
    nav = {(round(r["t_s"], 3), r["sysid"]): r for r in result.truth if r["kind"] == "aircraft"}
    dets = {(round(r["t_s"], 3), r["sysid"]): r for r in result.truth if r["kind"] == "detection"}
    checked_states = checked_dets = 0
    for t in engaged:
        world = round(t["t_s"] - offsets[0], 3)
        for s, (east, north, _psi, _phi) in zip(t["sysids"], t["uav_states"], strict=True):
            truth = nav[(world, s)]
            # GLOBAL_POSITION_INT's 1e-7 deg quantisation is ~1 cm
            assert abs(east - truth["nav_east_m"]) < 0.05
            assert abs(north - truth["nav_north_m"]) < 0.05
            checked_states += 1
        assert {d["sysid"] for d in t["detections"]} == {1, 2, 3}
        for d in t["detections"]:
            # each detection's age on the reference timeline points at the truth detection it was
            truth = dets[(round(world - d["age_s"], 3), d["sysid"])]
            assert 0.0 <= d["age_s"] < 0.2
            assert abs(d["east_m"] - truth["east_m"]) < 0.05
            assert abs(d["north_m"] - truth["north_m"]) < 0.05
            checked_dets += 1
    assert checked_states == 3 * len(engaged)
    assert checked_dets == 3 * len(engaged)


@pytest.mark.parametrize(
    ("offsets", "gps_time", "source"),
    [
        # aircraft 2 booted 20.35 s after aircraft 1 (a negative offset against the reference), and
        # lockstep ticks 0.35 s off the world's whole seconds
        ((20.35, 0.0, 57.55), True, "gps"),
        ((0.0, 37.2, 5.013), True, "gps"),
    ],
)
async def test_three_aircraft_with_their_own_boot_clocks(
    tmp_path: Path, offsets: tuple[float, ...], gps_time: bool, source: str
) -> None:
    result = await rig(tmp_path / "offsets", offsets, gps_time).run()
    check_against_truth(result, offsets)
    sources = result.events[-1]["stats"]["clock"]["sources"]
    assert sources == {"1": "anchor", "2": source, "3": source}
    # the fused target measurement is as close to the truth as with one shared clock
    baseline = await rig(tmp_path / "shared", None, gps_time).run()
    check_against_truth(baseline, (0.0, 0.0, 0.0))
    # so lockstep waited for its timeout no more than with one clock (once, at the switch to GUIDED),
    # or where a loaded machine delayed an answer
    assert result.emulator.lockstep_timeouts <= 3
    assert baseline.emulator.lockstep_timeouts <= 3
    err, err0 = fused_errors(result, offsets[0]), fused_errors(baseline, 0.0)
    assert len(err) >= 25
    assert len(err0) >= 25
    assert rms(err) < 1.3 * rms(err0), (rms(err), rms(err0))
    sigma = float(
        np.median([math.sqrt(np.trace(np.array(t["fused_cov_en_m2"]))) for t in result.ticks if t["engaged"]])
    )
    assert rms(err) < 2.5 * sigma, (rms(err), sigma)
