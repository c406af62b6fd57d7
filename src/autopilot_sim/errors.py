"""Exceptions raised by the emulator's physics blocks.

    AutopilotSimError
     +-- InvalidConfigError (ValueError)     a configuration value is outside its domain
     +-- TrimError (ArithmeticError)         the trim routine found no equilibrium
     +-- DriveLogError (ValueError)          a recorded drive (CSV/GPX) cannot be read or used
     +-- EmulatorStartError (OSError)        the emulator cannot start (socket bind, truth log)
     +-- TruthLogError (OSError)             the truth log cannot be created or written
     +-- SitlError (RuntimeError)            an ArduPlane SITL team cannot be started or stopped
          +-- SitlStepTimeoutError (TimeoutError)  one aircraft's launcher step timed out

Numerical trouble inside a step (for example an aircraft that departs controlled flight) is not an
exception: the state simply evolves; tests and the truth log show it.
"""

from __future__ import annotations

__all__ = [
    "AutopilotSimError",
    "DriveLogError",
    "EmulatorStartError",
    "InvalidConfigError",
    "SitlError",
    "SitlStepTimeoutError",
    "TrimError",
    "TruthLogError",
]


class AutopilotSimError(Exception):
    """Base class of every error autopilot_sim raises."""


class InvalidConfigError(AutopilotSimError, ValueError):
    """A configuration value (airframe, autopilot, wind, camera, target, aircraft) is invalid."""


class TrimError(AutopilotSimError, ArithmeticError):
    """The trim routine did not converge to an equilibrium of the airframe."""


class DriveLogError(AutopilotSimError, ValueError):
    """A recorded drive (CSV or GPX) is malformed, too short, or lacks the required columns."""


class EmulatorStartError(AutopilotSimError, OSError):
    """The emulator could not start: a socket could not be bound or the truth log not created."""


class TruthLogError(AutopilotSimError, OSError):
    """The truth log file cannot be created or written."""


class SitlError(AutopilotSimError, RuntimeError):
    """An ArduPlane SITL team could not be started, taken off or stopped (see autopilot_sim.sitl)."""


class SitlStepTimeoutError(SitlError, TimeoutError):
    """A launcher step (boot, arm, climb, loiter, ...) of one SITL aircraft did not finish in time."""
