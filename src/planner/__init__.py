"""Pure numerics of cooperative target tracking: models, geolocation error and fusion, the cost, a
min-max interior-point solver and the robust output-feedback MPC/MHE (paper eq. 1-11).

No I/O, no asyncio, no MAVLink, no clock other than the solver's wall-clock budget.
"""

from planner.baselines import StandoffGains, StandoffPlanner
from planner.errors import InvalidMeasurementError, InvalidParameterError, PlannerError, SolverBuildError
from planner.geolocation import (
    camera_geolocation_covariance,
    fuse_geolocations,
    geolocate_flat_earth,
    geolocation_covariance_quadrature,
)
from planner.minmax import MinMaxProblem, MinMaxResult, MinMaxSettings, MinMaxStatus
from planner.mpcmhe import MpcMhe, MpcMheProblem, MpcMheTuning
from planner.params import GeolocationNoise, SolverOptions, TrackingParams
from planner.simulation import CasualDriverTarget, ConstantVelocityTarget, EvasiveTarget, TruthSimulation
from planner.types import Measurement, Planner, PlanResult, PlanStatus

__all__ = [
    "CasualDriverTarget",
    "ConstantVelocityTarget",
    "EvasiveTarget",
    "GeolocationNoise",
    "InvalidMeasurementError",
    "InvalidParameterError",
    "Measurement",
    "MinMaxProblem",
    "MinMaxResult",
    "MinMaxSettings",
    "MinMaxStatus",
    "MpcMhe",
    "MpcMheProblem",
    "MpcMheTuning",
    "PlanResult",
    "PlanStatus",
    "Planner",
    "PlannerError",
    "SolverBuildError",
    "SolverOptions",
    "StandoffGains",
    "StandoffPlanner",
    "TrackingParams",
    "TruthSimulation",
    "camera_geolocation_covariance",
    "fuse_geolocations",
    "geolocate_flat_earth",
    "geolocation_covariance_quadrature",
]
