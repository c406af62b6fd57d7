"""The telemetry rate monitor (gcs.telemetry_rates): pure, on the aircraft's clock.

An "autopilot" here is a list of stream intervals that a test lowers (as MAVProxy's REQUEST_DATA_STREAM
does) and that the monitor's REASSERT verdicts restore, as SET_MESSAGE_INTERVAL would."""

from __future__ import annotations

import itertools
import random
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.errors import ConfigError
from gcs.telemetry_rates import RatePolicy, RateVerdict, TelemetryRateMonitor, Verdict
from mavlink_io import dialect

ATT = dialect.MAVLINK_MSG_ID_ATTITUDE
GPI = dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
REQUESTED = {ATT: 10.0, GPI: 10.0}


@dataclass
class Autopilot:
    """Streams on a 1 ms clock; ``interval_ms[msg] = None`` disables one; ``obey`` applies REASSERTs."""

    monitor: TelemetryRateMonitor
    sysid: int = 1
    interval_ms: dict[int, int | None] = field(default_factory=lambda: {ATT: 100, GPI: 100})
    phase_ms: dict[int, int] = field(default_factory=lambda: {ATT: 0, GPI: 0})
    obey: bool = True
    #: when a REASSERT comes, the autopilot applies it this much later (the command's round trip)
    delay_ms: int = 50
    t_ms: int = 0
    verdicts: list[tuple[int, RateVerdict]] = field(default_factory=list)
    _pending: list[tuple[int, int]] = field(default_factory=list)

    def _next_ms(self, msg_id: int) -> int | None:
        iv = self.interval_ms[msg_id]
        if iv is None:
            return None
        k = (self.t_ms - self.phase_ms[msg_id]) // iv + 1
        return self.phase_ms[msg_id] + k * iv

    def run_until(self, end_ms: int, drop: frozenset[int] = frozenset()) -> None:
        """Emit every message due in (t_ms, end_ms], judging after each as the daemon does."""
        while True:
            due = [t for t in (self._next_ms(m) for m in self.interval_ms) if t is not None]
            due += [at for at, _ in self._pending]
            if not due or min(due) > end_ms:
                self.t_ms = end_ms
                return
            self.t_ms = min(due)
            for at, msg_id in list(self._pending):
                if at <= self.t_ms:
                    self.interval_ms[msg_id] = round(1000.0 / REQUESTED[msg_id])
                    self.phase_ms[msg_id] = at
                    self._pending.remove((at, msg_id))
            for msg_id, iv in self.interval_ms.items():
                if iv is None or (self.t_ms - self.phase_ms[msg_id]) % iv != 0 or self.t_ms in drop:
                    continue
                self.monitor.observe(self.sysid, msg_id, self.t_ms)
                for v in self.monitor.judge(self.sysid):
                    self.verdicts.append((self.t_ms, v))
                    if v.verdict is Verdict.REASSERT and self.obey:
                        self._pending.append((self.t_ms + self.delay_ms, v.msg_id))

    def kinds(self, msg_id: int | None = None) -> list[Verdict]:
        return [v.verdict for _, v in self.verdicts if msg_id is None or v.msg_id == msg_id]


def monitor(**policy: float) -> TelemetryRateMonitor:
    return TelemetryRateMonitor([1, 2], REQUESTED, RatePolicy(**policy))  # type: ignore[arg-type]


def test_the_window_is_twenty_samples_of_the_requested_rate() -> None:
    m = TelemetryRateMonitor([1], {ATT: 10.0, GPI: 4.0})
    assert m.window_s(ATT) == pytest.approx(2.0)
    assert m.window_s(GPI) == pytest.approx(5.0)
    assert m.message_ids == {ATT, GPI}


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 99), st.integers(0, 99), st.integers(0, 5000))
def test_streams_at_the_requested_rate_draw_no_verdict_whatever_the_phase(
    phase_att: int, phase_gpi: int, asserted_ms: int
) -> None:
    m = monitor()
    ap = Autopilot(m, phase_ms={ATT: phase_att, GPI: phase_gpi})
    ap.run_until(asserted_ms)
    m.asserted(1, ap.t_ms)
    ap.run_until(asserted_ms + 30_000)
    assert ap.verdicts == []
    assert m.received_hz(1, ATT) == pytest.approx(10.0, abs=0.5)


