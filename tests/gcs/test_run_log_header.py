"""The run log's meta records describe the planner actually flown (docs/INTERFACES.md section 4):
the first one, written before any planner exists, says so; a new one comes before the first tick of
every planner change (team change, parameters), and each is checked against the configuration. The
experiments' reader returns them all."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import pytest
from test_daemon_memory import TARGET, Harness

from experiments.logs import read_run_log
from gcs.config import GcsConfig
from gcs.web.replay import read_replay, replay_hello

# deliberately not the defaults, nor Table 1's values (TrackingParams.for_aircraft)
PLANNER = {
    "lambda_d": 42.0,
    "lambda_d_one_aircraft": 77.0,
    "roll_bandwidth_per_s": 1.7,
    "mhe_residual_weights": "paper",
    "beta1": 0.05,
    "airspeeds_mps": (14.0, 16.0),
    "past_horizon": 6,
    "sigma_euler_deg": 2.0,
}


def records(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def assert_describes(meta: dict[str, Any], config: GcsConfig, team: list[int]) -> None:
    """The meta record's params are the configuration's, for that team."""
    p, params = config.planner, meta["params"]
    idx = [list(config.engagement.sysids).index(s) for s in team]
    assert meta["team"] == team
    assert meta["planner"] == p.kind
    assert params["lambda_d"] == (p.lambda_d_one_aircraft if len(team) == 1 else p.lambda_d)
    assert params["roll_bandwidth_per_s"] == [p.roll_bandwidth_per_s] * len(team)
    assert params["mhe_residual_weights"] == p.mhe_residual_weights
    assert params["beta1"] == p.beta1
    assert params["airspeeds_mps"] == [p.airspeeds_mps[i] for i in idx]
    assert params["past_horizon"] == p.past_horizon
    assert params["max_roll_rad"] == pytest.approx(math.radians(p.max_roll_deg))
    assert params["noise"]["sigma_euler_rad"] == pytest.approx(math.radians(p.sigma_euler_deg))
    # altitudes from telemetry (none configured): the scripted aircraft fly at 40 and 45 m
    assert params["altitudes_m"] == [[40.0, 45.0][i] for i in idx]


async def test_meta_records_follow_the_planner_flown(tmp_path: Path) -> None:
    run_log = tmp_path / "run.jsonl"
    h = Harness({"planner": PLANNER, "recorder": {"run_log": str(run_log)}})
    async with h:
        await h.engage()
        # the target is lost long enough for the planner to stop, then seen again: the same planner
        # restarts (a reset, not a change: no new meta record)
        for _ in range(5):
            await h.tick(target=None)
        for _ in range(10):
            await h.tick()
        # aircraft 2 goes silent: a one-aircraft plan (its own lambda_d), then the pair again
        waiter = asyncio.create_task(h.event(lambda e: e["what"] == "aircraft link lost"))
        a1 = h.aircraft[1]
        while not waiter.done():
            a1.advance(1.0)
            a1.emit(h.k * 1000, TARGET)
            h.k += 1
            await asyncio.sleep(0.05)
        for _ in range(3):
            await h.tick(only=(1,))
        # back: aircraft 2 rejoins the plan once its window is full again (gcs.window)
        for _ in range(h.config.planner.past_horizon + 3):
            await h.tick()
        config = h.config
    lines = records(run_log)
    metas = [(i, r) for i, r in enumerate(lines) if r["kind"] == "meta"]
    first_tick = next(i for i, r in enumerate(lines) if r["kind"] == "tick")
    # the first line is a meta record, written at the first tick, before any planner existed
    assert metas[0][0] == 0
    assert lines[0]["params"] is None
    assert lines[0]["reason"] == "start"
    assert lines[0]["team"] is None
    assert lines[0]["version"] == 2
    assert lines[0]["sysids"] == [1, 2]
    assert lines[0]["origin"]["lat_deg"] == pytest.approx(35.7185)
    assert first_tick > 0
    planned = [(i, r) for i, r in metas if r["params"] is not None]
    assert [r["reason"] for _, r in planned] == ["planner", "team change", "team change"]
    for (_, meta), team in zip(planned, ([1, 2], [1], [1, 2]), strict=True):
        assert_describes(meta, config, team)
    # each comes right before the first tick planned with it, which plans for its team
    ticks = {r["k"]: (i, r) for i, r in enumerate(lines) if r["kind"] == "tick"}
    for i, meta in planned:
        j, tick = ticks[meta["k"]]
        assert j > i
        assert tick["sysids"] == meta["team"]
        assert tick["t_s"] == pytest.approx(meta["t_s"])
        assert not any(r["kind"] == "tick" for r in lines[i + 1 : j])
        assert tick["status"] != "no_measurement"
    # and no tick before the first planner was planned
    assert all(r["status"] == "no_measurement" for r in lines[: planned[0][0]] if r["kind"] == "tick")

    # the web replay shows the planner flown (its horizon and period), not the first record's null
    hello = replay_hello(read_replay(run_log), "run")
    assert hello["future_horizon"] == planned[0][1]["params"]["future_horizon"]
    assert hello["sample_period_s"] == config.planner.sample_period_s

    log = read_run_log(run_log)
    assert log.meta == lines[0]
    assert [dict(m) for m in log.planners] == [m for _, m in planned]
    assert dict(log.params) == planned[0][1]["params"]
    assert log.sysids == (1, 2)
    assert len(log.ticks) == len(ticks)
    assert len(log.events) == sum(1 for r in lines if r["kind"] == "event")


def test_the_reader_takes_a_version_1_log_and_refuses_other_aircraft(tmp_path: Path) -> None:
    origin = {"lat_deg": 35.0, "lon_deg": -120.0, "alt_m": 250.0}
    meta = {"kind": "meta", "version": 1, "origin": origin, "sysids": [1, 2], "planner": "minmax",
            "params": {"lambda_d": 10.0}}
    path = tmp_path / "v1.jsonl"
    path.write_text(json.dumps(meta) + "\n")
    log = read_run_log(path)
    assert dict(log.params) == {"lambda_d": 10.0}
    assert len(log.planners) == 1
    path.write_text(json.dumps(meta) + "\n" + json.dumps({**meta, "sysids": [1]}) + "\n")
    from experiments.errors import LogFormatError

    with pytest.raises(LogFormatError, match="other sysids"):
        read_run_log(path)
