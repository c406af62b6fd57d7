"""Holding the telemetry rates the daemon asked for: a pure monitor of each aircraft's received rates.

The daemon asks every aircraft for its streams with SET_MESSAGE_INTERVAL (:data:`gcs.link.
STREAMED_MESSAGE_IDS` at ``link.telemetry_rate_hz``) once, when the aircraft connects. Another party
on the same autopilot can change them afterwards: MAVProxy sends REQUEST_DATA_STREAM (all streams at
4 Hz) every 15 s, QGroundControl, a second GCS or a companion computer do the same. The last request
wins, so the daemon silently flies on 4 Hz attitude. :class:`TelemetryRateMonitor` notices it and says
when to re-assert the intervals; the daemon sends the commands and logs the verdicts as events.

Rates are judged on the aircraft's own clock (``time_boot_ms`` of its latest telemetry), never on
the wall: the same judgement holds in real time, in lockstep faster than real time, and across a
world held at a tick (its clock stands still, so does the window). A stream is judged on the messages
received in the last ``window_samples / requested_hz`` seconds of aircraft time (2 s at 10 Hz), only
on a window that is entirely

- after the aircraft's latest (re)assertion plus ``settle_s`` (the command's round trip; in lockstep
  the emulator applies input at the next tick), and
- inside one continuous stretch of telemetry (no gap above ``max_gap_s``: an outage is the link
  monitor's business, not a rate change; a clock jumping back, a reboot, starts a new stretch).

A stream is *low* when the median interval between its messages in the window (the lower middle
one) is longer than the requested period over ``low_fraction`` (0.9: 111 ms at 10 Hz), or when fewer
than ``min_count_fraction`` of the expected messages arrived (a stream switched off). The median
tells another party's lower rate (regular longer intervals: 250 ms at 4 Hz, 125 ms at 8 Hz) from
packet loss, which leaves most intervals at the period (a lost message makes one interval of two
periods): a radio losing 10 % of its packets draws no verdict, where a plain count (19-21 of 20
whatever the phase) would have to choose between missing 8 Hz and re-asserting at every few lost
packets. A lowered stream is found once most of the window is at the new rate (1.4 s after a drop to
4 Hz), plus a judging period.

A low stream starts a *low episode*: a ``reassert`` verdict (the daemon resends its
SET_MESSAGE_INTERVAL), judged again one full window later (so re-assertions are rate limited by
construction), at most ``max_reasserts`` times; then one ``gave_up`` verdict (the autopilot refuses
or cannot stream that fast, the other party insists, or the link loses most packets: resending does
not help) and silence until the rate recovers. A judgement that finds it no longer low ends the
episode with a ``restored`` verdict. The daemon re-asserts every stream of the aircraft on any
``reassert``: another party's request (REQUEST_DATA_STREAM) changes them together, and a stream can
be off its rate without looking low on its own (the emulator adds a GLOBAL_POSITION_INT at each
camera detection).

Rates above the requested one are not a concern here (only bandwidth).
"""

from __future__ import annotations

import collections
import enum
import itertools
import math
import statistics
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from gcs.errors import ConfigError
from mavlink_io import dialect

__all__ = ["RatePolicy", "RateVerdict", "TelemetryRateMonitor", "Verdict"]


@dataclass(frozen=True, slots=True)
class RatePolicy:
    """How received rates are judged.

    Attributes:
        window_samples: messages a stream at its requested rate delivers in one judging window; the
            window is ``window_samples / requested_hz`` seconds of aircraft time.
        low_fraction: a stream whose median interval is longer than the requested period over this
            fraction is low.
        min_count_fraction: a stream that delivered fewer than this fraction of the expected
            messages in the window is low (a stream switched off, or a link losing most packets).
        settle_s: after a (re)assertion, aircraft time before a window may start [s].
        max_gap_s: a gap in the aircraft's telemetry longer than this starts a new stretch [s].
        max_reasserts: re-assertions per low episode before giving up.
    """

    window_samples: int = 20
    low_fraction: float = 0.9
    min_count_fraction: float = 0.5
    settle_s: float = 1.0
    max_gap_s: float = 3.0
    max_reasserts: int = 3

    def __post_init__(self) -> None:
        if self.window_samples < 4:
            raise ConfigError("rate policy: window_samples must be >= 4")
        if not 0.0 < self.low_fraction < 1.0:
            raise ConfigError("rate policy: low_fraction must be in (0, 1)")
        if not 0.0 < self.min_count_fraction < 1.0:
            raise ConfigError("rate policy: min_count_fraction must be in (0, 1)")
        if self.settle_s < 0.0 or self.max_gap_s <= 0.0:
            raise ConfigError("rate policy: settle_s must be >= 0 and max_gap_s > 0")
        if self.max_reasserts < 0:
            raise ConfigError("rate policy: max_reasserts must be >= 0")


class Verdict(enum.Enum):
    REASSERT = "reassert"
    GAVE_UP = "gave_up"
    RESTORED = "restored"


