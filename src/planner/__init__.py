"""Pure numerics of cooperative target tracking: models, geolocation error and fusion, the cost, a
min-max interior-point solver and the robust output-feedback MPC/MHE (paper eq. 1-11).

No I/O, no asyncio, no MAVLink, no clock other than the solver's wall-clock budget.
"""

from planner.errors import InvalidMeasurementError, InvalidParameterError, PlannerError, SolverBuildError
from planner.params import GeolocationNoise, SolverOptions, TrackingParams
from planner.types import Measurement, Planner, PlanResult, PlanStatus

__all__ = [
    "GeolocationNoise",
    "InvalidMeasurementError",
    "InvalidParameterError",
    "Measurement",
    "PlanResult",
    "PlanStatus",
    "Planner",
    "PlannerError",
    "SolverBuildError",
    "SolverOptions",
    "TrackingParams",
]
