"""Exceptions raised by the planner.

    PlannerError
     +-- InvalidParameterError (ValueError)   a parameter or option is out of its domain
     +-- InvalidMeasurementError (ValueError) a measurement has the wrong shape or non-finite values
     +-- SolverBuildError (RuntimeError)      the symbolic problem could not be built or compiled

Solver non-convergence is not an exception: it is reported in the result's status, and the
controller falls back to the previous plan (the paper's rule).
"""

from __future__ import annotations

__all__ = ["InvalidMeasurementError", "InvalidParameterError", "PlannerError", "SolverBuildError"]


class PlannerError(Exception):
    """Base class of every error the planner raises."""


class InvalidParameterError(PlannerError, ValueError):
    """A parameter or solver option is outside its valid domain."""


class InvalidMeasurementError(PlannerError, ValueError):
    """A measurement passed to a planner has the wrong shape or non-finite values."""


class SolverBuildError(PlannerError, RuntimeError):
    """The symbolic min-max problem could not be built or compiled."""
