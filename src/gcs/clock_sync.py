"""Per-aircraft boot clocks on one reference timeline (sans I/O: times and wall times passed in).

Every autopilot stamps its telemetry with its own boot clock (``time_boot_ms``). Two ArduPlane SITL
instances started seconds apart, or two real autopilots, disagree by their boot-time difference and
drift apart slowly (crystal tolerance, tens of ppm). The daemon compares times on one *reference
timeline*: the clock of the *anchor* aircraft, the first configured aircraft (or, if it stays
silent for ``anchor_wait_s`` of wall time after the first telemetry, the first aircraft heard). Each
aircraft j has an offset ``c_j`` [ms, integer]::

    time_boot_ms of j  =  reference time  +  c_j          (c_anchor = 0)

so a time of j is ``t - c_j`` on the reference timeline and a reference time ``T`` is ``T + c_j`` on
j's clock (the stamp of a setpoint sent to j). Offsets are estimated pairwise, between aircraft,
by two methods, the better available one first:

1. **GPS time** (SYSTEM_TIME with a plausible ``time_unix_usec``, which ArduPilot and PX4 fill from
   GPS; an aircraft that reports GLOBAL_POSITION_INT has a fix, so it has GPS time): the boot epoch
   ``E_j = time_unix_usec / 1000 - time_boot_ms`` is the Unix time at which j's boot clock read 0,
   and ``c_x - c_y = E_y - E_x`` exactly, whatever the network delays or the receiver's load (both
   fields are sampled together on the vehicle). Median over a window of epochs per aircraft (one
   bad GPS second does not move it; a slow drift of the boot clock is followed).
2. **Telemetry pairing** (no GPS time yet, or none streamed): each ATTITUDE / GLOBAL_POSITION_INT of
   aircraft x is paired with the latest telemetry of every other aircraft y received before it,
   giving a sample ``d = t_x - t_y - rho_y g`` of ``c_x - c_y`` (``d = t_x - t_y`` when ``g <= G``),
   where ``g`` is the wall time between the two arrivals, ``rho_y`` y's clock rate against the wall
   (vehicle ms per wall ms, measured from its own stream) and ``G`` (:data:`BURST_GAP_S`) the spread
   within which arrivals count as one burst: samples taken at one instant (one emulator world step)
   are compared as they are, samples further apart are corrected by how far y's clock ran in
   between. This needs no assumption that vehicle time runs at wall speed (lockstep and SITL
   speed-up do not), which is why it is preferred to an offset against the daemon's own monotonic
   clock, ``min(receive time - vehicle time)``: that one-way-delay lower envelope is exact only for
   clocks running at wall rate. The estimate is the median of the last :data:`PAIR_WINDOW` samples
   of one direction (robust to fewer than half delayed or reordered datagrams, follows drift within
   half a window, a few seconds). The two directions (x after y, y after x) agree once corrected
   when the aircraft sample at unrelated instants; when they sample at the same instants (the
   emulator, GPS-synchronised schedulers) they differ by one telemetry period and the right one is
   the direction whose partner came in the same burst: median gap within ``G`` against beyond
   ``2 G`` for the other, each over at least :data:`MIN_GAP_SAMPLES` pairs (one read that a busy
   receiver delayed among the first pairs is not evidence). When the gaps cannot tell (a receiver
   that drains datagrams in batches or lags behind a sender faster than the wall, so that wall time
   says nothing of sending time), the choice made so far is kept: first the order of the very
   first pairs (x first heard right after y, before an earlier instant existed to pair with), else
   a reading equal to the partner's (one shared clock, the usual reason for coincident sampling).
   Error: exact for coincident samples read in bursts; otherwise ``rho`` times the median
   difference of the two links' one-way delays (including how late a busy receiver read them),
   plus at most ``rho * G``: a few ms at wall rate on a LAN, more with clocks running many times
   faster than the wall on a loaded receiver. No one-way method can see a constant delay
   asymmetry; GPS time can, which is why the daemon asks every aircraft for SYSTEM_TIME.

Offsets move only when the estimate differs from the current one by more than
:data:`HYSTERESIS_MS` (no flapping between two ms), and are integers, like ``time_boot_ms``: with a
shared clock (the emulator without boot offsets, or GPS-synchronised autopilots) every offset is
exactly 0 and the daemon behaves exactly as with one clock.

A vehicle whose clock goes back by more than ``reboot_jump_ms`` has rebooted: its samples are
dropped and its offset re-estimated against the other aircraft, so the reference timeline goes on
(also when the anchor reboots). A lone aircraft that reboots is anchored again at 0: the timeline
restarts (:class:`gcs.tracker.TickClock` restarts its count then). An aircraft without an offset yet
has no reference time (``to_reference`` is None): the daemon leaves it out until it has one.
Nothing here raises on what arrives from the network: out-of-range times are ignored and counted.
"""

