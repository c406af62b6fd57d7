"""Teams of 1-4 aircraft: how a team of N is laid out, the same way for every case and seed.

- sysids 1..N (the daemon engages them all; aircraft 1's clock is the lockstep clock);
- altitudes 40, 45, 50, 55 m (Table 1's 40 and 45 m, then the same 5 m steps; distinct altitudes
  keep the cameras' lines of sight apart and the aircraft vertically separated);
- start positions: the emulator spreads the N aircraft at bearings 2 pi i / N on the warm-up loiter
  circle about the target's start (radius 60 m), so the warm-up is the paper's for N = 2 and a
  symmetric one for any N.

The planner's stage cost for N aircraft is ``beta1 (sum_j r_j^-2)^-1 + beta2 sum_j r_j^2``
(planner.cost; docs/TEAMS.md derives it from the fused covariance of eq. 7).
"""

from __future__ import annotations

from dataclasses import replace

from experiments.errors import ScenarioError
from experiments.scenarios import RunOptions

__all__ = ["TEAM_SIZES", "team_altitudes_m", "with_team"]

#: Team sizes the experiments support.
TEAM_SIZES: tuple[int, ...] = (1, 2, 3, 4)
#: Altitude of aircraft 1 and the step between consecutive aircraft [m] (Table 1: 40, 45 m).
BASE_ALTITUDE_M = 40.0
ALTITUDE_STEP_M = 5.0


def team_altitudes_m(n_aircraft: int) -> tuple[float, ...]:
    """Altitudes of aircraft 1..N [m]: 40, 45, 50, 55."""
    if n_aircraft not in TEAM_SIZES:
        raise ScenarioError(f"a team has 1 to {max(TEAM_SIZES)} aircraft, not {n_aircraft}")
    return tuple(BASE_ALTITUDE_M + ALTITUDE_STEP_M * j for j in range(n_aircraft))


def with_team(options: RunOptions, n_aircraft: int) -> RunOptions:
    """``options`` for a team of ``n_aircraft`` (sysids 1..N at :func:`team_altitudes_m`)."""
    return replace(options, n_aircraft=n_aircraft, altitudes_m=team_altitudes_m(n_aircraft))
