"""gcs.clock_sync.ClockSync against analytic answers: synthetic aircraft clocks with known offsets,
rates, phases, drift and one-way delays (the true offset of each aircraft against the anchor is known
at every instant), reboots, garbage stamps, and GPS time."""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.clock_sync import ClockSync

U0_MS = 1_767_225_600_000.0  # Unix time of physical time 0 [ms]


@dataclass(frozen=True)
class Clock:
    """An aircraft clock: reads ``off_ms + (1 + drift) * 1000 * tau`` at physical time tau [s]."""

    sysid: int
    off_ms: float
    drift: float = 0.0
    period_s: float = 0.1
    phase_s: float = 0.0

    def read_ms(self, tau: float) -> int:
        return math.floor(self.off_ms + (1.0 + self.drift) * 1000.0 * tau + 1e-6)


Delay = Callable[[int, random.Random], float]


def feed(
    sync: ClockSync,
    clocks: list[Clock],
    t_end_s: float,
    *,
    wall_of: Callable[[float], float] = lambda tau: tau,
    delay: Delay = lambda _s, _r: 1e-5,
    t_start_s: float = 0.0,
    seed: int = 0,
    system_time: bool = False,
    check: Callable[[float], None] | None = None,
) -> None:
    """Every clock sends ATTITUDE and GLOBAL_POSITION_INT at its instants (and SYSTEM_TIME at 1 Hz
    when asked); they arrive at wall_of(tau) + delay, in arrival order (ties: sysid order, as one
    emulator world step sends them)."""
    rng = random.Random(seed)
    arrivals: list[tuple[float, int, int, float, str]] = []
    for c in clocks:
        n0 = math.ceil((t_start_s - c.phase_s) / c.period_s - 1e-9)
        n = n0
        while True:
            tau = c.phase_s + n * c.period_s
            if tau > t_end_s:
                break
            kinds = ["ATTITUDE", "GLOBAL_POSITION_INT"]
            if system_time and (n - n0) % round(1.0 / c.period_s) == 0:
                kinds.append("SYSTEM_TIME")
            for kind in kinds:
                arrivals.append((wall_of(tau) + delay(c.sysid, rng), c.sysid, c.read_ms(tau), tau, kind))
            n += 1
    arrivals.sort(key=lambda a: (a[0], a[1]))
    for wall, sysid, t_ms, tau, kind in arrivals:
        if kind == "SYSTEM_TIME":
            sync.observe_system_time(sysid, round((U0_MS + 1000.0 * tau) * 1000.0), t_ms, wall)
        else:
            sync.observe_telemetry(sysid, t_ms, wall)
        if check is not None:
            check(tau)


def true_offset(c: Clock, anchor: Clock, tau: float) -> float:
    return (c.off_ms + (1.0 + c.drift) * 1000.0 * tau) - (anchor.off_ms + (1.0 + anchor.drift) * 1000.0 * tau)


def test_coincident_samples_give_the_exact_offset_from_the_first_pair() -> None:
    """The emulator's case: every aircraft samples at the same instants (one burst per instant)."""
    clocks = [Clock(1, 20_350.0), Clock(2, 0.0), Clock(3, 57_550.0)]
    sync = ClockSync([1, 2, 3])
    seen: list[dict[int, int]] = []
    feed(sync, clocks, 30.0, check=lambda _tau: seen.append(sync.offsets()))
    assert sync.anchor == 1
    expected = {1: 0, 2: -20_350, 3: 37_200}
    assert sync.offsets() == expected
    # never a wrong value on the way: each offset is exact from the moment it is known
    assert all(v == expected[s] for o in seen for s, v in o.items())
    assert seen[5] == expected  # known after the first instant's burst
    assert sync.to_reference(3, clocks[2].read_ms(30.0)) == clocks[2].read_ms(30.0) - 37_200
    assert sync.to_vehicle(2, 30_000) == 9_650
    # a time more than a reboot jump from the clock's latest cannot be placed on the timeline
    assert sync.to_reference(3, clocks[2].read_ms(30.0) - 10_001) is None
    assert sync.to_reference(3, clocks[2].read_ms(30.0) + 10_001) is None


