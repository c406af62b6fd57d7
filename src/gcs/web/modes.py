"""Flight-mode names of a HEARTBEAT's ``custom_mode`` for the operator (pymavlink's tables)."""

from __future__ import annotations

from pymavlink import mavutil

__all__ = ["mode_name"]

_PX4 = {(main, sub): name for name, (_, main, sub) in mavutil.px4_map.items()}


def mode_name(profile: str, custom_mode: int) -> str:
    """``GUIDED``, ``LOITER``, ``OFFBOARD``...; ``mode <n>`` when the number is not known."""
    if profile == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = _PX4.get((main, sub)) or _PX4.get((main, 0))
    else:
        name = mavutil.mode_mapping_apm.get(custom_mode)
    return name if name is not None else f"mode {custom_mode}"
