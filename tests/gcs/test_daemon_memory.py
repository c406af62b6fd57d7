"""The daemon against scripted aircraft on the in-memory network: engagement, warm-up, setpoints and
every failsafe rule, with a fake planner (the numerics are tested in tests/planner)."""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
from gcs_testkit import GUIDED, LOITER, FakePlanner, ScriptedAircraft

from gcs.config import GcsConfig
from gcs.daemon import Daemon
from gcs.planning import PlannerSpec
from gcs.tracker import MIN_HEIGHT_SAMPLES
from mavlink_io import (
    Address,
    DatagramTransport,
    MavlinkCodec,
    MemoryNetwork,
    SigningConfig,
    dialect,
    signing_key_from_passphrase,
)
from planner import Planner

TARGET = (20.0, 10.0)


class Harness:
    def __init__(
        self,
        overrides: dict[str, dict[str, Any]] | None = None,
        fail_after: int | None = None,
        signing: SigningConfig | None = None,
    ) -> None:
        self.network = MemoryNetwork()
        base: dict[str, dict[str, Any]] = {
            "planner": {"worker": "thread"},
            "link": {"link_timeout_s": 0.4, "command_timeout_s": 0.2, "request_streams": False},
        }
        for section, values in (overrides or {}).items():
            base.setdefault(section, {}).update(values)
        self.config = GcsConfig().with_overrides(base)
        self.planners: dict[tuple[int, ...], FakePlanner] = {}
        self.fail_after = fail_after

        def factory(spec: PlannerSpec) -> Planner:
            p = FakePlanner(spec.params.n_aircraft, spec.params.past_horizon, fail_after=self.fail_after)
            self.planners[(spec.params.n_aircraft, len(self.planners))] = p
            return p

        async def opener(address: Address) -> DatagramTransport:
            return self.network.open(address)

        self.daemon = Daemon(self.config, planner_factory=factory, open_endpoint=opener)
        self.aircraft = {
            1: ScriptedAircraft(self.network, 1, east=-100.0, north=0.0, signing=signing),
            2: ScriptedAircraft(self.network, 2, east=100.0, north=50.0, up=45.0, signing=signing),
        }
        self.ticks = self.daemon.subscribe_ticks()
        self.events = self.daemon.subscribe_events()
        self.k = 0

    async def __aenter__(self) -> Harness:
        self.task = asyncio.create_task(self.daemon.run(), name="daemon")
        await asyncio.wait_for(self.daemon.ready.wait(), 5)
        for a in self.aircraft.values():
            a.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.daemon.request_stop()
        await asyncio.wait_for(self.task, 5)
        for a in self.aircraft.values():
            a.close()

    def stamp_ms(self, sysid: int, k: int) -> int:
        """The time aircraft ``sysid`` reports at tick k: one shared clock here."""
        return k * 1000

    def reference_tick(self, k: int) -> int:
        """The daemon's tick number (on the reference clock) of the harness's tick k."""
        return k

    async def tick(
        self, target: tuple[float, float] | None = TARGET, only: tuple[int, ...] = (1, 2)
    ) -> dict[str, Any]:
        """Advance every aircraft by one second and return the daemon's record of that tick."""
        k = self.k
        self.k += 1
        for s in only:
            a = self.aircraft[s]
            if k:
                a.advance(1.0)
            a.emit(self.stamp_ms(s, k), target)
        while True:
            record = await asyncio.wait_for(self.ticks.get(), 5)
            if record["k"] == self.reference_tick(k):
                await asyncio.sleep(0)  # let the aircraft tasks take the setpoints just sent
                return record

    async def event(self, predicate: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
        while True:
            ev = await asyncio.wait_for(self.events.get(), 5)
            if predicate(ev):
                return ev

    async def engage(self) -> list[dict[str, Any]]:
        """Run ticks until both aircraft are commanded."""
        records = []
        for _ in range(30):
            records.append(await self.tick())
            if records[-1]["commanded_sysids"] == [1, 2]:
                return records
        raise AssertionError(f"never engaged: {records[-1]}")


@pytest.fixture
async def harness() -> AsyncIterator[Harness]:
    async with Harness() as h:
        yield h


async def test_warm_up_then_guided_then_roll_setpoints(harness: Harness) -> None:
    records = await harness.engage()
    # no altitudes configured: the first ticks average the aircraft heights (no planning yet)
    assert [r["status"] for r in records[: MIN_HEIGHT_SAMPLES - 1]] == ["no_measurement"] * (
        MIN_HEIGHT_SAMPLES - 1
    )
    records = records[MIN_HEIGHT_SAMPLES - 1 :]
    statuses = [r["status"] for r in records]
    # ... while the estimation window fills (gcs.window): the first plan is seeded with the L = 8 ticks
    # measured meanwhile and converges at once, no warm-up of its own
    assert statuses[0] == "converged", statuses
    assert not records[0]["engaged"]  # that tick only requests GUIDED
    # both aircraft were put in GUIDED by DO_SET_MODE(1, 15) after warm-up, not before
    for a in harness.aircraft.values():
        assert a.mode == GUIDED
        assert (dialect.MAV_CMD_DO_SET_MODE, 0) in a.commands
    planner = next(p for p in harness.planners.values() if p.n == 2)
    # while not commanding, the applied input is the measured roll (paper frame: -roll_mav)
    first = planner.measurements[0]
    assert first.applied_roll_input_rad == pytest.approx([-math.radians(10)] * 2)
    for _ in range(2):
        await harness.tick()
    last = planner.measurements[-1]
    assert last.applied_roll_input_rad == pytest.approx([0.2, 0.2])  # the commands of the previous tick
    for a in harness.aircraft.values():
        t_ms, roll, mask = a.setpoints[-1]
        assert mask == 198
        assert roll == pytest.approx(-0.2, abs=1e-6)  # u_paper = +0.2 (left) -> MAVLink roll -0.2
        assert t_ms == (harness.k - 1) * 1000
    rec = harness.daemon.tick_records[-1]
    assert rec["roll_cmd_mav_rad"] == pytest.approx([-0.2, -0.2])
    assert rec["roll_cmd_paper_rad"] == pytest.approx([0.2, 0.2])
    assert rec["latency_s"] is not None
    assert rec["latency_s"] >= 0.0
    # the fused target is the detections' (perfect) position
    assert rec["fused_target_en_m"] == pytest.approx(TARGET, abs=0.05)


async def test_operator_mode_change_stops_commanding_that_aircraft(harness: Harness) -> None:
    await harness.engage()
    harness.aircraft[1].mode = LOITER  # the operator takes aircraft 1
    before = len(harness.aircraft[1].setpoints)
    await harness.tick()
    ev = await harness.event(lambda e: "mode changed" in e["what"])
    assert ev["sysid"] == 1
    for _ in range(12):
        rec = await harness.tick()
    assert len(harness.aircraft[1].setpoints) == before
    assert harness.daemon.core.authority[1].value == "overridden"
    assert rec["sysids"] == [2]
    assert rec["commanded_sysids"] == [2]
    assert harness.aircraft[1].mode == LOITER  # never taken back without an operator command


async def test_stale_detections_stop_commanding_then_resume(harness: Harness) -> None:
    await harness.engage()
    records = [await harness.tick(target=None) for _ in range(5)]
    # within max_detection_age_s (2.5 s) the last detections are still used; then commanding stops
    assert records[0]["engaged"]
    assert records[1]["engaged"]
    assert not any(r["engaged"] for r in records[3:])
    assert all(r["status"] == "no_measurement" for r in records[3:])
    count = {s: len(a.setpoints) for s, a in harness.aircraft.items()}
    await harness.tick(target=None)
    assert {s: len(a.setpoints) for s, a in harness.aircraft.items()} == count
    records = [await harness.tick() for _ in range(10)]
    assert [r["status"] for r in records[:8]] == ["warming_up"] * 8  # a new warm-up after the gap
    assert records[9]["commanded_sysids"] == [1, 2]


async def test_lost_aircraft_continue_with_the_other_then_recover(harness: Harness) -> None:
    await harness.engage()
    lost = harness.daemon.subscribe_events()
    # aircraft 2 goes silent; aircraft 1 keeps reporting until the daemon declares the loss (wall clock)
    waiter = asyncio.create_task(harness.event(lambda e: e["what"] == "aircraft link lost"))
    a1 = harness.aircraft[1]
    while not waiter.done():  # until declared lost, the silent aircraft holds the tick clock
        a1.advance(1.0)
        a1.emit(harness.k * 1000, TARGET)
        harness.k += 1
        await asyncio.sleep(0.05)  # wall time must pass for a wall-clock link timeout
    assert waiter.result()["sysid"] == 2
    records = [await harness.tick(only=(1,)) for _ in range(10)]
    assert records[-1]["sysids"] == [1]
    assert records[-1]["commanded_sysids"] == [1]
    records = [await harness.tick() for _ in range(10)]
    assert records[-1]["sysids"] == [1, 2]
    assert records[-1]["commanded_sysids"] == [1, 2]
    del lost


async def test_consecutive_solver_failures_disengage() -> None:
    async with Harness(fail_after=11, overrides={"safety": {"max_consecutive_failures": 3}}) as h:
        await h.engage()
        records = [await h.tick() for _ in range(6)]
        statuses = [r["status"] for r in records]
        assert "fallback" in statuses
        ev = [e for e in h.daemon.events if e["what"] == "disengaged"]
        assert ev
        assert ev[0]["latched"] is True
        assert h.daemon.core.phase.value == "latched"
        count = {s: len(a.setpoints) for s, a in h.aircraft.items()}
        await h.tick()
        assert {s: len(a.setpoints) for s, a in h.aircraft.items()} == count


async def test_hostile_input_is_counted_and_ignored(harness: Harness) -> None:
    await harness.tick()
    intruder = harness.network.open(("127.0.0.1", 0))
    codec = MavlinkCodec(77, 1)
    intruder.send_to(b"\xfd\x09garbage" * 7, ("127.0.0.1", 14550))
    intruder.send_to(bytes(range(256)), ("127.0.0.1", 14550))
    intruder.send_to(codec.pack(dialect.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)), ("127.0.0.1", 14550))
    nan_codec = MavlinkCodec(1, 1)
    nan_attitude = nan_codec.pack(dialect.MAVLink_attitude_message(99_000, float("nan"), 0, 0, 0, 0, 0))
    # from another address it is a conflicting source for sysid 1 (dropped unread); from the
    # aircraft's own address the state reducer refuses it
    intruder.send_to(nan_attitude, ("127.0.0.1", 14550))
    harness.aircraft[1].transport.send_to(nan_attitude, ("127.0.0.1", 14550))
    for _ in range(3):
        rec = await harness.tick()
    stats = harness.daemon.stats()
    assert stats["codec"]["bad_data"] >= 1
    assert stats["link"]["unknown_system_messages"] == 1
    assert stats["link"]["routes"]["conflicting_packets"] == 1
    assert stats["vehicle_rejected"][1] == 1
    assert rec["k"] == 3
    assert rec["fused_target_en_m"] is not None


