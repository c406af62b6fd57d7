"""Reboots at any uptime (issue 10 item 5), the daemon against scripted aircraft on the in-memory
network: ticks continue at once (the tick count restarts with the reference timeline, on the same
10 s bound that declares a reboot), the rebooted aircraft's window is dropped (never stitched across
the reboot) and the others keep their setpoints at every tick."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest
from test_daemon_memory import Harness

pytestmark = pytest.mark.timeout(120)

L = 8


class RebootHarness(Harness):
    """Aircraft j reports ``k * 1000 + offsets[j]`` at tick k; ``sysids`` are the configured ones."""

    def __init__(self, sysids: tuple[int, ...]) -> None:
        super().__init__({"engagement": {"sysids": sysids}})
        self.sysids = sysids
        self.offsets = dict.fromkeys(sysids, 0)
        #: whose clock the daemon's reference timeline follows (the anchor, or its successor)
        self.reference_sysid = sysids[0]

    def stamp_ms(self, sysid: int, k: int) -> int:
        return k * 1000 + self.offsets[sysid]

    def reference_tick(self, k: int) -> int:
        return self.stamp_ms(self.reference_sysid, k) // 1000

    async def step(self) -> dict[str, Any]:
        return await self.tick(only=self.sysids)

    async def step_unconfirmed(self, sysid: int) -> None:
        """One tick whose record is not awaited: ``sysid``'s first stamps of a new clock, which the
        clock estimator takes as a reboot only at the third (a corrupt stamp is not a reboot)."""
        k = self.k
        self.k += 1
        for s in self.sysids:
            a = self.aircraft[s]
            a.advance(1.0)
            a.emit(self.stamp_ms(s, k), (20.0, 10.0))
        await asyncio.sleep(0.05)

    def reboot(self, sysid: int, uptime_ms: int = 1_500) -> None:
        """From the next tick on, ``sysid``'s clock reads ``uptime_ms`` (a new boot)."""
        self.offsets[sysid] = uptime_ms - self.k * 1000


async def test_a_lone_aircraft_rebooting_at_15_s_uptime_is_ticked_at_once() -> None:
    async with RebootHarness((1,)) as h:
        records = [await h.step() for _ in range(16)]
        assert records[-1]["commanded_sysids"] == [1]
        k_reboot = h.k
        h.reboot(1)  # 16 s of uptime -> 1.5 s: back by 14.5 s, more than a reboot jump, less than 60 s
        for _ in range(2):
            await h.step_unconfirmed(1)
        # the third stamp of the new clock confirms the reboot; from then on one tick per second
        after = [await h.step() for _ in range(L + 4)]
        assert [r["k"] for r in after] == [3 + j for j in range(L + 4)]
        ev = await h.event(lambda e: e["what"].startswith("reference timeline went back"))
        assert ev["level"] == "warning"
        # a new boot session is a new aircraft: its window starts from nothing (the fake planner warms
        # up for L steps after a reset), never stitched to the old boot's measurements: the new count
        # starts at tick 1 (the first stamps of the new clock, 1.5 s), the first plan comes at 1 + L
        status = {r["k"]: r["status"] for r in after}
        assert all(status[k] == "warming_up" for k in range(3, 1 + L))
        assert status[1 + L] == "converged"
        assert after[-1]["commanded_sysids"] == [1]
        assert k_reboot + 2 + len(after) == h.k


@pytest.mark.parametrize("rebooted", [1, 2])
async def test_a_reboot_at_15_s_uptime_leaves_the_other_commanded_at_every_tick(rebooted: int) -> None:
    async with RebootHarness((1, 2)) as h:
        await h.engage()
        for _ in range(16 - h.k):
            assert (await h.step())["commanded_sysids"] == [1, 2]
        other = 3 - rebooted
        h.reboot(rebooted)
        h.reference_sysid = other  # the anchor's reboot: the timeline goes on, placed by aircraft 2
        records = [await h.step() for _ in range(L + 4)]
        # the reference timeline goes on (the other aircraft's clock): one tick per second, and the
        # other aircraft commanded at every one of them
        assert [r["k"] for r in records] == [records[0]["k"] + j for j in range(len(records))]
        assert all(other in r["commanded_sysids"] for r in records)
        ev = await h.event(lambda e: e["what"].startswith("aircraft rebooted"))
        assert ev["sysid"] == rebooted
        assert ev["window_dropped"] is True
        # back in the plan once its new boot has a full window of its own
        left_out = [r for r in records if rebooted not in r["sysids"]]
        assert L <= len(left_out) <= L + 3
        assert records[-1]["commanded_sysids"] == [1, 2]
