"""Exceptions raised by the experiments package.

    ExperimentError
     +-- LogFormatError (ValueError)        a truth log or run log line is malformed or lacks a field
     +-- FrameMismatchError (ValueError)    the truth log's and run log's origins disagree beyond tolerance
     +-- InsufficientDataError (ValueError) the steady-state window holds too few samples for a metric
     +-- ScenarioError (ValueError)         an unknown case name, a bad option or a missing target log
     +-- ProcessError (RuntimeError)        the emulator or the daemon failed
          +-- ProcessStartError (OSError)      a program could not be started (not installed?)
          +-- ProcessExitError                 a program exited with a non-zero status before its time
          +-- ProcessTimeoutError (TimeoutError) a run exceeded its wall-clock bound

Every process error carries the path of the captured stderr file so the message can point at it.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "ExperimentError",
    "FrameMismatchError",
    "InsufficientDataError",
    "LogFormatError",
    "ProcessError",
    "ProcessExitError",
    "ProcessStartError",
    "ProcessTimeoutError",
    "ScenarioError",
]


class ExperimentError(Exception):
    """Base class of every error the experiments package raises."""


class LogFormatError(ExperimentError, ValueError):
    """A truth-log or run-log line is not valid JSON or lacks a field of docs/INTERFACES.md."""


class FrameMismatchError(ExperimentError, ValueError):
    """The emulator's and the daemon's origins differ by more than the tolerance."""


class InsufficientDataError(ExperimentError, ValueError):
    """Too few samples in the steady-state window to compute a metric."""


class ScenarioError(ExperimentError, ValueError):
    """An unknown case, an invalid option value or a missing target log file."""


class ProcessError(ExperimentError, RuntimeError):
    """The emulator or the daemon did not run to completion.

    Attributes:
        program: short name of the program ("autopilot-sim", "gcs").
        stderr_path: file holding the program's captured stderr, if any.
    """

    def __init__(self, message: str, program: str = "", stderr_path: Path | None = None) -> None:
        hint = f" (stderr: {stderr_path})" if stderr_path is not None else ""
        super().__init__(f"{message}{hint}")
        self.program = program
        self.stderr_path = stderr_path


class ProcessStartError(ProcessError, OSError):
    """A program could not be started (for example, its console script is not installed)."""


class ProcessExitError(ProcessError):
    """A program exited with a non-zero status (or too early)."""


class ProcessTimeoutError(ProcessError, TimeoutError):
    """A run exceeded its wall-clock bound; its processes were killed."""
