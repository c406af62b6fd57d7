"""The daemon's configuration for SITL aircraft: the model and timing rules of experiments.sitl."""

from __future__ import annotations

import math

import pytest

from autopilot_sim.sitl.measured import SITL_HEADING_RATE_GAIN_MPS2
from experiments.sitl import gcs_flags_for_sitl, gcs_overrides_for_sitl, sitl_max_roll_deg
from gcs.config import GcsConfig, PlannerConfig


def test_the_paper_turn_rate_roll_limit_gives_sitl_the_papers_heading_rate() -> None:
    # eq. (2): psi_dot = (alpha_g / s) phi; the paper's bound at Table 1's 35 deg with gravity
    paper = 9.81 * math.radians(35.0) / 15.0
    sitl = SITL_HEADING_RATE_GAIN_MPS2 * math.radians(sitl_max_roll_deg("paper-turn-rate")) / 15.0
    assert sitl == pytest.approx(paper, rel=1e-12)
    assert sitl_max_roll_deg("table-1") == PlannerConfig().max_roll_deg == 35.0
    with pytest.raises(ValueError, match="roll_limit"):
        sitl_max_roll_deg("45")


@pytest.mark.parametrize("speedup", [1.0, 2.0, 4.0])
def test_the_overrides_are_a_valid_daemon_configuration_with_wall_waits_divided_by_the_speedup(
    speedup: float,
) -> None:
    config = GcsConfig().with_overrides(gcs_overrides_for_sitl(speedup))
    defaults = GcsConfig()
    assert config.planner.time_budget_s == pytest.approx(defaults.planner.time_budget_s / speedup)
    assert config.engagement.tick_wait_s == pytest.approx(defaults.engagement.tick_wait_s / speedup)
    assert config.planner.heading_rate_gain_mps2 == SITL_HEADING_RATE_GAIN_MPS2
    assert config.planner.max_roll_deg == pytest.approx(sitl_max_roll_deg())
    flags = gcs_flags_for_sitl(speedup)
    assert flags[flags.index("--planner-max-roll-deg") + 1] == f"{sitl_max_roll_deg():g}"
