"""The modes out of which the daemon takes an aircraft unasked (AutopilotProfile.may_take_over):
the autopilot's own navigation only; never a take-off, a landing or a pilot's mode. Mode numbers
from ArduPlane's and PX4's documentation, written out here independently of gcs.setpoints."""

from __future__ import annotations

import pytest

from gcs.setpoints import ARDUPILOT, PX4


@pytest.mark.parametrize(
    ("custom_mode", "expected"),
    [
        (0, False),  # MANUAL: a pilot flies
        (1, True),  # CIRCLE
        (2, False),  # STABILIZE
        (5, False),  # FBWA
        (6, False),  # FBWB
        (7, False),  # CRUISE
        (10, True),  # AUTO (mission)
        (11, True),  # RTL
        (12, True),  # LOITER
        (13, False),  # TAKEOFF: climbing out, the autopilot's critical phase
        (15, True),  # GUIDED (already ours)
        (20, False),  # QLAND
    ],
)
def test_arduplane_hand_over_modes(custom_mode: int, expected: bool) -> None:
    assert ARDUPILOT.may_take_over(custom_mode) is expected


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@pytest.mark.parametrize(
    ("custom_mode", "expected"),
    [
        (_px4(1), False),  # MANUAL
        (_px4(3), False),  # POSCTL
        (_px4(4, 2), False),  # AUTO.TAKEOFF
        (_px4(4, 3), True),  # AUTO.LOITER (Hold)
        (_px4(4, 4), True),  # AUTO.MISSION
        (_px4(4, 5), True),  # AUTO.RTL
        (_px4(4, 6), False),  # AUTO.LAND
        (_px4(6), True),  # OFFBOARD
    ],
)
def test_px4_hand_over_modes(custom_mode: int, expected: bool) -> None:
    assert PX4.may_take_over(custom_mode) is expected
