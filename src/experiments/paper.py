"""The paper's published numbers (Tables 1-5, section 0.4) as typed objects.

The data live once, in the planner's package data (:func:`planner.paper_tables.paper_tables_json`);
this module only gives them names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from experiments.errors import ScenarioError
from planner.paper_tables import paper_tables_json

__all__ = [
    "COMPUTE_COLUMNS",
    "SCENARIOS",
    "TRACKING_ROWS",
    "WIND_SPEEDS_MPS",
    "PaperTables",
    "load_paper_tables",
]

#: The paper's three target scenarios, in the keys of paper_tables.json.
SCENARIOS: tuple[str, ...] = ("const_vel", "evasive", "log")
#: Wind speeds of Tables 2-5 [m/s].
WIND_SPEEDS_MPS: tuple[float, ...] = (0.0, 3.0, 6.0)
#: Rows of Tables 3-5, in order.
TRACKING_ROWS: tuple[str, ...] = (
    "avg_g_m2",
    "var_g_m4",
    "avg_min_r_m",
    "max_r_m",
    "avg_est_err_m",
    "avg_noise_m",
    "pearson_rho",
)
#: Columns of Table 2, in order.
COMPUTE_COLUMNS: tuple[str, ...] = ("min_ms", "mean_ms", "std_ms", "converge_pct")


def _wind_key(wind_speed_mps: float) -> str:
    return str(round(wind_speed_mps))


@dataclass(frozen=True, slots=True)
class PaperTables:
    """Tables 2-5 of the paper, keyed by scenario and wind speed.

    Attributes:
        tracking: scenario -> wind key ("0", "3", "6") -> row name -> value (Tables 3-5).
        compute: scenario -> wind key -> column name -> value (Table 2).
        protocol: the protocol block of paper_tables.json (warm-up, steady state, wind directions).
        parameters: Table 1 as in paper_tables.json.
    """

    tracking: dict[str, dict[str, dict[str, float]]]
    compute: dict[str, dict[str, dict[str, float]]]
    protocol: dict[str, Any]
    parameters: dict[str, Any]

    def tracking_value(self, scenario: str, wind_speed_mps: float, row: str) -> float | None:
        """The paper's value of ``row`` for a case, or None if the paper has no such case."""
        return self.tracking.get(scenario, {}).get(_wind_key(wind_speed_mps), {}).get(row)

    def compute_value(self, scenario: str, wind_speed_mps: float, column: str) -> float | None:
        """The paper's Table 2 value of ``column`` for a case, or None."""
        return self.compute.get(scenario, {}).get(_wind_key(wind_speed_mps), {}).get(column)


def _by_wind(block: dict[str, list[float]], names: list[str]) -> dict[str, dict[str, float]]:
    return {w: dict(zip(names, map(float, vals), strict=True)) for w, vals in block.items()}


def load_paper_tables() -> PaperTables:
    """The paper's tables, named."""
    raw = paper_tables_json()
    try:
        rows = raw["tables345_tracking"]["rows"]
        columns = raw["table2_compute"]["columns"]
        if tuple(rows) != TRACKING_ROWS or tuple(columns) != COMPUTE_COLUMNS:
            raise ScenarioError("paper_tables.json rows/columns differ from the ones this code knows")
        tracking = {s: _by_wind(raw["tables345_tracking"][s], rows) for s in SCENARIOS}
        compute = {s: _by_wind(raw["table2_compute"][s], columns) for s in SCENARIOS}
        return PaperTables(tracking, compute, dict(raw["protocol"]), dict(raw["table1_parameters"]))
    except (KeyError, TypeError) as exc:  # a damaged data file is a packaging bug, say which key
        raise ScenarioError(f"paper_tables.json is missing {exc}") from exc
