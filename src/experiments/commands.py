"""The only place that knows the emulator's and the daemon's command lines.

Everything else describes a run with :class:`~experiments.scenarios.CaseSpec` and
:class:`~experiments.scenarios.RunOptions`; these functions turn that into argv (and, for the
daemon, a TOML configuration file, whose keys are the documented ``[section] option`` names of
``gcs.config``, so the experiment configures the daemon exactly as a user would).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from experiments.errors import ScenarioError
from experiments.scenarios import CaseSpec, RunOptions

__all__ = [
    "CasePaths",
    "daemon_argv",
    "daemon_config",
    "default_target_log",
    "emulator_argv",
    "to_toml",
]

#: The emulator's world origin (INTERFACES.md s.1 default: Camp Roberts).
DEFAULT_ORIGIN = (35.7185, -120.7623, 250.0)


@dataclass(frozen=True, slots=True)
class CasePaths:
    """Files of one run, all in its folder."""

    folder: Path

    @property
    def truth_log(self) -> Path:
        return self.folder / "truth.jsonl"

    @property
    def run_log(self) -> Path:
        return self.folder / "run.jsonl"

    @property
    def daemon_config(self) -> Path:
        return self.folder / "gcs.toml"

    @property
    def tlog(self) -> Path:
        return self.folder / "gcs.tlog"

    def stderr(self, program: str) -> Path:
        return self.folder / f"{program}.stderr.txt"

    def stdout(self, program: str) -> Path:
        return self.folder / f"{program}.stdout.txt"


def default_target_log() -> Path:
    """The emulator's shipped recorded drive (a seeded casual-driver log, see scenarios)."""
    path = Path(str(resources.files("autopilot_sim").joinpath("target/data/casual_drive.csv")))
    if not path.is_file():
        raise ScenarioError(f"the emulator's shipped drive log {path} is missing; pass --target-log")
    return path


def emulator_roll_time_constant_s() -> float | None:
    """1/alpha_phi identified from the emulator's 6-DOF roll step response (autopilot_sim publishes it)."""
    try:
        from autopilot_sim.aircraft import ROLL_TIME_CONSTANT_S
    except ImportError:
        return None
    return float(ROLL_TIME_CONSTANT_S)


def _target_args(case: CaseSpec, options: RunOptions) -> list[str]:
    if case.scenario == "const_vel":
        return ["--target", "constant-velocity", "--target-speed", f"{options.target_speed_mps:g}",
                "--target-heading-deg", "90"]
    if case.scenario == "evasive":
        return ["--target", "evasive"]
    log = options.target_log if options.target_log is not None else default_target_log()
    return ["--target", "replay", "--target-log", str(log)]


def emulator_argv(
    program: list[str], case: CaseSpec, options: RunOptions, seed: int, paths: CasePaths, gcs_port: int
) -> list[str]:
    """argv of ``autopilot-sim`` for one run."""
    wn, we, wd = case.wind_ned_mps
    lat, lon, alt = DEFAULT_ORIGIN
    argv = [
        *program,
        "--aircraft", str(options.n_aircraft),
        f"--wind={wn:.6f},{we:.6f},{wd:.6f}",  # '=' because the value may start with '-'
        *_target_args(case, options),
        "--target-start-s", f"{options.warmup_s:g}",
        "--origin", f"{lat},{lon},{alt}",
        "--gcs", f"127.0.0.1:{gcs_port}",
        "--aircraft-port", "0",
        "--target-port", "0",
        "--seed", str(seed),
        "--airframe", options.airframe,
        "--altitudes", ",".join(f"{h:g}" for h in options.altitudes_m),
        "--duration", f"{options.sim_duration_s:g}",
        "--truth-log", str(paths.truth_log),
        "--rtf", "max" if options.real_time_factor is None else f"{options.real_time_factor:g}",
        "--log-level", "WARNING",
    ]
    if options.lockstep:
        argv.extend(["--lockstep", "--lockstep-acks"])
    argv.extend(options.emulator_extra_args)
    return argv