async def test_signing_required_refuses_unsigned_injector() -> None:
    key = signing_key_from_passphrase("tracking")
    vehicle_signing = SigningConfig(secret_key=key, accept_unsigned=False)
    overrides = {"link": {"signing_passphrase": "tracking", "signing_required": True}}
    async with Harness(overrides=overrides, signing=vehicle_signing) as h:
        await h.engage()
        injector = h.network.open(("127.0.0.1", 0))
        fake = MavlinkCodec(1, 1)  # unsigned, pretending to be aircraft 1 switching to LOITER
        injector.send_to(
            fake.pack(dialect.MAVLink_heartbeat_message(1, 3, 129, LOITER, 4, 3)), ("127.0.0.1", 14550)
        )
        rec = await h.tick()
        assert h.daemon.stats()["codec"]["signature_rejected"] >= 1
        assert h.daemon.core.authority[1].value == "controlled"
        assert rec["commanded_sysids"] == [1, 2]


async def test_a_silent_aircraft_does_not_hold_the_tick_clock() -> None:
    """Aircraft 2 goes silent but is not yet declared lost (link timeout 5 s wall): ticks still come
    for aircraft 1, after the tick wait (wall), planned without the silent aircraft once its state is
    older than safety.max_state_age_s."""
    overrides = {"link": {"link_timeout_s": 5.0}, "engagement": {"tick_wait_s": 0.1}}
    async with Harness(overrides=overrides) as h:
        await h.engage()
        records = []
        for _ in range(4):
            k = h.k
            h.k += 1
            a1 = h.aircraft[1]
            a1.advance(1.0)
            a1.emit(k * 1000, TARGET)
            while True:  # each tick arrives within the tick wait, not after the 5 s link timeout
                record = await asyncio.wait_for(h.ticks.get(), 1.0)
                if record["k"] == k:
                    break
            records.append(record)
        assert [r["k"] for r in records] == list(range(records[0]["k"], records[0]["k"] + 4))
        assert records[0]["sysids"] == [1, 2]  # 1 s old: still within max_state_age_s
        assert all(r["sysids"] == [1] for r in records[1:])
        assert any(
            e["what"].startswith("aircraft telemetry stale") and e["sysid"] == 2 for e in h.daemon.events
        )
        assert not any(e["what"] == "aircraft link lost" for e in h.daemon.events)


