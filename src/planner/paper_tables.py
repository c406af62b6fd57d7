"""The paper's published parameters and results (Tables 1-5 of Quintero, Copp & Hespanha), shipped
once, as the package data file ``planner/data/paper_tables.json``.

``planner-bench`` prints its Table 2 beside our figures; :mod:`experiments.paper` gives the tables
typed names for the reproduction's reports.
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

__all__ = ["paper_tables_json"]


@cache
def paper_tables_json() -> dict[str, Any]:
    """The parsed data file (read once per process; callers must not mutate it)."""
    text = resources.files("planner").joinpath("data/paper_tables.json").read_text(encoding="utf-8")
    data: dict[str, Any] = json.loads(text)
    return data