#: In lockstep the daemon acknowledges each tick, so the emulator holds the warm-up for it too; and
#: its wall-clock bounds, there for lost datagrams and silent aircraft, which loopback lockstep does not
#: have, are set wide: on a loaded host a bound that expires (a tick planned before a detection that
#: was on its way, a command retried, an aircraft declared lost) would make results depend on the host.
#: None of them costs time: each wait ends when what it waits for arrives.
_LOCKSTEP_LINK = {"lockstep_acks": True, "command_timeout_s": 5.0, "mode_confirm_timeout_s": 10.0,
                  "link_timeout_s": 10.0}
_LOCKSTEP_ENGAGEMENT = {"tick_wait_s": 1.0, "detection_wait_s": 0.5}


def daemon_config(
    case: CaseSpec, options: RunOptions, seed: int, paths: CasePaths, gcs_port: int,
    roll_time_constant_s: float | None = None,
) -> dict[str, dict[str, Any]]:
    """The daemon's configuration for one run (sections and options of gcs.config)."""
    # Altitudes as flown (emulator --altitudes): a fixed planner spec lets the daemon build (and the
    # compile cache keep) its planner before the first tick.
    planner: dict[str, Any] = {
        "kind": options.planner, "seed": seed, "altitudes_m": list(options.altitudes_m)
    }
    if roll_time_constant_s is None:
        roll_time_constant_s = emulator_roll_time_constant_s()
    if roll_time_constant_s is not None and math.isfinite(roll_time_constant_s) and roll_time_constant_s > 0:
        # the paper's alpha_phi is identified from the aircraft (paper_tables.json notes)
        planner["roll_bandwidth_per_s"] = 1.0 / roll_time_constant_s
    if options.lambda_d is not None:
        planner["lambda_d"] = options.lambda_d
    if options.mhe_residual_weights is not None:
        planner["mhe_residual_weights"] = options.mhe_residual_weights
    if options.first_order_policy is not None:
        planner["first_order_policy"] = options.first_order_policy
    if options.restart_rule is not None:
        planner["restart_rule"] = options.restart_rule
    lockstep = options.lockstep and options.autopilot == "emulator"
    return {
        "link": {"listen": [f"127.0.0.1:{gcs_port}"], **(_LOCKSTEP_LINK if lockstep else {})},
        "engagement": {
            "sysids": list(range(1, options.n_aircraft + 1)),
            "evasive_target": case.scenario == "evasive",
            **(_LOCKSTEP_ENGAGEMENT if lockstep else {}),
        },
        "planner": planner,
        # The paper never gives up: a step that does not converge reuses the previous plan's next
        # input (s.0.4). The daemon's product failsafe (disengage after a few failures in a row)
        # would end the experiment, so it is set out of reach here.
        "safety": {"max_consecutive_failures": 1_000_000},
        # INFO: the daemon's events (planner ready, engaging, mode confirmed) go to its stderr file
        "recorder": {"run_log": str(paths.run_log), "tlog": "", "log_level": "INFO"},
    }


def daemon_argv(program: list[str], config_path: Path, options: RunOptions) -> list[str]:
    """argv of ``gcs run`` for one run."""
    return [*program, "run", "--config", str(config_path), *options.daemon_extra_args]


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        if isinstance(value, float) and not math.isfinite(value):
            return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
        return repr(value)
    if isinstance(value, str | Path):
        return json.dumps(str(value))  # a JSON string is a valid TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def to_toml(sections: Mapping[str, Mapping[str, Any]]) -> str:
    """A TOML document of one level of tables (what gcs.config reads)."""
    out: list[str] = []
    for name, options in sections.items():
        out.append(f"[{name}]")
        out.extend(f"{key} = {_toml_value(v)}" for key, v in options.items())
        out.append("")
    return "\n".join(out)
