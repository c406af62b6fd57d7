"""The daemon against scripted aircraft (in-memory network) whose boot clocks differ, and one that
reboots mid-track: ticks on the reference timeline (aircraft 1's clock), setpoints stamped on each
aircraft's own clock, a reboot left out until its clock is re-estimated, then served again."""

from __future__ import annotations

import pytest
from test_daemon_memory import Harness

pytestmark = pytest.mark.timeout(120)


class OffsetHarness(Harness):
    """Aircraft j reports time k * 1000 + offsets[j] at tick k (its own boot clock)."""

    def __init__(self, offsets: dict[int, int]) -> None:
        super().__init__()
        self.offsets = dict(offsets)

    def stamp_ms(self, sysid: int, k: int) -> int:
        return k * 1000 + self.offsets[sysid]

    def reference_tick(self, k: int) -> int:
        return self.stamp_ms(1, k) // 1000  # the tick on the reference (aircraft 1's) clock


def stamps(h: Harness, sysid: int) -> set[int]:
    return {t for t, _roll, _mask in h.aircraft[sysid].setpoints}


@pytest.mark.parametrize("offsets", [{1: 0, 2: 37_200}, {1: 37_200, 2: 0}])
async def test_setpoints_stamped_on_each_aircrafts_own_clock(offsets: dict[int, int]) -> None:
    async with OffsetHarness(offsets) as h:
        records = await h.engage()
        # the reference timeline is aircraft 1's clock: its first tick is the whole second it read
        assert records[0]["k"] == offsets[1] // 1000
        assert all(r["t_s"] == r["k"] * 1.0 for r in records)
        for a in h.aircraft.values():
            a.setpoints.clear()
        ticks = []
        for _ in range(8):
            r = await h.tick()
            ticks.append(r["k"])
            assert r["commanded_sysids"] == [1, 2]
            assert r["tick_trigger"] == "telemetry"
            # both detections are from the telemetry instant on their own clocks: the same age
            ages = {d["age_s"] for d in r["detections"]}
            assert len(ages) == 1
            assert abs(ages.pop()) < 1.0
        relative = offsets[2] - offsets[1]
        assert r["clock_offsets_ms"] == {"1": 0, "2": relative}
        # tick k is k * 1000 on aircraft 1's clock and k * 1000 + relative on aircraft 2's (the
        # repetitions of the command sent before the eight ticks carry the tick before them)
        before = ticks[0] - 1
        assert set(ticks) <= {t // 1000 for t in stamps(h, 1)} <= {before, *ticks}
        assert {t * 1000 for t in ticks} <= stamps(h, 1)
        assert {t * 1000 + relative for t in ticks} <= stamps(h, 2)
        assert stamps(h, 2) <= {t * 1000 + relative for t in (before, *ticks)}
        assert h.daemon.stats()["clock"]["ticks_by_wall"] == 0


async def test_a_rebooting_aircraft_is_left_out_then_served_on_its_new_clock() -> None:
    async with OffsetHarness({1: 0, 2: 37_200}) as h:
        await h.engage()
        for _ in range(3):
            assert (await h.tick())["commanded_sysids"] == [1, 2]
        k_reboot = h.k
        h.offsets[2] = 500 - k_reboot * 1000  # its clock reads 500 ms at tick k_reboot: back by 37.2 s + k s
        records = [await h.tick() for _ in range(25)]
        # every tick still came, on telemetry (aircraft 1's when aircraft 2 could not be placed)
        assert [r["k"] for r in records] == list(range(k_reboot, k_reboot + 25))
        assert all(r["tick_trigger"] == "telemetry" for r in records)
        # the reboot is taken at the third stamp of the new clock; aircraft 2 then rejoins the plan once
        # its new clock has a full window (L = 8 ticks, nothing of its old boot stitched in), while
        # aircraft 1 is commanded at every tick throughout (gcs.window)
        left_out = [j for j, r in enumerate(records) if r["sysids"] != [1, 2]]
        assert 1 + 8 <= len(left_out) <= 5 + 8
        assert all(r["sysids"] == [1, 2] for r in records[left_out[-1] + 1 :])
        assert all(1 in r["commanded_sysids"] for r in records)
        assert records[-1]["commanded_sysids"] == [1, 2]
        assert records[-1]["clock_offsets_ms"] == {"1": 0, "2": 500 - k_reboot * 1000}
        ev = await h.event(lambda e: e["what"].startswith("aircraft clock went back"))
        assert ev["sysid"] == 2
        assert h.daemon.stats()["clock"]["reboots"] == {1: 0, 2: 1}
        # after the reboot its setpoints carry its new clock: tick k is k * 1000 + 500 - k_reboot * 1000
        new = {t for t in stamps(h, 2) if t < 37_200}
        assert new
        assert new <= {k * 1000 + 500 - k_reboot * 1000 for k in range(k_reboot, k_reboot + 25)}
        assert max(new) == (k_reboot + 24) * 1000 + 500 - k_reboot * 1000


def test_tick_clock_counts_how_each_tick_was_found() -> None:
    from gcs.tracker import TickClock

    clock = TickClock(1.0, wait_s=0.25)
    assert clock.update([0, 0], 0.0) == 0
    assert clock.update([1000, 900], 0.1) is None  # aircraft 2 lags: the wall wait starts
    assert clock.update([1000, 1000], 0.2) == 1  # ...and its telemetry arrives in time
    assert clock.update([2000, 1900], 1.0) is None
    assert clock.update([2000, 1900], 1.3) == 2  # it does not: the wall wait ends
    assert (clock.by_telemetry, clock.by_wall, clock.last_trigger) == (2, 1, "wall")