async def test_a_shutdown_during_a_solve_records_that_tick_and_sends_nothing_for_it() -> None:
    h = Harness()
    await h.__aenter__()
    try:
        await h.engage()
        started, release = threading.Event(), threading.Event()
        for p in h.planners.values():
            step = p.step

            def slow_step(m: Any, step: Callable[[Any], Any] = step) -> Any:
                started.set()
                release.wait(10.0)  # the solve outlasts the stop request
                return step(m)

            p.step = slow_step  # type: ignore[method-assign]
        k = h.k
        h.k += 1
        for a in h.aircraft.values():
            a.advance(1.0)
            a.emit(h.stamp_ms(a.sysid, k), TARGET)
        assert await asyncio.to_thread(started.wait, 10.0)
        sent = {s: len(a.setpoints) for s, a in h.aircraft.items()}
        h.daemon.request_stop()
        await h.event(lambda e: e["what"].startswith("shutdown requested"))
        release.set()
        await asyncio.wait_for(h.task, 10)
        records = []
        while not h.ticks.empty():
            records.append(h.ticks.get_nowait())
        # the planner was called for tick k: its record is written, though nothing went out for it
        (record,) = [r for r in records if r["k"] == k]
        assert record["latency_s"] is None
        await asyncio.sleep(0.05)
        assert {s: len(a.setpoints) for s, a in h.aircraft.items()} == sent
    finally:
        release.set()
        await h.__aexit__(None, None, None)
