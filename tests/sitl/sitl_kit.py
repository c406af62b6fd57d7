"""Shared by the tests that fly ArduPilot's own ArduPlane SITL (marker ``sitl``).

They run when ``ARDUPLANE_SITL`` names an executable SITL binary (``plane.parm`` next to it, or
``ARDUPLANE_SITL_DEFAULTS``) and are skipped with that reason otherwise. ``SITL_SPEEDUP`` (default 2:
the planner's wall-clock budget is 0.5 s / speed-up, which a loaded 2-core host still meets) sets
SITL's ``--speedup``; ``SITL_STEP_TIMEOUT_SCALE`` stretches the launcher's step bounds on a slow
host.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from autopilot_sim.errors import SitlError
from autopilot_sim.sitl import find_sitl_binary, find_sitl_defaults


def sitl_paths() -> tuple[Path, Path] | str:
    """(binary, defaults), or the reason the SITL tests cannot run."""
    if not os.environ.get("ARDUPLANE_SITL"):
        return "ARDUPLANE_SITL is not set (it names ArduPilot's arduplane SITL binary)"
    try:
        binary = find_sitl_binary()
        return binary, find_sitl_defaults(binary, os.environ.get("ARDUPLANE_SITL_DEFAULTS"))
    except SitlError as exc:
        return str(exc)


SITL_PATHS = sitl_paths()
SKIP_REASON = SITL_PATHS if isinstance(SITL_PATHS, str) else ""
requires_sitl = pytest.mark.skipif(bool(SKIP_REASON), reason=SKIP_REASON or "SITL available")
SPEEDUP = float(os.environ.get("SITL_SPEEDUP", "2"))
STEP_TIMEOUT_SCALE = float(os.environ.get("SITL_STEP_TIMEOUT_SCALE", "1"))