@dataclass(frozen=True, slots=True)
class RateVerdict:
    """A judgement that needs an action or an event.

    Attributes:
        sysid: the aircraft.
        msg_id: the stream's message id; ``message`` its name.
        verdict: what happened (see the module docstring).
        received_hz: the rate received over the judged window [Hz] (aircraft time).
        requested_hz: the rate the daemon asked for [Hz].
        attempt: for REASSERT, which re-assertion of the episode this is (1-based); for GAVE_UP and
            RESTORED, how many the episode had.
        window_s: the judged window [s of aircraft time].
        stream_hz: the rate the stream comes at, from the median interval in the window [Hz] (0: fewer
            than three messages); unlike ``received_hz`` it does not count lost packets.
    """

    sysid: int
    msg_id: int
    message: str
    verdict: Verdict
    received_hz: float
    requested_hz: float
    attempt: int
    window_s: float
    stream_hz: float = math.nan

    def describe(self) -> tuple[str, str, dict[str, Any]]:
        """(level, what, details) of the event that reports this verdict."""
        details: dict[str, Any] = {
            "sysid": self.sysid,
            "message": self.message,
            "received_hz": round(self.received_hz, 2),
            "stream_hz": round(self.stream_hz, 2),
            "requested_hz": self.requested_hz,
            "attempt": self.attempt,
            "window_s": self.window_s,
        }
        if self.verdict is Verdict.REASSERT:
            what = "telemetry rate below the requested one: SET_MESSAGE_INTERVAL re-asserted"
            return "warning", what, details
        if self.verdict is Verdict.GAVE_UP:
            return (
                "warning",
                "telemetry rate still low after re-asserting (the autopilot refuses or cannot stream "
                "this fast, another party insists, or the link loses most packets): not re-asserting "
                "until it recovers",
                details,
            )
        return "info", "telemetry rate restored", details


@dataclass(slots=True)
class _Stream:
    received_ms: collections.deque[int] = field(default_factory=collections.deque)
    asserted_ms: int | None = None
    attempts: int = 0
    low: bool = False
    gave_up: bool = False
    #: over the run: re-assertions sent and low episodes begun.
    reasserts: int = 0
    episodes: int = 0


@dataclass(slots=True)
class _Aircraft:
    streams: dict[int, _Stream]
    stretch_start_ms: int | None = None
    last_ms: int | None = None
    #: assertion announced before any telemetry time was known: it takes the first one.
    assert_pending: bool = False
    next_judge_ms: int = 0


#: judgements are at most this often per aircraft (aircraft time) [ms]: counting costs a window.
_JUDGE_PERIOD_MS = 250


def _message_name(msg_id: int) -> str:
    entry = dialect.mavlink_map.get(msg_id)
    return str(entry.msgname) if entry is not None else str(msg_id)


