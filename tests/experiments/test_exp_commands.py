"""The command lines and config files the experiments produce, checked against the real programs'
own parsers (autopilot_sim.cli, gcs.config): a renamed flag fails here, not in a 10-minute run."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from experiments.commands import CasePaths, daemon_argv, daemon_config, emulator_argv, to_toml
from experiments.errors import ScenarioError
from experiments.scenarios import CaseSpec, RunOptions, paper_cases

autopilot_cli = pytest.importorskip("autopilot_sim.cli")
gcs_config = pytest.importorskip("gcs.config")


@pytest.mark.parametrize("case", paper_cases(), ids=lambda c: c.name)
def test_emulator_accepts_our_flags(case: CaseSpec, tmp_path: Path) -> None:
    options = RunOptions()
    argv = emulator_argv(["autopilot-sim"], case, options, 7, CasePaths(tmp_path), 40000)
    args = autopilot_cli.build_parser().parse_args(argv[1:])
    config = autopilot_cli.config_from_args(args)
    assert config.n_aircraft == 2
    assert config.seed == 7
    assert config.lockstep
    assert config.airframe == "6dof"
    assert config.duration_s == pytest.approx(options.sim_duration_s)
    assert config.target.start_time_s == pytest.approx(30.0)
    wn, we, _ = config.wind.steady_ned_mps
    assert (wn, we) == pytest.approx(case.wind_ned_mps[:2], abs=1e-6)
    assert math.hypot(wn, we) == pytest.approx(case.wind_speed_mps, abs=1e-5)
    behaviour = {"const_vel": "constant-velocity", "evasive": "evasive", "log": "replay"}[case.scenario]
    assert config.target.behaviour == behaviour
    if case.scenario == "const_vel":
        assert config.target.speed_mps == pytest.approx(7.5)
        assert config.target.heading_deg == pytest.approx(90.0)  # East
    if case.scenario == "log":
        assert config.target.log_path is not None
        assert config.target.log_path.name == "casual_drive.csv"


@pytest.mark.parametrize("case", [CaseSpec("evasive", 3.0), CaseSpec("log", 0.0)], ids=lambda c: c.name)
@pytest.mark.parametrize("planner", ["minmax", "standoff"])
def test_daemon_accepts_our_config(case: CaseSpec, planner: str, tmp_path: Path) -> None:
    paths = CasePaths(tmp_path)
    text = to_toml(daemon_config(case, RunOptions(planner=planner), 3, paths, 40001))
    paths.daemon_config.write_text(text)
    config = gcs_config.load_config(str(paths.daemon_config), {})
    assert config.link.listen == ("127.0.0.1:40001",)
    assert config.planner.kind == planner
    assert config.planner.seed == 3
    assert config.planner.altitudes_m == (40.0, 45.0)
    assert config.engagement.evasive_target is (case.scenario == "evasive")
    assert config.recorder.run_log == str(paths.run_log)
    assert daemon_argv(["gcs"], paths.daemon_config, RunOptions())[:2] == ["gcs", "run"]


def test_the_papers_formulation_reaches_the_daemon(tmp_path: Path) -> None:
    """--lambda-d 10 --mhe-residual-weights paper: the daemon flies eq. (10) as printed; without them
    it keeps its own defaults (lambda_d 55, noise-weighted residuals)."""
    paths = CasePaths(tmp_path)
    case = CaseSpec("const_vel", 6.0)
    for options, expected in [(RunOptions(lambda_d=10.0, mhe_residual_weights="paper"), (10.0, "paper")),
                              (RunOptions(), (55.0, "noise"))]:
        paths.daemon_config.write_text(to_toml(daemon_config(case, options, 1, paths, 40002)))
        planner = gcs_config.load_config(str(paths.daemon_config), {}).planner
        assert (planner.lambda_d, planner.mhe_residual_weights) == expected
    with pytest.raises(ScenarioError, match="mhe_residual_weights"):
        RunOptions(mhe_residual_weights="white")


def test_a_users_drive_log_is_replayed(tmp_path: Path) -> None:
    gpx = tmp_path / "drive.gpx"
    gpx.write_text('<?xml version="1.0"?><gpx version="1.1"><trk><trkseg>'
                   '<trkpt lat="35.7185" lon="-120.7623"><time>2020-01-01T00:00:00Z</time></trkpt>'
                   '<trkpt lat="35.7186" lon="-120.7623"><time>2020-01-01T00:00:05Z</time></trkpt>'
                   '</trkseg></trk></gpx>')
    options = RunOptions(target_log=gpx)
    argv = emulator_argv(["autopilot-sim"], CaseSpec("log", 6.0), options, 1, CasePaths(tmp_path), 40002)
    config = autopilot_cli.config_from_args(autopilot_cli.build_parser().parse_args(argv[1:]))
    assert config.target.log_path == gpx
    with pytest.raises(ValueError, match=r"csv or \.gpx"):
        RunOptions(target_log=tmp_path / "drive.txt")