from __future__ import annotations

import statistics
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "BURST_GAP_S",
    "HYSTERESIS_MS",
    "MIN_GAP_SAMPLES",
    "MIN_GPS_SAMPLES",
    "MIN_PAIR_SAMPLES",
    "PAIR_WINDOW",
    "ClockEvent",
    "ClockSync",
]

#: arrivals within this wall time of each other count as one burst (no rate correction) [s].
BURST_GAP_S = 0.003
#: telemetry pair samples kept per ordered pair of aircraft (the median's window).
PAIR_WINDOW = 128
#: telemetry pair samples needed (in the direction used) before an offset is estimated.
MIN_PAIR_SAMPLES = 1
#: telemetry pair samples needed in each direction before their median gaps may choose between
#: them: one read delayed by a busy receiver among the first few samples must not choose.
MIN_GAP_SAMPLES = 16
#: GPS boot-epoch samples kept per aircraft, and needed before they are used.
GPS_WINDOW = 32
MIN_GPS_SAMPLES = 1
#: a full window's medians are recomputed every this many new samples.
SUMMARY_EVERY = 8
#: two estimates within this agree [ms].
AGREE_MS = 2.0
#: an estimate must differ from the current offset by more than this to replace it [ms].
HYSTERESIS_MS = 0.6
#: consecutive stamps that continue each other but not the clock, needed to take them as a new clock.
REBOOT_CONFIRM = 3
#: a partner's latest telemetry older than this (wall) is not paired with [s].
MAX_PAIR_AGE_S = 1.0
#: plausible GPS time: 2017-01-01 .. 2096 [us since the Unix epoch].
_UNIX_MIN_US = 1_483_228_800_000_000
_UNIX_MAX_US = 4_000_000_000_000_000
_UINT32 = 1 << 32
#: rate of a vehicle clock against the wall assumed until its stream spans this much wall time [s].
_RATE_SPAN_S = 0.5


def _median(values: list[float]) -> float:
    values.sort()
    n = len(values)
    mid = n // 2
    return values[mid] if n % 2 else 0.5 * (values[mid - 1] + values[mid])


@dataclass(frozen=True, slots=True)
class ClockEvent:
    """Something worth an event record: ``what`` in words, ``extra`` for the record."""

    level: str
    what: str
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(slots=True)
class _Clock:
    sysid: int
    last_ms: int | None = None
    last_wall_s: float = float("-inf")
    offset_ms: int | None = None
    source: str = ""
    #: (wall s, vehicle ms) of recent telemetry: the clock's rate against the wall
    trace: deque[tuple[float, int]] = field(default_factory=lambda: deque(maxlen=64))
    #: boot epochs from SYSTEM_TIME [ms since the Unix epoch], and their median (None: no epochs)
    epochs: deque[float] = field(default_factory=lambda: deque(maxlen=GPS_WINDOW))
    epoch_median: float | None = None
    reboots: int = 0
    #: (vehicle ms, wall s, count) of stamps that do not continue the clock (a reboot if confirmed)
    candidate: tuple[int, float, int] | None = None

    def rate(self) -> float | None:
        """Vehicle ms per wall ms over the recent stream (None until it spans enough wall time)."""
        if len(self.trace) < 2:
            return None
        (w0, t0), (w1, t1) = self.trace[0], self.trace[-1]
        if w1 - w0 < _RATE_SPAN_S:
            return None
        return min(max((t1 - t0) / ((w1 - w0) * 1000.0), 0.0), 1000.0)


