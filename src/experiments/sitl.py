"""The daemon's configuration for ArduPlane SITL aircraft, at a given SITL ``--speedup``.

Two things differ from the bundled emulator (docs/SITL.md):

* **The aircraft model.** The planner's airspeed s_j, roll bandwidth alpha_phi and heading-rate gain
  alpha_g (eq. 2) are what SITL flies, measured (:mod:`autopilot_sim.sitl.measured`): 15.0 m/s over
  the ground in still air at the AIRSPEED_CRUISE the launcher sets, 1 / 0.32 s, and 8.5 m/s^2 (SITL's
  airframe turns at 0.74 of the coordinated-turn rate). Never the emulator's constants.
* **The roll limit.** Table 1's u_bar = 35 deg with alpha_g = gravity bounds the paper's aircraft to a
  heading rate of 9.81 u_bar / s = 0.40 rad/s. SITL's airframe needs 40.4 deg of bank for that rate
  (alpha_g 8.5), so by default (``roll_limit="paper-turn-rate"``) the SITL runs bound the roll there:
  the same turning ability as the paper's aircraft. ``"table-1"`` keeps 35 deg, and with it a 16 %
  slower tightest turn than the paper's (docs/SITL.md, "Heading rate").
* **Timing at a speed-up.** The daemon's rules are on vehicle time (ticks, detection and state ages,
  the setpoint stream's 5 Hz), except three waits that are wall-clock by nature: how long a tick waits
  for a lagging aircraft (``engagement.tick_wait_s``), for the detections of its instant
  (``engagement.detection_wait_s``), and the planner's solve budget (``planner.time_budget_s``, which
  must stay below T_s of *vehicle* time). SITL at ``--speedup S`` runs S vehicle seconds per wall
  second, so these are divided by S. The link timeout (3 s of wall silence) and command timeouts stay
  on the wall: they judge the network and the host, and a stalled SITL is silent on the wall.
"""

from __future__ import annotations

from typing import Any

from autopilot_sim.sitl.measured import (
    SITL_AIRSPEED_CRUISE_MPS,
    SITL_AIRSPEED_MIN_MPS,
    SITL_GROUNDSPEED_MPS,
    SITL_HEADING_RATE_GAIN_MPS2,
    SITL_ROLL_TIME_CONSTANT_S,
)
from gcs.config import EngagementConfig, PlannerConfig

__all__ = [
    "SITL_ALTITUDES_M",
    "SITL_ROLL_LIMITS",
    "gcs_flags_for_sitl",
    "gcs_overrides_for_sitl",
    "sitl_max_roll_deg",
    "sitl_team_defaults",
]

#: the paper's altitudes of the two aircraft [m].
SITL_ALTITUDES_M = (40.0, 45.0)


#: how the SITL runs bound the roll (module docstring): the paper's turn rate, or Table 1's roll.
SITL_ROLL_LIMITS = ("paper-turn-rate", "table-1")
def sitl_max_roll_deg(roll_limit: str = "paper-turn-rate") -> float:
    """The roll bound u_bar of the SITL runs [deg]: Table 1's, or the one at which SITL's airframe turns
    as fast as the paper's aircraft at Table 1's (alpha_g u_bar / s equal)."""
    paper = PlannerConfig()  # Table 1's u_bar, and alpha_g = gravity as in the paper
    if roll_limit == "table-1":
        return paper.max_roll_deg
    if roll_limit == "paper-turn-rate":
        return paper.max_roll_deg * paper.heading_rate_gain_mps2 / SITL_HEADING_RATE_GAIN_MPS2
    raise ValueError(f"roll_limit must be one of {', '.join(SITL_ROLL_LIMITS)}, got {roll_limit!r}")


def gcs_overrides_for_sitl(
    speedup: float, altitudes_m: tuple[float, ...] = SITL_ALTITUDES_M, roll_limit: str = "paper-turn-rate"
) -> dict[str, dict[str, Any]]:
    """``GcsConfig.with_overrides`` sections for SITL at ``speedup`` (see module docstring)."""
    if not speedup > 0.0:
        raise ValueError(f"speedup must be positive, got {speedup!r}")
    planner, engagement = PlannerConfig(), EngagementConfig()
    return {
        "planner": {
            "airspeeds_mps": (SITL_GROUNDSPEED_MPS,),
            "roll_bandwidth_per_s": 1.0 / SITL_ROLL_TIME_CONSTANT_S,
            "heading_rate_gain_mps2": SITL_HEADING_RATE_GAIN_MPS2,
            "max_roll_deg": sitl_max_roll_deg(roll_limit),
            "altitudes_m": tuple(altitudes_m),
            "time_budget_s": planner.time_budget_s / speedup,
        },
        "engagement": {
            "tick_wait_s": engagement.tick_wait_s / speedup,
            "detection_wait_s": engagement.detection_wait_s / speedup,
        },
    }


def gcs_flags_for_sitl(speedup: float, altitudes_m: tuple[float, ...] = SITL_ALTITUDES_M) -> list[str]:
    """The same as ``gcs run`` flags."""
    flags: list[str] = []
    for section, options in gcs_overrides_for_sitl(speedup, altitudes_m).items():
        for name, value in options.items():
            text = ",".join(f"{v:g}" for v in value) if isinstance(value, tuple) else f"{value:g}"
            flags += [f"--{section}-{name.replace('_', '-')}", text]
    return flags


def sitl_team_defaults() -> dict[str, Any]:
    """``SitlTeamConfig`` options that make SITL fly the paper's 15 m/s."""
    return {"airspeed_cruise_mps": SITL_AIRSPEED_CRUISE_MPS, "airspeed_min_mps": SITL_AIRSPEED_MIN_MPS}
