"""The route and mode authority rules as pure functions of packets and times (gcs.authority)."""

from __future__ import annotations

import pytest

from gcs.authority import (
    CONFIRM_PACKETS,
    RouteTable,
    authority_on_heartbeat,
    authority_on_new_boot,
    parse_pin,
)
from gcs.safety import Authority, may_command

A = (0, ("10.0.0.1", 14550))
B = (0, ("10.0.0.2", 14550))
CAM = (0, ("10.0.0.3", 14600))


def test_first_source_holds_and_a_live_rival_is_a_conflict_until_silent() -> None:
    t = RouteTable(hold_s=3.0)
    assert t.observe(1, 1, A, False, 0.0)[0]
    use, events = t.observe(1, 1, B, False, 1.0)
    assert not use
    assert [e.what for e in events] == ["conflicting sources for sysid 1: 10.0.0.1:14550, 10.0.0.2:14550"]
    assert t.conflicted(1, 1.5)
    assert not t.observe(1, 1, B, False, 1.6)[1]  # one event per conflict
    t.heard(A, 3.9)
    assert t.observe(1, 1, A, False, 3.9)[0]
    assert not t.conflicted(1, 4.7)  # B silent for 3 s
    assert [e.what for e in t.expire(4.7)] == ["sources for sysid 1 agree again: 10.0.0.1:14550"]
    assert t.command_route(1) == A


def test_an_unsigned_route_moves_only_after_silence_and_confirmation() -> None:
    t = RouteTable(hold_s=3.0)
    t.observe(1, 1, A, False, 0.0)
    for i in range(CONFIRM_PACKETS - 1):
        assert not t.observe(1, 1, B, False, 5.0 + i)[0]
    use, events = t.observe(1, 1, B, False, 7.0)
    assert use
    assert "moved from 10.0.0.1:14550 to 10.0.0.2:14550" in events[0].what
    assert t.command_route(1) == B


def test_signed_packets_take_unsigned_routes_but_not_live_signed_ones() -> None:
    t = RouteTable(hold_s=3.0)
    t.observe(1, 1, A, False, 0.0)
    assert t.observe(1, 1, B, True, 0.5)[0]
    assert t.command_route(1) == B  # authenticated beats unauthenticated at once
    use, _ = t.observe(1, 1, A, True, 1.0)  # a relay of B's signed packets, B alive
    assert use
    assert t.command_route(1) == B
    assert t.stats.signed_other_source == 1
    assert not t.observe(1, 1, A, False, 1.1)[0]  # unsigned never against a signed route
    assert t.stats.unsigned_refused == 1
    t.heard(B, 2.0)
    assert t.observe(1, 1, A, True, 5.5)[0]  # B silent for 3.5 s: the signed packet moves it
    assert t.command_route(1) == A


def test_components_have_their_own_routes_and_commands_go_to_the_autopilot() -> None:
    t = RouteTable(hold_s=3.0)
    assert t.observe(1, 100, CAM, False, 0.0)[0]  # the camera first
    assert t.command_route(1) is None
    assert t.observe(1, 1, A, False, 0.1)[0]
    assert t.command_route(1) == A
    assert not t.conflicted(1, 0.2)
    assert t.sources() == {A, CAM}
    # a router: many systems behind one address
    for sysid in (2, 3, 4):
        assert t.observe(sysid, 1, CAM, False, 0.3)[0]
    assert t.stats.conflicts == 0


def test_pins_refuse_every_other_address() -> None:
    t = RouteTable(hold_s=3.0, pins={(1, None): A[1], (1, 100): CAM[1]})
    assert not t.observe(1, 1, B, True, 0.0)[0]
    assert t.observe(1, 1, A, False, 0.1)[0]
    assert t.observe(1, 100, CAM, False, 0.2)[0]
    assert not t.observe(1, 100, A, False, 0.3)[0]
    assert t.stats.pinned_refused == 2


@pytest.mark.parametrize(
    ("text", "expected"),
    [("1=10.0.0.1:14550", (1, None, ("10.0.0.1", 14550))), ("2/100=h:5", (2, 100, ("h", 5)))],
)
def test_parse_pin(text: str, expected: tuple[object, ...]) -> None:
    assert parse_pin(text) == expected


@pytest.mark.parametrize("text", ["1", "x=h:1", "1/300=h:1", "1=h", "0=h:1"])
def test_parse_pin_rejects(text: str) -> None:
    with pytest.raises(ValueError, match=r"pin|address"):
        parse_pin(text)


def test_mode_authority_policy() -> None:
    assert authority_on_heartbeat(Authority.CONTROLLED, False, True)[0] is Authority.OVERRIDDEN
    assert authority_on_heartbeat(Authority.OVERRIDDEN, True, False) == (Authority.OVERRIDDEN, None)
    assert authority_on_heartbeat(Authority.OVERRIDDEN, True, True)[0] is Authority.CONTROLLED
    assert authority_on_heartbeat(Authority.STANDBY, False, True) == (Authority.STANDBY, None)
    assert authority_on_new_boot(Authority.OVERRIDDEN, True) is Authority.STANDBY
    assert authority_on_new_boot(Authority.CONTROLLED, False) is Authority.OVERRIDDEN
    assert not may_command(Authority.CONTROLLED, True, False, conflicted=True)
    assert may_command(Authority.CONTROLLED, True, False, conflicted=False)
    assert not may_command(Authority.CONTROLLED, False, False, conflicted=False)
