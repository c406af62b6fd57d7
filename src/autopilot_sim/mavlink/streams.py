"""Telemetry stream scheduling on the world clock (integer microseconds).

Each stream has an interval; due instants are kept phase-aligned to multiples of the interval since
boot (a 10 Hz stream fires at 0, 100, 200 ms ...), so streams of commensurate rates fire at the same
instants as the control ticks and as each other. A stream that was late by several intervals fires
once and skips the missed instants (no bursts).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["StreamScheduler"]

_NEVER = 2**62


@dataclass(slots=True)
class _Stream:
    interval_us: int | None
    next_due_us: int


class StreamScheduler:
    """Per-message-id intervals with defaults; ``None`` interval = disabled."""

    def __init__(self, defaults_us: dict[int, int | None], now_us: int = 0) -> None:
        self._defaults = dict(defaults_us)
        self._streams: dict[int, _Stream] = {}
        #: Earliest instant any stream is due [us] (a large number when all are disabled).
        self.next_due_us = _NEVER
        for msg_id, interval in defaults_us.items():
            self.set_interval(msg_id, interval, now_us)

    @property
    def message_ids(self) -> frozenset[int]:
        """Ids this scheduler can stream."""
        return frozenset(self._defaults)

    def default_interval(self, msg_id: int) -> int | None:
        return self._defaults[msg_id]

    def interval(self, msg_id: int) -> int | None:
        """Current interval [us] of ``msg_id`` (None = disabled); KeyError if not streamable."""
        return self._streams[msg_id].interval_us

    def set_interval(self, msg_id: int, interval_us: int | None, now_us: int) -> None:
        """Set ``msg_id``'s interval [us] (None disables); the next instant is phase aligned."""
        if interval_us is not None and interval_us <= 0:
            raise ValueError("interval must be positive or None")
        if interval_us is None:
            self._streams[msg_id] = _Stream(None, 0)
            self._update_next()
            return
        # First instant: the next multiple of the interval strictly after now (at boot: 0 itself).
        next_due = (
            0 if now_us == 0 and msg_id not in self._streams else (now_us // interval_us + 1) * interval_us
        )
        self._streams[msg_id] = _Stream(interval_us, next_due)
        self._update_next()

    def _update_next(self) -> None:
        self.next_due_us = min(
            (s.next_due_us for s in self._streams.values() if s.interval_us is not None), default=_NEVER
        )

    def due(self, now_us: int) -> list[int]:
        """Ids due at ``now_us`` (in insertion order); advances their next instants."""
        out: list[int] = []
        if now_us < self.next_due_us:
            return out
        for msg_id, s in self._streams.items():
            iv = s.interval_us
            if iv is not None and now_us >= s.next_due_us:
                out.append(msg_id)
                s.next_due_us = (now_us // iv + 1) * iv
        self._update_next()
        return out