def test_lockstep_like_time_faster_than_wall_with_holds_is_exact() -> None:
    """Vehicle time 12x faster than the wall, held 0.3 s at every whole second (lockstep): a clock
    offset against the daemon's monotonic clock would drift by seconds; the pairing does not."""

    def wall_of(tau: float) -> float:
        return tau / 12.0 + 0.3 * math.floor(tau + 1e-9)

    clocks = [Clock(1, 0.0), Clock(2, 37_200.0)]
    sync = ClockSync([1, 2])
    # aircraft 1's datagrams first in each burst (as the emulator sends them), aircraft 2's 1-2 ms
    # later (a receiver draining the burst): within BURST_GAP_S they are one instant, not a gap
    # during which aircraft 1's clock ran (at 12x that would be 12-24 ms)
    feed(sync, clocks, 60.0, wall_of=wall_of, delay=lambda s, r: 1.5e-3 * (s - 1) + r.uniform(0, 5e-4))
    assert sync.offsets() == {1: 0, 2: 37_200}
    assert sync.source(2) == "telemetry"


def _spiky(base: dict[int, float], p: float = 0.2, spike_s: float = 0.08) -> Delay:
    def delay(sysid: int, rng: random.Random) -> float:
        return base[sysid] + (rng.uniform(0.0, spike_s) if rng.random() < p else 0.0)

    return delay


def test_independent_phases_at_wall_rate_with_delay_spikes() -> None:
    """Two autopilots at wall rate, 10 Hz streams 37 ms out of phase, equal 5 ms base delays and 20%
    of datagrams delayed by up to 80 ms: more than half of the pairs see no spike on either link, so
    the median of rho (d_y - d_x) is exactly 0 and the estimate is the true offset."""
    clocks = [Clock(1, 1_000.0), Clock(2, 38_200.0, phase_s=0.037)]
    sync = ClockSync([1, 2])
    feed(sync, clocks, 60.0, delay=_spiky({1: 0.005, 2: 0.005}), seed=1)
    assert sync.offsets() == {1: 0, 2: 37_200}


def test_a_constant_delay_asymmetry_biases_one_way_pairing_but_not_gps_time() -> None:
    """Aircraft 2's link is 20 ms slower: telemetry pairing sees c + rho (d_1 - d_2) = c - 20 ms (no
    one-way method can tell a constant asymmetry); SYSTEM_TIME's boot epochs are delay-free."""
    clocks = [Clock(1, 1_000.0), Clock(2, 38_200.0, phase_s=0.037)]
    delay = _spiky({1: 0.005, 2: 0.025}, p=0.1)
    sync = ClockSync([1, 2])
    feed(sync, clocks, 30.0, delay=delay, seed=2)
    assert sync.offset_ms(2) == 37_200 - 20
    sync = ClockSync([1, 2])
    feed(sync, clocks, 30.0, delay=delay, seed=2, system_time=True)
    assert sync.offset_ms(2) == 37_200
    assert sync.source(2) == "gps"


def test_drift_is_followed() -> None:
    """Aircraft 2's crystal runs 100 ppm fast: its offset grows 0.1 ms per second (60 ms in 10 min);
    the windowed median follows it within 1.5 ms (half a window of lag is ~0.3 ms, plus rounding)."""
    clocks = [Clock(1, 0.0), Clock(2, 37_200.0, drift=100e-6, phase_s=0.05)]
    sync = ClockSync([1, 2])
    errors: list[float] = []

    def check(tau: float) -> None:
        c = sync.offset_ms(2)
        if tau > 5.0 and c is not None:
            errors.append(c - true_offset(clocks[1], clocks[0], tau))

    feed(sync, clocks, 600.0, delay=_spiky({1: 0.002, 2: 0.002}, p=0.1), check=check)
    assert len(errors) > 20_000
    assert max(abs(e) for e in errors) < 1.5, max(abs(e) for e in errors)
    assert sync.offset_ms(2) == pytest.approx(37_260.0, abs=1.5)


