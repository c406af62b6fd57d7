"""Airframes: the 6-DOF rigid body (aerodynamics, propulsion, trim) and the kinematic eq. (2) model."""

from __future__ import annotations

from autopilot_sim.airframe.kinematic import KinematicAirframe, KinematicParams
from autopilot_sim.airframe.params import MY_TWIN_DREAM, AirframeParams

__all__ = ["MY_TWIN_DREAM", "AirframeParams", "KinematicAirframe", "KinematicParams"]
