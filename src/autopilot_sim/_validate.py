"""Small validation helpers shared by the config dataclasses (private)."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from autopilot_sim.errors import InvalidConfigError

__all__ = ["require", "require_finite_fields"]


def require(condition: bool, message: str) -> None:
    """Raise :class:`InvalidConfigError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise InvalidConfigError(message)


def require_finite_fields(obj: Any) -> None:
    """Check that every float/int field (or tuple of them) of a dataclass instance is finite."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, float | int) and not isinstance(v, bool) and not math.isfinite(v):
                raise InvalidConfigError(f"{type(obj).__name__}.{f.name} must be finite, got {value!r}")