class TelemetryRateMonitor:
    """Received rates of the requested streams, per aircraft, judged on the aircraft's clock.

    Args:
        sysids: the aircraft watched.
        requested_hz: message id -> the rate requested for it [Hz].
        policy: judging rules.

    Feed :meth:`observe` with every message from an aircraft's autopilot and its latest telemetry
    time (unwatched messages only advance the clock), tell :meth:`asserted` when the daemon has
    (re)requested the streams, and act on what :meth:`judge` returns. Nothing is judged before the
    first assertion.
    """

    def __init__(
        self, sysids: Iterable[int], requested_hz: Mapping[int, float], policy: RatePolicy | None = None
    ) -> None:
        if any(not (math.isfinite(r) and r > 0.0) for r in requested_hz.values()):
            raise ConfigError("requested telemetry rates must be > 0")
        self.policy = policy or RatePolicy()
        self.requested_hz = dict(requested_hz)
        self._window_ms = {
            m: round(1000.0 * self.policy.window_samples / r) for m, r in self.requested_hz.items()
        }
        self._aircraft = {s: _Aircraft({m: _Stream() for m in self.requested_hz}) for s in sysids}

    @property
    def message_ids(self) -> frozenset[int]:
        return frozenset(self.requested_hz)

    def window_s(self, msg_id: int) -> float:
        """The judging window of a stream [s of aircraft time]."""
        return self._window_ms[msg_id] * 1e-3

    def received_hz(self, sysid: int, msg_id: int) -> float | None:
        """The rate over the latest window ending at the aircraft's latest time (None: no time yet)."""
        a = self._aircraft[sysid]
        if a.last_ms is None:
            return None
        return self._count(a.streams[msg_id], a.last_ms, self._window_ms[msg_id]) / self.window_s(msg_id)

    def stats(self) -> dict[int, dict[str, dict[str, Any]]]:
        """Per aircraft and stream: the latest received rate [Hz], re-assertions and low episodes."""
        return {
            s: {
                _message_name(m): {
                    "received_hz": self.received_hz(s, m),
                    "requested_hz": self.requested_hz[m],
                    "reasserts": st.reasserts,
                    "low_episodes": st.episodes,
                }
                for m, st in a.streams.items()
            }
            for s, a in self._aircraft.items()
        }

    # -- input -----------------------------------------------------------------------------------
    def asserted(self, sysid: int, now_ms: int | None, msg_ids: Iterable[int] | None = None) -> None:
        """The daemon (re)requested these streams (all when None) at aircraft time ``now_ms`` (None:
        not known yet, the next observed time is used)."""
        a = self._aircraft[sysid]
        if now_ms is None:
            now_ms = a.last_ms
        if now_ms is None:
            a.assert_pending = True
            return
        for m in self.requested_hz if msg_ids is None else msg_ids:
            a.streams[m].asserted_ms = now_ms

    def observe(self, sysid: int, msg_id: int | None, now_ms: int) -> None:
        """A message was received from ``sysid``'s autopilot when its latest telemetry time was
        ``now_ms``; ``msg_id`` None (or unwatched) only advances the aircraft's clock."""
        a = self._aircraft.get(sysid)
        if a is None:
            return
        gap_ms = 1000.0 * self.policy.max_gap_s
        if a.last_ms is None or abs(now_ms - a.last_ms) > gap_ms:
            self._new_stretch(a, now_ms)
        elif now_ms < a.last_ms:
            now_ms = a.last_ms  # a reordered packet: the clock does not go back
        a.last_ms = now_ms
        if a.assert_pending:
            a.assert_pending = False
            for stream in a.streams.values():
                stream.asserted_ms = now_ms
        st = a.streams.get(msg_id) if msg_id is not None else None
        if st is not None and msg_id is not None:
            st.received_ms.append(now_ms)
            self._trim(st, now_ms, self._window_ms[msg_id])

    def _new_stretch(self, a: _Aircraft, now_ms: int) -> None:
        """Telemetry resumed after a gap, or the clock jumped back (a reboot): windows restart."""
        backwards = a.last_ms is not None and now_ms < a.last_ms
        a.stretch_start_ms = now_ms
        a.next_judge_ms = now_ms
        for st in a.streams.values():
            st.received_ms.clear()
            if backwards and st.asserted_ms is not None:
                st.asserted_ms = now_ms  # the old time stamp is on a clock that no longer runs

    @staticmethod
    def _trim(st: _Stream, now_ms: int, window_ms: int) -> None:
        q = st.received_ms
        while q and q[0] <= now_ms - 2 * window_ms:  # keep two windows: judging may lag the clock
            q.popleft()

    @staticmethod
    def _count(st: _Stream, end_ms: int, window_ms: int) -> int:
        return sum(1 for t in st.received_ms if end_ms - window_ms < t <= end_ms)

    # -- judgement -------------------------------------------------------------------------------
    def judge(self, sysid: int) -> list[RateVerdict]:
        """Judge every stream of ``sysid`` whose window is complete at its latest time; a REASSERT
        verdict counts as a re-assertion at that time (the daemon is expected to send it)."""
        a = self._aircraft.get(sysid)
        if a is None or a.last_ms is None or a.stretch_start_ms is None:
            return []
        now = a.last_ms
        if now < a.next_judge_ms:
            return []
        a.next_judge_ms = now + _JUDGE_PERIOD_MS
        settle_ms = round(1000.0 * self.policy.settle_s)
        out: list[RateVerdict] = []
        for m, st in a.streams.items():
            if st.asserted_ms is None:
                continue
            window_ms = self._window_ms[m]
            start = max(st.asserted_ms + settle_ms, a.stretch_start_ms)
            if now - start < window_ms:
                continue
            in_window = sorted({t for t in st.received_ms if now - window_ms < t <= now})
            received = len(in_window) / (window_ms * 1e-3)
            requested = self.requested_hz[m]
            period_ms = 1000.0 / requested
            median_ms = (
                statistics.median_low(y - x for x, y in itertools.pairwise(in_window))
                if len(in_window) >= 3
                else math.inf
            )
            low = (
                median_ms > period_ms / self.policy.low_fraction
                or len(in_window) < self.policy.min_count_fraction * self.policy.window_samples
            )
            attempts = st.attempts
            verdict = self._verdict(st, low, self.policy.max_reasserts)
            if verdict is None:
                continue
            if verdict is Verdict.REASSERT:
                st.asserted_ms = now
                attempts = st.attempts
            out.append(
                RateVerdict(
                    sysid, m, _message_name(m), verdict, received, requested, attempts, window_ms * 1e-3,
                    1000.0 / median_ms,
                )
            )
        return out

    @staticmethod
    def _verdict(st: _Stream, low: bool, max_reasserts: int) -> Verdict | None:
        if not low:
            if not st.low:
                st.attempts = 0
                return None
            st.low, st.gave_up, st.attempts = False, False, 0
            return Verdict.RESTORED
        if not st.low:
            st.episodes += 1
        st.low = True
        if st.gave_up:
            return None
        if st.attempts >= max_reasserts:
            st.gave_up = True
            return Verdict.GAVE_UP
        st.attempts += 1
        st.reasserts += 1
        return Verdict.REASSERT
