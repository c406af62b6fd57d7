"""Issue 10, mode authority without latching, over real loopback sockets: the operator wins at once,
what brings an aircraft back (operator engage; by policy its return to GUIDED; a reboot at 15 s or
200 s of uptime as a new aircraft), and ticks continuing for the other aircraft meanwhile."""

from __future__ import annotations

from typing import Any

import pytest
from gcs_testkit import AUTO, GUIDED, LOITER
from trust_kit import UdpHarness

from mavlink_io import dialect

pytestmark = pytest.mark.timeout(120)

ALTITUDES = {"planner": {"altitudes_m": (40.0, 45.0)}}  # no height averaging: engaged in ~10 ticks


def overrides(**safety: Any) -> dict[str, dict[str, Any]]:
    return {**ALTITUDES, "safety": safety}


async def ticks_until(h: UdpHarness, predicate: Any, limit: int = 40) -> list[dict[str, Any]]:
    records = []
    for _ in range(limit):
        records.append(await h.tick())
        if predicate(records[-1]):
            return records
    raise AssertionError(f"condition not reached in {limit} ticks: {records[-1]}")


@pytest.mark.parametrize("resume", [False, True])
async def test_operator_wins_at_once_and_what_brings_the_aircraft_back(resume: bool) -> None:
    async with UdpHarness(overrides(resume_on_control_mode=resume)) as h:
        await h.engage()
        a1 = h.aircraft[1]
        a1.mode = LOITER  # the operator takes aircraft 1
        sent = len(a1.setpoints)
        rec = await h.tick()
        assert 1 not in rec["commanded_sysids"]
        assert len(a1.setpoints) <= sent + 1  # at most one already in flight
        sent = len(a1.setpoints)
        assert h.daemon.core.authority[1].value == "overridden"
        a1.mode = GUIDED  # someone else puts it back in GUIDED
        if resume:
            await ticks_until(h, lambda r: r["commanded_sysids"] == [1, 2], limit=15)
            assert h.daemon.core.authority[1].value == "controlled"
            assert [e for e in h.daemon.events if "commanding resumes" in e["what"]]
            return
        records = [await h.tick() for _ in range(12)]
        assert all(1 not in r["commanded_sysids"] for r in records)
        assert records[-1]["commanded_sysids"] == [2]
        assert len(a1.setpoints) == sent
        h.daemon.operator_command("engage")  # the operator brings it back
        await ticks_until(h, lambda r: r["commanded_sysids"] == [1, 2], limit=15)
        assert h.daemon.core.authority[1].value == "controlled"


class RebootHarness(UdpHarness):
    """Aircraft 2 runs its own boot clock, ``uptime_s`` at tick ``reboot_k`` when it reboots (its clock
    starts again at 0.3 s, it comes back in AUTO)."""

    def __init__(self, uptime_s: float, reboot_k: int, **kw: Any) -> None:
        super().__init__(**kw)
        self.offset2 = int(uptime_s * 1000) - reboot_k * 1000
        self.reboot_k = reboot_k
        self.rebooted_at: int | None = None

    def stamp_ms(self, sysid: int, k: int) -> int:
        if sysid == 1:
            return k * 1000
        if self.rebooted_at is not None:
            return (k - self.rebooted_at) * 1000 + 300
        return k * 1000 + self.offset2

    def reboot(self) -> None:
        self.rebooted_at = self.k
        a2 = self.aircraft[2]
        a2.mode = AUTO
        a2.roll_cmd = None
        a2.commands.clear()


@pytest.mark.parametrize("uptime_s", [15.0, 200.0])
async def test_reboot_is_a_new_aircraft_reacquired_and_reengaged(uptime_s: float) -> None:
    """Before: the reboot's AUTO heartbeat overrode aircraft 2 for good: never commanded again."""
    reboot_k = 13
    async with RebootHarness(uptime_s, reboot_k, overrides=overrides()) as h:
        await h.engage()
        while h.k < reboot_k:
            assert (await h.tick())["commanded_sysids"] == [1, 2]
        h.reboot()
        records = await ticks_until(h, lambda r: r["commanded_sysids"] == [1, 2], limit=40)
        ev = [e for e in h.daemon.events if e["what"].startswith("aircraft rebooted")]
        assert len(ev) == 1
        assert ev[0]["sysid"] == 2
        assert h.daemon.stats()["clock"]["reboots"][2] == 1
        # reacquired: a new mode request, GUIDED confirmed, its setpoints on its new clock
        a2 = h.aircraft[2]
        assert (dialect.MAV_CMD_DO_SET_MODE, 0) in a2.commands
        assert a2.mode == GUIDED
        assert h.daemon.core.authority[2].value == "controlled"
        assert a2.setpoints[-1][0] < 60_000
        # ticks went on for aircraft 1 throughout (one record per tick, none missing)
        assert [r["k"] for r in records] == list(range(records[0]["k"], records[0]["k"] + len(records)))
        assert all(1 in r["sysids"] for r in records)


async def test_reboot_without_reengagement_waits_for_the_operator() -> None:
    reboot_k = 13
    async with RebootHarness(200.0, reboot_k, overrides=overrides(reengage_after_reboot=False)) as h:
        await h.engage()
        while h.k < reboot_k:
            await h.tick()
        h.reboot()
        records = [await h.tick() for _ in range(25)]
        assert all(2 not in r["commanded_sysids"] for r in records)
        assert h.daemon.core.authority[2].value == "overridden"
        h.daemon.operator_command("engage")
        await ticks_until(h, lambda r: r["commanded_sysids"] == [1, 2], limit=20)
