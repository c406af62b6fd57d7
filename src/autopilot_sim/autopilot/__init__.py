"""Successive-loop-closure autopilot loops and orbit guidance (Beard & McLain ch. 6 and 10)."""

from __future__ import annotations

from autopilot_sim.autopilot.guidance import (
    GRAVITY_MPS2,
    orbit_course_command,
    orbit_loop_targets,
    orbit_roll_feedforward,
    wrap_pi,
)
from autopilot_sim.autopilot.loops import (
    AutopilotGains,
    ControlSurfaces,
    CourseLoop,
    SuccessiveLoopAutopilot,
    TrimCommands,
    course_gains,
    design_gains,
)
from autopilot_sim.autopilot.pid import PIController, saturate

__all__ = [
    "GRAVITY_MPS2",
    "AutopilotGains",
    "ControlSurfaces",
    "CourseLoop",
    "PIController",
    "SuccessiveLoopAutopilot",
    "TrimCommands",
    "course_gains",
    "design_gains",
    "orbit_course_command",
    "orbit_loop_targets",
    "orbit_roll_feedforward",
    "saturate",
    "wrap_pi",
]
