"""Exceptions of the ground-control daemon.

    GcsError
     +-- ConfigError (ValueError)              an option is missing, malformed or out of range
     +-- CommandError                          a COMMAND_LONG did not succeed
     |    +-- CommandTimeoutError (TimeoutError)    no COMMAND_ACK after every retry
     |    +-- CommandRejectedError (RuntimeError)   the vehicle answered with a non-accepted result
     +-- ModeChangeError (RuntimeError)        the vehicle never reported the requested mode
     +-- PlannerWorkerError (RuntimeError)     the planner worker died or raised

Malformed or hostile network input (datagrams, NaN fields, bad MQTT payloads) never raises: it is
counted, logged and ignored. These exceptions are for the daemon's own operations.
"""

from __future__ import annotations

__all__ = [
    "CommandError",
    "CommandRejectedError",
    "CommandTimeoutError",
    "ConfigError",
    "GcsError",
    "ModeChangeError",
    "PlannerWorkerError",
]


class GcsError(Exception):
    """Base class of every error raised by gcs."""


class ConfigError(GcsError, ValueError):
    """A configuration option is missing, malformed or out of its domain."""


class CommandError(GcsError):
    """A MAVLink command did not succeed."""


class CommandTimeoutError(CommandError, TimeoutError):
    """No COMMAND_ACK arrived after every retry."""


class CommandRejectedError(CommandError, RuntimeError):
    """The vehicle acknowledged a command with a result other than MAV_RESULT_ACCEPTED."""

    def __init__(self, message: str, result: int) -> None:
        super().__init__(message)
        self.result = result


class ModeChangeError(GcsError, RuntimeError):
    """The vehicle's HEARTBEAT never reported the requested flight mode."""


class PlannerWorkerError(GcsError, RuntimeError):
    """The planner worker raised or could not be started."""