def test_nothing_is_judged_before_the_streams_are_asserted() -> None:
    m = monitor()
    ap = Autopilot(m, interval_ms={ATT: 250, GPI: 250})
    ap.run_until(20_000)
    assert ap.verdicts == []
    assert m.received_hz(1, ATT) == pytest.approx(4.0)


@pytest.mark.parametrize("lowered_ms", [250, 125, None])
def test_a_lowered_stream_is_reasserted_then_restored(lowered_ms: int | None) -> None:
    """MAVProxy's 4 Hz, the 8 Hz seen behind it, and a stream switched off while the other runs."""
    m = monitor()
    ap = Autopilot(m)
    m.asserted(1, None)  # before any telemetry: takes the first time observed
    ap.run_until(10_000)
    ap.interval_ms[ATT] = lowered_ms
    ap.run_until(30_000)
    assert ap.kinds(GPI) == []
    assert ap.kinds(ATT) == [Verdict.REASSERT, Verdict.RESTORED]
    (t_low, low), (t_back, back) = ap.verdicts
    # found within one window of the change (the window still holds some 10 Hz samples before that)
    assert 10_000 < t_low <= 10_000 + 2_000 + 250
    # the median interval of the window (half of it after the change), or too few messages (off)
    assert low.stream_hz < 9.0 if lowered_ms else low.received_hz < 5.0
    assert low.attempt == 1
    assert low.requested_hz == 10.0
    assert low.message == "ATTITUDE"
    # judged again on a window entirely after the re-assertion and its settling time
    assert t_back - t_low >= 1_000 + 2_000
    assert t_back - t_low <= 1_000 + 2_000 + 250 + 100
    assert back.received_hz >= 9.0
    assert back.stream_hz == pytest.approx(10.0)
    assert back.attempt == 1
    stats = m.stats()[1]["ATTITUDE"]
    assert stats["reasserts"] == 1
    assert stats["low_episodes"] == 1


def test_a_rate_that_stays_low_is_reasserted_a_bounded_number_of_times_then_given_up() -> None:
    m = monitor(max_reasserts=3)
    ap = Autopilot(m, obey=False)
    m.asserted(1, 0)
    ap.run_until(5_000)
    ap.interval_ms[ATT] = 250
    ap.run_until(60_000)
    assert ap.kinds(ATT) == [Verdict.REASSERT] * 3 + [Verdict.GAVE_UP]
    times = [t for t, _ in ap.verdicts]
    assert all(b - a >= 3_000 for a, b in itertools.pairwise(times))  # one window + settle apart
    assert [v.attempt for _, v in ap.verdicts] == [1, 2, 3, 3]
    # the rate recovers (another party put it back): restored, and a later drop has a fresh budget
    ap.interval_ms[ATT] = 100
    ap.run_until(65_000)
    assert ap.kinds(ATT)[-1] is Verdict.RESTORED
    ap.interval_ms[ATT] = 250
    ap.obey = True
    ap.run_until(80_000)
    assert ap.kinds(ATT)[-2:] == [Verdict.REASSERT, Verdict.RESTORED]
    assert ap.verdicts[-2][1].attempt == 1
    assert m.stats()[1]["ATTITUDE"]["low_episodes"] == 2


def test_a_telemetry_outage_is_not_a_rate_change() -> None:
    """5 s without telemetry (the link monitor's business): the windows restart after it."""
    m = monitor()
    ap = Autopilot(m)
    m.asserted(1, 0)
    ap.run_until(10_000)
    ap.run_until(15_000, drop=frozenset(range(10_001, 15_001)))
    ap.run_until(30_000)
    assert ap.verdicts == []


