"""Who may speak for an aircraft, and when the daemon may command it again (pure; no I/O, no clock:
wall times are passed in). The policy is documented in docs/SAFETY.md.

Route authority (:class:`RouteTable`): packets teach, per ``(sysid, compid)``, the source
``(endpoint, address)`` that speaks for that component; commands go to the autopilot component's
(compid 1) source only, so a camera or companion computer sending from its own address with the
aircraft's sysid and another compid (100) is normal, and so is a router putting many systems behind
one address. A route never moves on one packet:

- a validly signed (hence fresh: replays are refused by the codec) packet from another source takes an
  unsigned route at once, and a signed route once the route's source has been silent (no datagram at
  all, so a relay racing genuine packets cannot silence it) for ``hold_s``; meanwhile its messages are
  authentic and are used, but the route stays;
- an unsigned packet from another source is never used against a signed route; against an unsigned
  one, while the route's source is alive it is a *conflict* (an event naming both sources, the packet
  dropped, the aircraft not commanded) lasting until the other source has been silent for ``hold_s``;
  once the route's source has been silent for ``hold_s``, :data:`CONFIRM_PACKETS` packets from one new
  source move the route;
- a pinned ``(sysid[, compid])`` accepts packets from its pinned address only.

Mode authority (:func:`authority_on_heartbeat`, :func:`authority_on_new_boot`): commanding stops as soon
as a HEARTBEAT (one that passed the signing and route checks) leaves the control mode; it comes back by
an operator ``engage``, and, when configured, by the aircraft being put back in the control mode by
someone else or by a reboot (a new boot session is a new aircraft: acquired and warmed up again).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from gcs.safety import Authority
from mavlink_io import Address, parse_address

__all__ = [
    "AUTOPILOT_COMPONENT",
    "CONFIRM_PACKETS",
    "RouteEvent",
    "RouteStats",
    "RouteTable",
    "Source",
    "authority_on_heartbeat",
    "authority_on_new_boot",
    "parse_pin",
]

#: MAV_COMP_ID_AUTOPILOT1: the component commands go to.
AUTOPILOT_COMPONENT = 1
#: packets from one new source that move an unsigned route whose source has gone silent.
CONFIRM_PACKETS = 3
#: other sources remembered per component (beyond, the oldest is forgotten).
MAX_RIVALS = 8

#: (endpoint index, remote address) a packet came from.
Source = tuple[int, Address]


def parse_pin(text: str) -> tuple[int, int | None, Address]:
    """``"sysid=host:port"`` or ``"sysid/compid=host:port"`` as (sysid, compid or None, address).

    Raises:
        ValueError: malformed text (the message says which part).
    """
    key, sep, address = text.partition("=")
    if not sep:
        raise ValueError(f"pin {text!r} is not sysid=host:port or sysid/compid=host:port")
    sysid_text, slash, compid_text = key.strip().partition("/")
    if not sysid_text.isdigit() or not 1 <= int(sysid_text) <= 255:
        raise ValueError(f"pin {text!r}: sysid must be in 1..255")
    compid: int | None = None
    if slash:
        if not compid_text.isdigit() or not 0 <= int(compid_text) <= 255:
            raise ValueError(f"pin {text!r}: compid must be in 0..255")
        compid = int(compid_text)
    return int(sysid_text), compid, parse_address(address.strip())


def _name(source: Source) -> str:
    return f"{source[1][0]}:{source[1][1]}"


@dataclass(frozen=True, slots=True)
class RouteEvent:
    """Something for the run log / MQTT events: ``extra`` carries sysid, compid and sources."""

    level: str
    what: str
    extra: dict[str, object] = field(default_factory=dict)


@dataclass(slots=True)
class RouteStats:
    """Counters of the route table (monotonic)."""

    #: packets dropped: from another source while the route's source is alive (unsigned).
    conflicting_packets: int = 0
    #: unsigned packets from another source than a signed route's.
    unsigned_refused: int = 0
    #: packets from another address than the pinned one.
    pinned_refused: int = 0
    #: packets of a new source held back while it confirms a move.
    move_confirmations: int = 0
    #: validly signed packets from another source than the route's (a relay, a second link): used.
    signed_other_source: int = 0
    route_moves: int = 0
    conflicts: int = 0


@dataclass(slots=True)
class _Component:
    source: Source
    signed: bool
    rivals: dict[Source, float] = field(default_factory=dict)
    candidate: Source | None = None
    candidate_packets: int = 0


class RouteTable:
    """Routes per (sysid, compid) with the rules of the module docstring.

    Args:
        hold_s: silence of a source after which it no longer holds (or contests) a route [s].
        pins: (sysid, compid or None for every component without its own pin) -> address.
    """

    def __init__(self, hold_s: float, pins: Mapping[tuple[int, int | None], Address] | None = None) -> None:
        self.hold_s = hold_s
        self.pins = dict(pins or {})
        self.stats = RouteStats()
        self._components: dict[tuple[int, int], _Component] = {}
        #: wall time each route source was last heard (any datagram), for route sources only.
        self._heard: dict[Source, float] = {}
        self._reported: set[tuple[str, int, Source]] = set()
        #: components with rivals (conflicts being watched).
        self._contested: set[tuple[int, int]] = set()

    # -- queries ---------------------------------------------------------------------------------
    def command_route(self, sysid: int) -> Source | None:
        """Where commands for ``sysid`` go: its autopilot component's source (None: not heard)."""
        comp = self._components.get((sysid, AUTOPILOT_COMPONENT))
        return comp.source if comp is not None else None

    def sources(self) -> set[Source]:
        """Every route source (for broadcasts such as the GCS HEARTBEAT)."""
        return {c.source for c in self._components.values()}

    def conflicted(self, sysid: int, now_s: float) -> bool:
        """Some component of ``sysid`` is contested by a source heard within ``hold_s``."""
        return any(
            now_s - t < self.hold_s
            for key in self._contested
            if key[0] == sysid
            for t in self._components[key].rivals.values()
        )

    def conflicted_sysids(self, now_s: float) -> set[int]:
        return {s for (s, _) in self._contested if self.conflicted(s, now_s)}

    def routes(self) -> dict[str, str]:
        """``"sysid/compid" -> "host:port"`` of every route (for the statistics)."""
        return {f"{s}/{c}": _name(comp.source) for (s, c), comp in sorted(self._components.items())}

    # -- updates ---------------------------------------------------------------------------------
    def heard(self, source: Source, now_s: float) -> None:
        """A datagram (valid or not) arrived from ``source``: a route source is alive."""
        if source in self._heard:
            self._heard[source] = now_s

    def _alive(self, source: Source, now_s: float) -> bool:
        return now_s - self._heard.get(source, -float("inf")) < self.hold_s

    def _set(self, key: tuple[int, int], source: Source, signed: bool, now_s: float) -> None:
        old = self._components.get(key)
        self._components[key] = _Component(source, signed)
        self._contested.discard(key)
        self._heard[source] = now_s
        if old is not None and old.source not in self.sources():
            self._heard.pop(old.source, None)

    def _once(self, kind: str, sysid: int, source: Source) -> bool:
        mark = (kind, sysid, source)
        if mark in self._reported:
            return False
        if len(self._reported) > 1024:
            self._reported.clear()
        self._reported.add(mark)
        return True

    def observe(
        self, sysid: int, compid: int, source: Source, signed: bool, now_s: float
    ) -> tuple[bool, list[RouteEvent]]:
        """Whether a message (already past the codec's signing check) is to be used, and the events."""
        key = (sysid, compid)
        events = self.expire(now_s)
        pin = self.pins.get(key, self.pins.get((sysid, None)))
        if pin is not None and source[1] != pin:
            self.stats.pinned_refused += 1
            if self._once("pin", sysid, source):
                events.append(RouteEvent(
                    "warning",
                    f"packets for sysid {sysid} from {_name(source)} refused: pinned to {pin[0]}:{pin[1]}",
                    {"sysid": sysid, "compid": compid, "source": _name(source)},
                ))
            return False, events
        comp = self._components.get(key)
        if comp is None:
            self._set(key, source, signed, now_s)
            return True, events
        if source == comp.source:
            comp.signed = comp.signed or signed
            comp.candidate, comp.candidate_packets = None, 0
            return True, events
        if signed:
            if comp.signed and self._alive(comp.source, now_s):
                self.stats.signed_other_source += 1
                if self._once("signed", sysid, source):
                    events.append(RouteEvent(
                        "info",
                        f"signed packets of sysid {sysid} also arrive from {_name(source)} (a relay or a "
                        f"second link): the route stays at {_name(comp.source)}",
                        {"sysid": sysid, "compid": compid, "source": _name(source)},
                    ))
                return True, events
            events.append(self._move(key, comp, source, signed, now_s, "signed"))
            return True, events
        if comp.signed:
            self.stats.unsigned_refused += 1
            if self._once("unsigned", sysid, source):
                events.append(RouteEvent(
                    "warning",
                    f"unsigned packets claiming sysid {sysid} from {_name(source)} refused: its route "
                    f"{_name(comp.source)} is signed",
                    {"sysid": sysid, "compid": compid, "source": _name(source)},
                ))
            return False, events
        if self._alive(comp.source, now_s):
            conflicted = self.conflicted(sysid, now_s)
            comp.rivals[source] = now_s
            self._contested.add(key)
            if len(comp.rivals) > MAX_RIVALS:
                del comp.rivals[next(iter(comp.rivals))]
            self.stats.conflicting_packets += 1
            if not conflicted:
                self.stats.conflicts += 1
                events.append(RouteEvent(
                    "warning",
                    f"conflicting sources for sysid {sysid}: {_name(comp.source)}, {_name(source)}",
                    {"sysid": sysid, "compid": compid, "sources": [_name(comp.source), _name(source)],
                     "commanding": "stopped until one source is silent"},
                ))
            return False, events
        # the route's source is silent: a move, confirmed by a few packets from one new source
        if comp.candidate != source:
            comp.candidate, comp.candidate_packets = source, 0
        comp.candidate_packets += 1
        if comp.candidate_packets < CONFIRM_PACKETS:
            self.stats.move_confirmations += 1
            return False, events
        events.append(self._move(key, comp, source, signed, now_s, "previous source silent"))
        return True, events

    def _move(
        self, key: tuple[int, int], comp: _Component, source: Source, signed: bool, now_s: float, why: str
    ) -> RouteEvent:
        self.stats.route_moves += 1
        old = comp.source
        self._set(key, source, signed, now_s)
        return RouteEvent(
            "warning",
            f"sysid {key[0]} component {key[1]} moved from {_name(old)} to {_name(source)} ({why})",
            {"sysid": key[0], "compid": key[1], "from": _name(old), "to": _name(source)},
        )

    def expire(self, now_s: float) -> list[RouteEvent]:
        """Forget rivals silent for ``hold_s``; an event for each sysid whose conflict ended."""
        if not self._contested:
            return []
        before = {s for s, _ in self._contested}
        for key in list(self._contested):
            comp = self._components[key]
            for src in [s for s, t in comp.rivals.items() if now_s - t >= self.hold_s]:
                del comp.rivals[src]
            if not comp.rivals:
                self._contested.discard(key)
        events = []
        for sysid in sorted(before - {s for s, _ in self._contested}):
            sources = sorted(_name(c.source) for (s, _), c in self._components.items() if s == sysid)
            events.append(RouteEvent(
                "info",
                f"sources for sysid {sysid} agree again: {', '.join(sources)}",
                {"sysid": sysid, "sources": sources},
            ))
        return events