def test_reboot_of_an_aircraft_is_re_estimated() -> None:
    clocks = [Clock(1, 5_000.0), Clock(2, 42_200.0)]
    sync = ClockSync([1, 2])
    feed(sync, clocks, 50.0)
    assert sync.offset_ms(2) == 37_200
    # aircraft 2 reboots at tau = 52 s: silent 2 s, then its clock starts again from 0
    rebooted = Clock(2, -52_000.0)
    feed(sync, [clocks[0], rebooted], 70.0, t_start_s=50.05)
    assert sync.reboots(2) == 1
    assert sync.offset_ms(2) == rebooted.read_ms(60.0) - clocks[0].read_ms(60.0) == -57_000
    assert sync.offset_ms(1) == 0


def test_reboot_of_the_anchor_keeps_the_timeline() -> None:
    clocks = [Clock(1, 5_000.0), Clock(2, 42_200.0)]
    sync = ClockSync([1, 2])
    feed(sync, clocks, 50.0)
    ref_before = sync.to_reference(1, clocks[0].read_ms(50.0))
    rebooted = Clock(1, -52_000.0)
    feed(sync, [rebooted, clocks[1]], 70.0, t_start_s=50.05)
    assert sync.reboots(1) == 1
    # the reference timeline goes on: 20 s later it reads 20 s more, through either aircraft
    assert ref_before is not None
    assert sync.to_reference(1, rebooted.read_ms(70.0)) == ref_before + 20_000
    assert sync.to_reference(2, clocks[1].read_ms(70.0)) == ref_before + 20_000
    assert sync.offset_ms(1) == -57_000


def test_a_lone_aircraft_that_reboots_is_anchored_again() -> None:
    sync = ClockSync([1])
    feed(sync, [Clock(1, 5_000.0)], 20.0)
    assert sync.offsets() == {1: 0}
    feed(sync, [Clock(1, -22_000.0)], 30.0, t_start_s=22.0)
    assert sync.reboots(1) == 1
    assert sync.offsets() == {1: 0}


def test_isolated_garbage_stamps_change_nothing() -> None:
    """Single stamps far back (0), far ahead (2^32 - 1) or random, between good telemetry: the
    clock goes on and the offsets stay exact (a reboot needs 3 stamps that continue each other)."""
    clocks = [Clock(1, 0.0), Clock(2, 37_200.0)]
    sync = ClockSync([1, 2])
    rng = random.Random(3)
    feed(sync, clocks, 20.0)
    wall = 20.0
    for i in range(200):
        tau = 20.0 + 0.1 * (i + 1)
        wall = tau
        for c in clocks:
            sync.observe_telemetry(c.sysid, c.read_ms(tau), wall)
        bad = rng.choice([0, 1, 2**32 - 1, rng.randrange(2**32)])
        sync.observe_telemetry(rng.choice((1, 2)), bad, wall + 1e-4)
        sync.observe_telemetry(rng.choice((1, 2)), -5, wall + 2e-4)  # out of range
        assert sync.offsets() == {1: 0, 2: 37_200}
    assert sync.reboots(1) == sync.reboots(2) == 0
    assert sync.ignored >= 400


def test_the_first_configured_aircraft_is_the_anchor_and_a_silent_one_is_replaced() -> None:
    sync = ClockSync([1, 2], anchor_wait_s=2.0)
    sync.observe_telemetry(2, 40_000, 0.0)
    assert sync.anchor is None
    assert sync.offsets() == {}
    sync.observe_telemetry(1, 3_000, 0.001)
    assert sync.anchor == 1
    sync.observe_telemetry(2, 40_000, 0.0011)
    assert sync.offsets() == {1: 0, 2: 37_000}
    # aircraft 1 never heard: aircraft 2 anchors the timeline after anchor_wait_s
    sync = ClockSync([1, 2], anchor_wait_s=2.0)
    for i in range(30):
        sync.observe_telemetry(2, 40_000 + 100 * i, 0.1 * i)
    assert sync.anchor == 2
    assert sync.offsets() == {2: 0}


