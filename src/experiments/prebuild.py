"""Warm the planner's compile cache before the runs.

The daemon builds its min-max planner at start-up (CasADi code generation, then a C compile cached
on disk by source hash, planner.minmax.compiled_cache_dir). The first compile of a new planner takes
tens of seconds; done once here, in the parent, every daemon of the run then only loads the cached
library. The spec is made by the daemon's own code (gcs.tracker.TrackerCore.full_team_spec) from the
very configuration file the daemon gets, so the cache key matches.
"""

from __future__ import annotations

import time
from pathlib import Path

__all__ = ["warm_planner_cache"]


def warm_planner_cache(daemon_config: Path) -> float:
    """Build the planner the daemon will build from ``daemon_config``; returns the wall time [s].

    Raises whatever the build raises (callers treat a failure as "no warm cache", not as fatal).
    """
    from gcs.config import load_config
    from gcs.planning import make_planner
    from gcs.tracker import TrackerCore

    start = time.monotonic()
    core = TrackerCore(load_config(str(daemon_config), {}))
    # every team the daemon prebuilds (full team and the smaller ones a loss can leave)
    specs = core.prebuild_specs() if hasattr(core, "prebuild_specs") else [core.full_team_spec()]
    for spec in specs:
        make_planner(spec)
    return time.monotonic() - start