def pins_from(texts: Iterable[str]) -> dict[tuple[int, int | None], Address]:
    """The pins of ``link.pinned_addresses`` (already validated by the config)."""
    out: dict[tuple[int, int | None], Address] = {}
    for text in texts:
        sysid, compid, address = parse_pin(text)
        out[(sysid, compid)] = address
    return out


# -- mode authority -------------------------------------------------------------------------------
def authority_on_heartbeat(
    current: Authority, in_control_mode: bool, resume_on_guided: bool
) -> tuple[Authority, str | None]:
    """The authority after a verified HEARTBEAT of an aircraft, and why it changed (None: unchanged).

    Leaving the control mode while controlled stops commanding at once (the operator wins). An
    overridden aircraft seen back in the control mode is commanded again only if ``resume_on_guided``.
    """
    if current is Authority.CONTROLLED and not in_control_mode:
        return Authority.OVERRIDDEN, "mode changed by someone else: stopped commanding this aircraft"
    if current is Authority.OVERRIDDEN and in_control_mode and resume_on_guided:
        return (
            Authority.CONTROLLED,
            "aircraft back in the control mode by someone else's action: commanding resumes "
            "(safety.resume_on_control_mode)",
        )
    return current, None


def authority_on_new_boot(current: Authority, reengage_after_reboot: bool) -> Authority:
    """The authority over an aircraft that has just started a new boot session.

    A reboot makes it a new aircraft: with ``reengage_after_reboot`` it is acquired again like at
    start-up (STANDBY: warm-up, then a mode request under ``auto_engage``); without, it is left alone
    (OVERRIDDEN) until an operator ``engage``.
    """
    if reengage_after_reboot:
        return Authority.STANDBY
    return Authority.OVERRIDDEN if current is not Authority.STANDBY else current