def test_gps_time_is_ignored_when_implausible() -> None:
    sync = ClockSync([1, 2])
    feed(sync, [Clock(1, 0.0), Clock(2, 37_200.0)], 5.0)
    for bad in (0, 1, 2**64 - 1, 10**15):  # no GPS fix yet (0), before 2017, beyond 2096
        sync.observe_system_time(2, bad, 5_000, 5.0)
    assert sync.source(2) == "telemetry"
    assert sync.offset_ms(2) == 37_200


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 3),
            st.one_of(st.integers(-(2**63), 2**64), st.sampled_from([0, 1, 2**32 - 1, 2**32])),
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(0, 100)),
            st.booleans(),
        ),
        max_size=80,
    )
)
def test_any_input_is_survived(events: list[tuple[int, int, float, bool]]) -> None:
    sync = ClockSync([1, 2, 3])
    for sysid, t, wall, system_time in events:
        if system_time:
            sync.observe_system_time(sysid, t, t, wall)
        else:
            sync.observe_telemetry(sysid, t, wall)
        for s, c in sync.offsets().items():
            assert isinstance(c, int)
            assert sync.to_vehicle(s, 1000) == 1000 + c


@pytest.mark.parametrize("offsets", [(0.0, 0.0, 0.0), (20_350.0, 0.0, 57_550.0)])
def test_batched_arrivals_keep_the_burst_order_of_the_first_pairs(offsets: tuple[float, ...]) -> None:
    """Datagrams drained in batches (an emulator in the daemon's own event loop): every arrival
    0.7 ms after the previous one, whichever instant it belongs to, so wall time cannot tell the
    same burst from the next and the two pairing directions differ by one telemetry period. The
    order of the very first pairs (aircraft 2 and 3 first heard right after aircraft 1) decides, and
    the offsets are exact from the start to the end; a shared clock stays exactly 0."""
    clocks = [Clock(s, off) for s, off in zip((1, 2, 3), offsets, strict=True)]
    sync = ClockSync([1, 2, 3])
    expected = {s: round(c.off_ms - clocks[0].off_ms) for s, c in zip((1, 2, 3), clocks, strict=True)}
    i = 0
    for n in range(600):  # 60 s at 10 Hz
        for c in clocks:
            for _ in ("ATTITUDE", "GLOBAL_POSITION_INT"):
                i += 1
                sync.observe_telemetry(c.sysid, c.read_ms(0.1 * n), 0.0007 * i)
                known = sync.offsets()
                assert all(known[s] == expected[s] for s in known), (n, known)
    assert sync.offsets() == expected


@pytest.mark.parametrize("delayed_s", [0.008, 0.015, 0.05])
def test_one_delayed_read_among_the_first_pairs_does_not_choose_the_direction(delayed_s: float) -> None:
    """A receiver behind a sender faster than the wall (lockstep as fast as possible): every arrival
    0.7 ms after the previous one, except that the busy daemon read aircraft 2's first datagram
    ``delayed_s`` late. With two or three samples per direction, that one gap made the median of
    the right direction look like a gap between instants and the other like one burst: the offset
    then stayed one telemetry period (100 ms) off for the whole run (1 run in 25 under load). The
    delayed pairs are corrected by the wall time between them until the clock's rate is known, and
    outvoted after three instants: exact from then on, before the first control tick."""
    clocks = [Clock(1, 37_200.0), Clock(2, 0.0)]
    sync = ClockSync([1, 2])
    wall = 0.0
    for n in range(600):  # 60 s at 10 Hz
        for c in clocks:
            for m in ("ATTITUDE", "GLOBAL_POSITION_INT"):
                first_of_2 = n == 0 and c.sysid == 2 and m == "ATTITUDE"
                wall += delayed_s if first_of_2 else 0.0007
                sync.observe_telemetry(c.sysid, c.read_ms(0.1 * n), wall)
                if n >= 3:
                    assert sync.offsets() == {1: 0, 2: -37_200}, (n, sync.offsets())
    assert sync.offsets() == {1: 0, 2: -37_200}