class ClockSync:
    """Offsets of each aircraft's boot clock against the reference timeline (module docstring).

    Args:
        sysids: the aircraft, the first one being the preferred anchor.
        reboot_jump_ms: a time going back by more than this is a reboot [ms].
        anchor_wait_s: how long (wall) to wait for the preferred anchor once any aircraft is heard [s].
    """

    def __init__(self, sysids: Iterable[int], *, reboot_jump_ms: int = 10_000, anchor_wait_s: float = 2.0):
        self.sysids = tuple(sysids)
        self.reboot_jump_ms = reboot_jump_ms
        self.anchor_wait_s = anchor_wait_s
        self._clocks = {s: _Clock(s) for s in self.sysids}
        self._pairs: dict[tuple[int, int], deque[tuple[float, float]]] = {}
        #: per pair key: (samples appended when last summarised, median gap, offset estimate)
        self._summary: dict[tuple[int, int], tuple[int, float, float]] = {}
        self._appended: dict[tuple[int, int], int] = {}
        self.anchor: int | None = None
        self._first_heard_s: float | None = None
        #: out-of-range times ignored (counted, never raised).
        self.ignored = 0
        #: per pair of aircraft (low sysid, high sysid), which one's telemetry is paired with the
        #: other's latest (the later one in a burst), once the gaps have told or a choice was needed
        self._direction: dict[tuple[int, int], int] = {}

    # -- queries -----------------------------------------------------------------------------------
    def offset_ms(self, sysid: int) -> int | None:
        """c_j [ms] (vehicle time minus reference time), None while unknown."""
        c = self._clocks.get(sysid)
        return None if c is None else c.offset_ms

    def source(self, sysid: int) -> str:
        """How the offset was found: ``anchor``, ``gps``, ``telemetry`` ('' while unknown)."""
        c = self._clocks.get(sysid)
        return "" if c is None else c.source

    def offsets(self) -> dict[int, int]:
        """The known offsets [ms]."""
        return {s: c.offset_ms for s, c in self._clocks.items() if c.offset_ms is not None}

    def to_reference(self, sysid: int, vehicle_ms: int | None) -> int | None:
        """A time of ``sysid``'s clock on the reference timeline [ms].

        None when the offset is unknown, or when ``vehicle_ms`` is more than a reboot jump away from
        the clock's latest time (a reboot not confirmed yet, or a corrupt stamp that someone else
        stored): it cannot be placed on the timeline.
        """
        x = self._clocks.get(sysid)
        if x is None or x.offset_ms is None or vehicle_ms is None:
            return None
        if x.last_ms is not None and abs(vehicle_ms - x.last_ms) > self.reboot_jump_ms:
            return None
        return vehicle_ms - x.offset_ms

    def to_vehicle(self, sysid: int, reference_ms: int) -> int | None:
        """A reference time on ``sysid``'s clock [ms] (None: offset unknown)."""
        c = self.offset_ms(sysid)
        return None if c is None else reference_ms + c

    def reboots(self, sysid: int) -> int:
        return self._clocks[sysid].reboots if sysid in self._clocks else 0

    # -- input -------------------------------------------------------------------------------------
    def observe_telemetry(self, sysid: int, vehicle_ms: int, wall_s: float) -> list[ClockEvent]:
        """An ATTITUDE or GLOBAL_POSITION_INT of ``sysid`` stamped ``vehicle_ms`` arrived at ``wall_s``."""
        x = self._clocks.get(sysid)
        if x is None:
            return []
        if not isinstance(vehicle_ms, int) or not 0 <= vehicle_ms < _UINT32 or wall_s != wall_s:
            self.ignored += 1
            return []
        events: list[ClockEvent] = []
        if x.last_ms is not None and 0 < x.last_ms - vehicle_ms <= self.reboot_jump_ms:
            return []  # a reordered datagram: not newer than what we have
        if x.last_ms is not None and not self._continues(x, x.last_ms, x.last_wall_s, vehicle_ms, wall_s):
            # back by more than a reboot jump, or ahead of what the clock can have run: a reboot, or
            # a corrupt stamp. Only REBOOT_CONFIRM consecutive stamps that continue each other (and
            # none continuing the old clock in between) make it a new clock.
            cand = x.candidate
            if cand is not None and self._continues(x, cand[0], cand[1], vehicle_ms, wall_s, known=False):
                x.candidate = (vehicle_ms, wall_s, cand[2] + 1)
            else:
                x.candidate = (vehicle_ms, wall_s, 1)
            if x.candidate[2] < REBOOT_CONFIRM:
                self.ignored += 1
                return []
            events.append(self._reboot(x, vehicle_ms))
        x.candidate = None
        if self._first_heard_s is None:
            self._first_heard_s = wall_s
        for y in self._clocks.values():
            if y is x or y.last_ms is None or not 0.0 <= wall_s - y.last_wall_s <= MAX_PAIR_AGE_S:
                continue
            gap = wall_s - y.last_wall_s
            rate = y.rate()
            ran_ms = 0.0 if gap <= BURST_GAP_S else (1.0 if rate is None else rate) * gap * 1000.0
            d = vehicle_ms - y.last_ms - ran_ms
            key = (x.sysid, y.sysid)
            self._pairs.setdefault(key, deque(maxlen=PAIR_WINDOW)).append((d, gap))
            self._appended[key] = self._appended.get(key, 0) + 1
        x.last_ms = vehicle_ms
        x.last_wall_s = wall_s
        x.trace.append((wall_s, vehicle_ms))
        events.extend(self._solve(wall_s))
        return events

    def observe_system_time(
        self, sysid: int, time_unix_usec: int, time_boot_ms: int, wall_s: float
    ) -> list[ClockEvent]:
        """A SYSTEM_TIME of ``sysid``; used only when its Unix time is plausible (GPS time known)."""
        x = self._clocks.get(sysid)
        if x is None:
            return []
        if (
            not isinstance(time_unix_usec, int)
            or not isinstance(time_boot_ms, int)
            or not _UNIX_MIN_US <= time_unix_usec <= _UNIX_MAX_US
            or not 0 <= time_boot_ms < _UINT32
        ):
            self.ignored += 1
            return []
        events: list[ClockEvent] = []
        if x.last_ms is not None and x.last_ms - time_boot_ms > self.reboot_jump_ms:
            return []  # from before a reboot that telemetry will report, or garbage: not trusted
        epoch = time_unix_usec / 1000.0 - time_boot_ms
        if x.epoch_median is not None and abs(epoch - x.epoch_median) > self.reboot_jump_ms:
            x.epochs.clear()  # a new GPS fix or a reboot: start the window again
        x.epochs.append(epoch)
        x.epoch_median = statistics.median(x.epochs)  # here, at 1 Hz, not per telemetry message
        events.extend(self._solve(wall_s))
        return events

    def _continues(
        self, x: _Clock, last_ms: int, last_wall_s: float, vehicle_ms: int, wall_s: float, known: bool = True
    ) -> bool:
        """Whether ``vehicle_ms`` at ``wall_s`` can follow ``last_ms`` at ``last_wall_s`` on x's clock:
        not back (beyond reordering) and not further ahead than the clock can have run (twice its
        measured rate, plus a reboot jump; any step ahead while its rate is not known)."""
        step = vehicle_ms - last_ms
        if step < -self.reboot_jump_ms:
            return False
        rate = x.rate() if known else None
        if rate is None:
            return True
        return step <= self.reboot_jump_ms + 2.0 * rate * max(0.0, wall_s - last_wall_s) * 1000.0

    # -- estimation --------------------------------------------------------------------------------
    def _reboot(self, x: _Clock, vehicle_ms: int) -> ClockEvent:
        before = x.last_ms
        x.reboots += 1
        x.last_ms = None
        x.last_wall_s = float("-inf")
        x.trace.clear()
        x.epochs.clear()
        x.epoch_median = None
        old = x.offset_ms
        x.offset_ms = None
        x.source = ""
        for key in [k for k in self._pairs if x.sysid in k]:
            del self._pairs[key]
            self._summary.pop(key, None)
            self._appended.pop(key, None)
        for pair in [p for p in self._direction if x.sysid in p]:
            del self._direction[pair]
        return ClockEvent(
            "warning",
            "aircraft clock went back (reboot): offset re-estimated",
            {"sysid": x.sysid, "from_ms": before, "to_ms": vehicle_ms, "old_offset_ms": old},
        )

    def _relative_ms(self, x: _Clock, y: _Clock) -> tuple[float, str] | None:
        """Estimate of c_x - c_y [ms] and its source, or None."""
        if (
            x.epoch_median is not None
            and y.epoch_median is not None
            and len(x.epochs) >= MIN_GPS_SAMPLES
            and len(y.epochs) >= MIN_GPS_SAMPLES
        ):
            return y.epoch_median - x.epoch_median, "gps"
        # (median gap, estimate of c_x - c_y, x after y, samples)
        found: list[tuple[float, float, bool, int]] = []
        for key, sign in (((x.sysid, y.sysid), 1.0), ((y.sysid, x.sysid), -1.0)):
            summary = self._summarise(key)
            if summary is None:
                continue
            found.append((summary[0], sign * summary[1], sign > 0, len(self._pairs[key])))
        if not found:
            return None
        pair = (min(x.sysid, y.sysid), max(x.sysid, y.sysid))
        if len(found) == 1:
            # the first pairs of all: x's first telemetry came right after y's (nothing of an
            # earlier instant to pair with yet), the first evidence of which comes later in a burst
            self._direction.setdefault(pair, x.sysid if found[0][2] else y.sysid)
            return found[0][1], "telemetry"
        if abs(found[0][1] - found[1][1]) <= AGREE_MS:
            return min(found)[1], "telemetry"
        # The two directions disagree (by about one telemetry period when the aircraft sample at the
        # same instants): the one whose partner came in the same burst (median gap within
        # BURST_GAP_S) while the other's came in an earlier one (beyond twice that) is right, once
        # both have MIN_GAP_SAMPLES (a median of two or three gaps is one delayed read). When
        # the gaps cannot tell them apart (arrivals drained in batches, as from an emulator in the
        # daemon's own event loop: wall time then says nothing about sending time), the choice
        # made so far is kept: the order of the very first pairs (x's first telemetry right after
        # y's, before any earlier instant existed to pair with), else a reading equal to the
        # partner's (one shared clock, the usual reason for coincident samples).
        a, b = sorted(found)
        if min(a[3], b[3]) >= MIN_GAP_SAMPLES and a[0] <= BURST_GAP_S < 0.5 * b[0]:
            self._direction[pair] = (x.sysid if a[2] else y.sysid)
            return a[1], "telemetry"
        if pair not in self._direction:
            zero = [f for f in found if abs(f[1]) <= AGREE_MS]
            choice = zero[0] if zero else a
            self._direction[pair] = x.sysid if choice[2] else y.sysid
        later = self._direction[pair]
        return next(f[1] for f in found if f[2] == (later == x.sysid)), "telemetry"

    def _summarise(self, key: tuple[int, int]) -> tuple[float, float] | None:
        """(median gap [s], estimate [ms]) of one direction's samples; recomputed on every new sample
        while the window is short, then every :data:`SUMMARY_EVERY` samples (the medians of a full
        window move slowly, and this runs for every telemetry message)."""
        samples = self._pairs.get(key)
        if samples is None or len(samples) < MIN_PAIR_SAMPLES:
            return None
        appended = self._appended.get(key, 0)
        cached = self._summary.get(key)
        full = len(samples) >= 2 * SUMMARY_EVERY
        if cached is not None and (appended == cached[0] or (full and appended - cached[0] < SUMMARY_EVERY)):
            return cached[1], cached[2]
        gap = _median([g for _, g in samples])
        # the latest while there are too few for a median to mean anything (one stray sample after a
        # reboot must not be averaged with the first good one)
        d = samples[-1][0] if len(samples) < 3 else _median([d for d, _ in samples])
        self._summary[key] = (appended, gap, d)
        return gap, d

    def _solve(self, wall_s: float) -> list[ClockEvent]:
        events: list[ClockEvent] = []
        clocks = self._clocks
        if self.anchor is None or not any(c.offset_ms is not None for c in clocks.values()):
            anchor = self._choose_anchor(wall_s)
            if anchor is None:
                return events
            a = clocks[anchor]
            if a.offset_ms is None:
                self.anchor = anchor
                a.offset_ms, a.source = 0, "anchor"
                events.append(
                    ClockEvent("info", "reference timeline: this aircraft's clock", {"sysid": anchor})
                )
        for x in clocks.values():
            if x.sysid == self.anchor and x.source == "anchor":
                continue
            if x.last_ms is None and not x.epochs:
                continue
            for y in self._parents(x):
                assert y.offset_ms is not None
                rel = self._relative_ms(x, y)
                if rel is None:
                    continue
                estimate = y.offset_ms + rel[0]
                old = x.offset_ms
                if old is None or abs(estimate - old) > HYSTERESIS_MS:
                    x.offset_ms = round(estimate)
                    if old is None or abs(x.offset_ms - old) > 50:
                        what = "aircraft clock offset " + ("estimated" if old is None else "moved")
                        events.append(
                            ClockEvent(
                                "info",
                                what,
                                {
                                    "sysid": x.sysid,
                                    "offset_ms": x.offset_ms,
                                    "previous_ms": old,
                                    "source": rel[1],
                                    "against": y.sysid,
                                },
                            )
                        )
                x.source = rel[1]
                break
        return events

    def _choose_anchor(self, wall_s: float) -> int | None:
        heard = [c for c in self._clocks.values() if c.last_ms is not None]
        if not heard:
            return None
        preferred = self._clocks[self.sysids[0]]
        if preferred.last_ms is not None:
            return preferred.sysid
        if self.anchor is not None or (
            self._first_heard_s is not None and wall_s - self._first_heard_s >= self.anchor_wait_s
        ):
            return min(heard, key=lambda c: c.trace[0][0] if c.trace else wall_s).sysid
        return None

    def _parents(self, x: _Clock) -> list[_Clock]:
        """Aircraft with an offset to estimate x against: the anchor first, then by sysid."""
        out = [c for c in self._clocks.values() if c is not x and c.offset_ms is not None]
        out.sort(key=lambda c: (c.source != "anchor", c.sysid))
        return out
