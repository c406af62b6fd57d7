"""The import rules of docs/DESIGN.md section 1, checked on the source tree (static, via ast).

planner imports nothing of ours; mavlink_io imports nothing of ours; autopilot_sim imports neither
planner, gcs nor experiments (its truth is an independent implementation); gcs imports neither
autopilot_sim nor experiments (the daemon never reads emulator truth).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
OURS = {"planner", "autopilot_sim", "gcs", "experiments", "mavlink_io"}
FORBIDDEN = {
    "planner": OURS - {"planner"},
    "mavlink_io": OURS - {"mavlink_io"},
    "autopilot_sim": {"planner", "gcs", "experiments"},
    "gcs": {"autopilot_sim", "experiments"},
    "experiments": set(),
}


def imported_top_level_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_respects_import_rules(package: str) -> None:
    files = sorted((SRC / package).rglob("*.py"))
    assert files, f"package {package} has no sources"
    violations = {
        str(f.relative_to(SRC)): sorted(imported_top_level_packages(f) & FORBIDDEN[package]) for f in files
    }
    assert {f: v for f, v in violations.items() if v} == {}


def test_the_checker_sees_imports(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text("import gcs.link\nfrom planner.models import x\nfrom . import sibling\n")
    assert imported_top_level_packages(probe) == {"gcs", "planner"}
