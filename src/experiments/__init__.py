"""Reproduces the paper's section 0.4 (Tables 2-5, Figures 1-9) by running the bundled emulator
(``autopilot-sim``) and the daemon (``gcs run``) as separate processes over loopback MAVLink, then
computing the paper's metrics from the daemon's run log and the emulator's truth log.

Layout: a pure core (:mod:`~experiments.logs` readers, :mod:`~experiments.frames`,
:mod:`~experiments.metrics`, :mod:`~experiments.report`, :mod:`~experiments.figures`) under a thin
shell (:mod:`~experiments.processes`, :mod:`~experiments.runner`, :mod:`~experiments.cli`).
"""

from experiments.errors import (
    ExperimentError,
    FrameMismatchError,
    InsufficientDataError,
    LogFormatError,
    ProcessError,
    ProcessExitError,
    ProcessStartError,
    ProcessTimeoutError,
    ScenarioError,
)
from experiments.logs import RunLog, TruthLog, read_run_log, read_truth_log
from experiments.metrics import (
    AlignedCase,
    ComputeMetrics,
    SteadyWindow,
    TrackingMetrics,
    align,
    case_metrics,
    compute_metrics,
    stage_cost,
    tracking_metrics,
)
from experiments.paper import PaperTables, load_paper_tables

__all__ = [
    "AlignedCase",
    "ComputeMetrics",
    "ExperimentError",
    "FrameMismatchError",
    "InsufficientDataError",
    "LogFormatError",
    "PaperTables",
    "ProcessError",
    "ProcessExitError",
    "ProcessStartError",
    "ProcessTimeoutError",
    "RunLog",
    "ScenarioError",
    "SteadyWindow",
    "TrackingMetrics",
    "TruthLog",
    "align",
    "case_metrics",
    "compute_metrics",
    "load_paper_tables",
    "read_run_log",
    "read_truth_log",
    "stage_cost",
    "tracking_metrics",
]