def test_a_short_loss_burst_below_the_threshold_draws_no_verdict() -> None:
    m = monitor()
    ap = Autopilot(m, phase_ms={ATT: 0, GPI: 50})
    m.asserted(1, 0)
    ap.run_until(20_000, drop=frozenset({12_000}))  # one ATTITUDE lost: 19 of 20
    assert ap.verdicts == []


@pytest.mark.parametrize("loss", [0.05, 0.1])
def test_a_lossy_link_draws_no_verdict_and_a_lowered_rate_behind_it_is_still_found(loss: float) -> None:
    """Random loss leaves most intervals at the period (the median holds); 8 Hz behind it does not."""
    rng = random.Random(7)
    lost = frozenset(t for t in range(0, 200_001, 50) if rng.random() < loss)
    m = monitor()
    ap = Autopilot(m, phase_ms={ATT: 0, GPI: 50})
    m.asserted(1, 0)
    ap.run_until(120_000, drop=lost)
    assert ap.verdicts == []
    ap.interval_ms[ATT] = 125
    ap.run_until(140_000, drop=lost)
    assert ap.kinds(ATT)[:2] == [Verdict.REASSERT, Verdict.RESTORED]
    assert ap.kinds(GPI) == []


def test_a_reboot_restarts_the_windows_and_the_clock() -> None:
    m = monitor()
    ap = Autopilot(m)
    m.asserted(1, 0)
    ap.run_until(20_000)
    ap.t_ms = 0  # rebooted: its boot clock starts again, at 4 Hz until asserted again
    ap.interval_ms = {ATT: 250, GPI: 250}
    ap.run_until(1_500)
    assert ap.verdicts == []  # the old window does not carry over
    ap.run_until(10_000)
    assert ap.kinds() == [Verdict.REASSERT, Verdict.REASSERT, Verdict.RESTORED, Verdict.RESTORED]


def test_reordered_packets_do_not_move_the_clock_back() -> None:
    m = monitor()
    m.asserted(1, 0)
    for t in range(0, 5_000, 100):
        m.observe(1, ATT, t)
        m.observe(1, GPI, t)
        m.observe(1, ATT, t - 40)  # a late duplicate
    assert m.received_hz(1, ATT) == pytest.approx(20.0, abs=0.5)
    assert m.judge(1) == []


def test_aircraft_are_judged_separately_and_unknown_ones_ignored() -> None:
    m = monitor()
    one, two = Autopilot(m, sysid=1), Autopilot(m, sysid=2, interval_ms={ATT: 100, GPI: 250})
    m.asserted(1, 0)
    m.asserted(2, 0)
    one.run_until(10_000)
    two.run_until(10_000)
    m.observe(99, ATT, 5)
    assert one.verdicts == []
    assert two.kinds() == [Verdict.REASSERT, Verdict.RESTORED]
    assert two.verdicts[0][1].sysid == 2
    assert two.verdicts[0][1].msg_id == GPI


def test_verdicts_describe_their_events() -> None:
    v = RateVerdict(1, ATT, "ATTITUDE", Verdict.REASSERT, 4.0, 10.0, 1, 2.0, 4.0)
    level, what, details = v.describe()
    assert level == "warning"
    assert "re-asserted" in what
    assert details == {"sysid": 1, "message": "ATTITUDE", "received_hz": 4.0, "requested_hz": 10.0,
                       "attempt": 1, "window_s": 2.0, "stream_hz": 4.0}
    assert RateVerdict(1, ATT, "ATTITUDE", Verdict.RESTORED, 10.0, 10.0, 1, 2.0).describe()[0] == "info"
    assert "giving up" not in RateVerdict(1, ATT, "ATTITUDE", Verdict.GAVE_UP, 4, 10, 3, 2.0).describe()[1]


@pytest.mark.parametrize(
    "policy",
    [{"window_samples": 3}, {"low_fraction": 1.0}, {"low_fraction": 0.0}, {"min_count_fraction": 0.0},
     {"settle_s": -1.0},
     {"max_gap_s": 0.0}, {"max_reasserts": -1}],
)
def test_bad_policies_are_refused(policy: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        RatePolicy(**policy)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        TelemetryRateMonitor([1], {ATT: 0.0})
