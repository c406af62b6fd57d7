"""Flight-mode names of a HEARTBEAT's ``custom_mode`` for the operator.

The tables are ArduPlane's ``Mode::Number`` and PX4's main/sub modes (as in pymavlink's
``mavutil.mode_mapping_apm`` and ``px4_map``; copied because importing ``pymavlink.mavutil`` loads
another dialect module and is slow).
"""

from __future__ import annotations

__all__ = ["mode_name"]

ARDUPLANE_MODES = {
    0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 3: "TRAINING", 4: "ACRO", 5: "FBWA", 6: "FBWB", 7: "CRUISE",
    8: "AUTOTUNE", 10: "AUTO", 11: "RTL", 12: "LOITER", 13: "TAKEOFF", 14: "AVOID_ADSB", 15: "GUIDED",
    16: "INITIALISING", 17: "QSTABILIZE", 18: "QHOVER", 19: "QLOITER", 20: "QLAND", 21: "QRTL",
    22: "QAUTOTUNE", 23: "QACRO", 24: "THERMAL", 25: "LOITERALTQLAND", 26: "AUTOLAND",
}
#: (main mode, sub mode) -> name; sub mode 0 = any.
PX4_MODES = {
    (1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 2): "TAKEOFF", (4, 3): "LOITER",
    (4, 4): "MISSION", (4, 5): "RTL", (4, 6): "LAND", (4, 7): "RTGS", (4, 8): "FOLLOWME",
    (5, 0): "ACRO", (6, 0): "OFFBOARD", (7, 0): "STABILIZED", (8, 0): "RATTITUDE",
}


def mode_name(profile: str, custom_mode: int) -> str:
    """``GUIDED``, ``LOITER``, ``OFFBOARD``...; ``mode <n>`` when the number is not known."""
    if profile == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = PX4_MODES.get((main, sub)) or PX4_MODES.get((main, 0))
    else:
        name = ARDUPLANE_MODES.get(custom_mode)
    return name if name is not None else f"mode {custom_mode}"
