"""No build on the tick path: the worker keeps one planner per shape and re-parameterises it when only
per-flight values change; a build the ticks need runs off the tick path while ticks go on unplanned;
the start-up builds cover every team size; an altitude change in flight re-parameterises the running
planner without a restart (fake planners: the numerics are tested in tests/planner)."""

from __future__ import annotations

import asyncio
import threading
from dataclasses import replace
from typing import Any

import numpy as np
from gcs_testkit import FakePlanner
from test_daemon_memory import Harness

from gcs.config import GcsConfig
from gcs.daemon import Daemon
from gcs.planning import PlannerFactory, PlannerSpec, PlannerWorker
from gcs.tracker import MIN_HEIGHT_SAMPLES, TrackerCore
from planner import Measurement, Planner, SolverOptions, TrackingParams


class ReparamPlanner(FakePlanner):
    """A fake planner that can be re-parameterised (as planner.mpcmhe.MpcMhe)."""

    def __init__(self, spec: PlannerSpec) -> None:
        super().__init__(spec.params.n_aircraft, spec.params.past_horizon)
        self.params = spec.params
        self.reparameterised: list[TrackingParams] = []

    def reparameterise(self, params: TrackingParams) -> None:
        self.params = params
        self.reparameterised.append(params)


async def test_worker_reparameterises_instead_of_building() -> None:
    built: list[PlannerSpec] = []

    def factory(spec: PlannerSpec) -> Planner:
        built.append(spec)
        return ReparamPlanner(spec)

    worker = PlannerWorker(factory, "thread")
    base = PlannerSpec("minmax", TrackingParams.for_aircraft(2), SolverOptions())
    moved = replace(base, params=replace(base.params, altitudes_m=(61.0, 52.0), airspeeds_mps=(16.0, 17.0),
                                         lambda_d=30.0))
    lone = replace(base, params=TrackingParams.for_aircraft(1))
    m = Measurement(np.zeros((2, 4)), np.zeros(2), np.zeros(2))
    try:
        await worker.build(base)  # off the worker, into its cache (thread mode)
        await worker.prepare(base)
        await worker.step(base, m)
        await worker.step(moved, m)
        await worker.step(moved, m)
        await worker.prepare(lone)
    finally:
        worker.close()
    assert [s.params.n_aircraft for s in built] == [2, 1]  # one build per shape, none for new values
    planner = worker._cache.get(moved)
    assert isinstance(planner, ReparamPlanner)
    assert planner.reparameterised == [moved.params]
    assert planner.params == moved.params
    assert len(planner.measurements) == 3  # the window is kept across the new values
    assert base.build_key == moved.build_key != lone.build_key


def test_prebuild_covers_every_team_size_whatever_the_altitudes() -> None:
    for overrides in ({}, {"altitudes_m": (50.0, 55.0, 60.0)}):
        config = GcsConfig().with_overrides({"engagement": {"sysids": (1, 2, 3)}, "planner": overrides})
        specs = TrackerCore(config).prebuild_specs()
        assert [s.params.n_aircraft for s in specs] == [3, 2, 1]
        assert len({s.build_key for s in specs}) == 3
        # every team a loss can leave has the build key of one of them
        core = TrackerCore(config)
        for team in ((1, 2, 3), (1, 3), (2, 3), (2,), (3,)):
            params = core._params_for(team, dict.fromkeys(team, 47.0))
            key = PlannerSpec(config.planner.kind, params, core.options).build_key
            assert key in {s.build_key for s in specs}


class GatedBuild:
    """A factory whose two-aircraft build waits for ``gate`` (a long compile)."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.planners: list[FakePlanner] = []

    def __call__(self, spec: PlannerSpec) -> Planner:
        if spec.params.n_aircraft == 2 and not self.gate.wait(30.0):
            raise RuntimeError("gate never opened")
        p = FakePlanner(spec.params.n_aircraft, spec.params.past_horizon)
        self.planners.append(p)
        return p


class BuildHarness(Harness):
    """test_daemon_memory's harness with another planner factory."""

    def __init__(self, factory: PlannerFactory) -> None:
        super().__init__()
        opener = self.daemon._open_endpoint
        self.daemon = Daemon(self.config, planner_factory=factory, open_endpoint=opener)
        self.ticks = self.daemon.subscribe_ticks()
        self.events = self.daemon.subscribe_events()


async def test_a_build_runs_off_the_tick_path_and_ticks_go_on() -> None:
    factory = GatedBuild()
    try:
        async with BuildHarness(factory) as h:
            records = [await h.tick() for _ in range(MIN_HEIGHT_SAMPLES + 6)]
            # ticks carry on, in order, none dropped, nothing commanded while the build runs
            assert [r["k"] for r in records] == list(range(len(records)))
            assert h.daemon.ticks_dropped == 0
            statuses = [r["status"] for r in records]
            assert statuses[MIN_HEIGHT_SAMPLES - 1:] == ["planner_building"] * 7, statuses
            assert not any(r["engaged"] for r in records)
            assert not h.daemon.planner_ready.is_set()
            factory.gate.set()
            ev = await h.event(lambda e: e["what"] == "planner built" and e.get("n_aircraft") == 2)
            assert ev["why"] == "start-up"
            records = await h.engage()
            statuses = [r["status"] for r in records]
            # the built planner is primed with the estimation window kept meanwhile (gcs.window): no
            # warm-up, converged and engaged at once
            assert "warming_up" not in statuses, statuses
            assert statuses[0] == "converged"
            assert records[-1]["commanded_sysids"] == [1, 2]
            assert h.daemon.ticks_dropped == 0
    finally:
        factory.gate.set()


async def test_altitude_change_in_flight_reparameterises_without_restart() -> None:
    planners: list[ReparamPlanner] = []

    def factory(spec: PlannerSpec) -> Planner:
        p = ReparamPlanner(spec)
        planners.append(p)
        return p

    events: list[dict[str, Any]] = []
    async with BuildHarness(factory) as h:
        await asyncio.wait_for(h.daemon.planner_ready.wait(), 10)
        await h.engage()
        (pair,) = [p for p in planners if p.n == 2]
        before = len(pair.measurements)
        climbed = h.daemon.config.with_overrides({"planner": {"altitudes_m": (70.0, 75.0)}})
        h.daemon.core.config = climbed  # as new telemetry-derived values would arrive
        records = [await h.tick() for _ in range(3)]
        events = list(h.daemon.events)
    assert all(r["commanded_sysids"] == [1, 2] for r in records)
    assert [r["status"] for r in records] == ["converged"] * 3
    whats = [e["what"] for e in events]
    assert whats.count("planner re-parameterised") == 1
    assert "planner restarted" not in whats
    assert pair.reparameterised[-1].altitudes_m == (70.0, 75.0)
    assert pair.resets == 1  # only the first session's reset
    assert len(pair.measurements) == before + 3  # the window goes on
    assert len([p for p in planners if p.n == 2]) == 1
    session = h.daemon.core.session
    assert session is not None
    assert session.spec.params.altitudes_m == (70.0, 75.0)
