"""Configuration: defaults, TOML, every option as a CLI flag, validation errors."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gcs.cli import build_parser, config_from_args, main
from gcs.config import SECTIONS, GcsConfig, field_types, load_config
from gcs.errors import ConfigError


def test_defaults_fly_the_bundled_emulator() -> None:
    c = GcsConfig()
    assert c.link.listen == ("127.0.0.1:14550",)
    assert c.engagement.sysids == (1, 2)
    assert c.planner.kind == "minmax"
    assert c.setpoints.rate_hz == 5.0


def test_toml_and_cli_flags(tmp_path: Path) -> None:
    path = tmp_path / "gcs.toml"
    path.write_text(
        '[planner]\nkind = "standoff"\naltitudes_m = [40.0, 45.0]\n[link]\nsigning_passphrase = "x"\n'
    )
    args = build_parser().parse_args(
        [
            "run",
            "--config",
            str(path),
            "--sysids",
            "1,2,3",
            "--planner-altitudes-m",
            "40,45,50",
            "--mqtt-enabled",
            "true",
            "--safety-max-detection-age-s",
            "1.5",
        ]
    )
    c = config_from_args(args)
    assert c.planner.kind == "standoff"
    assert c.engagement.sysids == (1, 2, 3)
    assert c.planner.altitudes_m == (40.0, 45.0, 50.0)
    assert c.mqtt.enabled is True
    assert c.safety.max_detection_age_s == 1.5
    assert c.link.signing_enabled


def test_every_option_has_a_flag() -> None:
    parser = build_parser()
    text = parser._subparsers._group_actions[0].choices["run"].format_help()  # type: ignore[union-attr]
    for section, section_type in SECTIONS.items():
        for option in field_types(section_type):
            assert f"--{section}-{option.replace('_', '-')}" in text


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ('[planner]\nkind = "magic"\n', "planner.kind"),
        ("[safety]\nmax_detection_age_s = -1\n", "max_detection_age_s"),
        ('[link]\nlisten = ["nowhere"]\n', "host:port"),
        ("[bogus]\nx = 1\n", "unknown config section"),
        ("[planner]\nkindd = 1\n", "unknown option"),
        ("[planner]\naltitudes_m = [1.0, 2.0, 3.0]\n", "altitudes_m"),
        ("[link]\nsigning_required = true\n", "signing key"),
    ],
)
def test_invalid_config_is_a_config_error(tmp_path: Path, toml: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_cli_reports_config_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--planner-kind", "magic"]) == 2
    assert "planner.kind" in capsys.readouterr().err
    assert main(["config", "--planner", "standoff"]) == 0
    assert 'kind = "standoff"' in capsys.readouterr().out


def test_printed_config_reads_back(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`gcs config` prints TOML that `--config` reads back into the same configuration: every option
    changed from its default (lists, NaN origin, strings with quotes and non-ASCII, bools) survives."""
    flags = [
        "--planner-altitudes-m", "40,45.5", "--planner-kind", "standoff", "--link-listen",
        "127.0.0.1:14550,0.0.0.0:14560", "--link-signing-passphrase", 'a "quoted" \\ pass \u00e9\u00df',
        "--engagement-auto-engage", "false", "--recorder-run-log", "r.jsonl",
        "--safety-max-state-age-s", "0.75",
    ]
    assert main(["config", *flags]) == 0
    printed = capsys.readouterr().out
    path = tmp_path / "gcs.toml"
    path.write_text(printed, encoding="utf-8")
    expected = config_from_args(build_parser().parse_args(["run", *flags]))
    back = load_config(path)
    assert _nan_as_text(back.as_dict()) == _nan_as_text(expected.as_dict())
    assert back.planner.altitudes_m == (40.0, 45.5)
    assert back.engagement.auto_engage is False
    assert back.link.signing_passphrase == expected.link.signing_passphrase
    assert math.isnan(back.origin.lon_deg)  # NaN (unset) survives as TOML's nan
    # and a second print is the same text
    assert main(["config", "--config", str(path)]) == 0
    assert capsys.readouterr().out == printed


def _nan_as_text(config: dict[str, dict[str, object]]) -> dict[str, dict[str, object]]:
    """The configuration with NaN (an unset origin) replaced by a marker, so that equality sees it."""
    return {
        section: {k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in options.items()}
        for section, options in config.items()
    }


def test_cost_weights_reach_the_planner_params() -> None:
    """lambda_d defaults to the project's 55 and the residuals to noise weighting (Table 1 has 10,
    which converges on about half of the steps, and the plain norm); flags set the paper's values, and
    every weight ends up in the planner's TrackingParams (the weights that
    tests/planner/test_mpcmhe.py closes the loop with)."""
    from gcs.tracker import TrackerCore

    default = TrackerCore(GcsConfig())._params_for((1, 2), {1: 40.0, 2: 45.0})
    assert (default.lambda_d, default.mhe_residual_weights) == (55.0, "noise")
    # a lone aircraft (or the survivor of a pair) is planned with its own, larger lambda_d
    assert TrackerCore(GcsConfig())._params_for((2,), {2: 45.0}).lambda_d == 80.0
    assert [s.params.lambda_d for s in TrackerCore(GcsConfig()).prebuild_specs()] == [55.0, 80.0, 80.0]
    c = config_from_args(
        build_parser().parse_args(["run", "--planner-lambda-d", "10", "--planner-beta1", "0.05",
                                   "--planner-mhe-residual-weights", "paper"])
    )
    assert (c.planner.lambda_d, c.planner.beta1) == (10.0, 0.05)
    params = TrackerCore(c)._params_for((1, 2), {1: 40.0, 2: 45.0})
    assert (params.lambda_d, params.beta1, params.beta2, params.lambda_u, params.lambda_n) == (
        10.0, 0.05, 0.002, 5.0, 40.0,
    )
    assert params.mhe_residual_weights == "paper"
    with pytest.raises(ConfigError, match="lambda_d"):
        config_from_args(build_parser().parse_args(["run", "--planner-lambda-d", "0"]))
    with pytest.raises(ConfigError, match="mhe_residual_weights"):
        config_from_args(build_parser().parse_args(["run", "--planner-mhe-residual-weights", "white"]))
    # noise weighting divides by the noise: a zero sigma is a config error, not a start-up crash
    with pytest.raises(ConfigError, match="sigma_euler_deg > 0"):
        config_from_args(build_parser().parse_args(["run", "--planner-sigma-euler-deg", "0"]))
    flat = config_from_args(build_parser().parse_args(
        ["run", "--planner-sigma-euler-deg", "0", "--planner-mhe-residual-weights", "paper"]))
    assert TrackerCore(flat)._params_for((1, 2), {1: 40.0, 2: 45.0}).angle_residual_weight == 1.0


def test_example_config_for_real_aircraft_loads() -> None:
    """examples/gcs.toml, the README's configuration for two real aircraft, is valid and says what it
    promises: signing required, operator engagement, two aircraft at configured altitudes."""
    c = load_config(Path(__file__).resolve().parents[2] / "examples" / "gcs.toml")
    assert c.link.signing_required
    assert c.link.signing_enabled
    assert c.engagement.auto_engage is False
    assert c.engagement.sysids == (1, 2)
    assert c.planner.altitudes_m == (40.0, 45.0)
