"""Running one case on ArduPlane SITL: ``gcs run`` and ``autopilot-sitl`` as separate processes.

Like :func:`experiments.runner.run_case` with the emulator swapped for the SITL team and its payload
(``python -m autopilot_sim.sitl``): the daemon is configured as for the emulator plus the SITL
aircraft model and the speed-up's timing (:func:`experiments.sitl.gcs_overrides_for_sitl`); the
team takes off, is handed over at a reference time ``t_h`` that the launcher prints, and the case's
warm-up and steady state follow from there, so the metrics window is shifted by ``t_h``
(:attr:`RunRecord.window_offset_s`). SITL is not lockstepped: it runs free at ``--speedup``.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
import time
from pathlib import Path

from experiments.commands import CasePaths, daemon_argv, daemon_config, default_target_log, to_toml
from experiments.errors import ProcessExitError, ProcessTimeoutError
from experiments.processes import ProgramSpec, resolve_program, running
from experiments.runner import (
    PLANNER_READY_MARKERS,
    POLL_S,
    ProgressCallback,
    RunRecord,
    TruthClock,
    wait_for_daemon_port,
    wait_for_marker,
    write_commands,
)
from experiments.scenarios import CaseSpec, RunOptions
from experiments.sitl import gcs_overrides_for_sitl

__all__ = ["run_case_sitl", "sitl_daemon_config", "sitl_payload_argv"]

_HANDOVER = re.compile(rb"handed over at t=([0-9.]+) s")


def sitl_daemon_config(
    case: CaseSpec, options: RunOptions, seed: int, paths: CasePaths, gcs_port: int
) -> dict[str, dict[str, object]]:
    """The daemon's configuration for one SITL run (the emulator's, with the SITL model and timing)."""
    config: dict[str, dict[str, object]] = {k: dict(v) for k, v in daemon_config(
        case, options, seed, paths, gcs_port).items()}
    overrides = gcs_overrides_for_sitl(
        options.sitl_speedup, tuple(options.altitudes_m), options.sitl_roll_limit
    )
    for section, values in overrides.items():
        config.setdefault(section, {}).update(
            {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
        )
    return config


def sitl_payload_argv(
    program: list[str], case: CaseSpec, options: RunOptions, seed: int, paths: CasePaths, gcs_port: int
) -> list[str]:
    """argv of ``autopilot-sitl`` for one run."""
    wn, we, _ = case.wind_ned_mps
    speed = math.hypot(wn, we)
    from_deg = (math.degrees(math.atan2(we, wn)) + 180.0) % 360.0 if speed > 0 else 0.0
    if case.scenario == "const_vel":
        target = ["--target", "constant-velocity", "--target-speed", f"{options.target_speed_mps:g}",
                  "--target-heading-deg", "90"]
    elif case.scenario == "evasive":
        target = ["--target", "evasive"]
    else:
        log = options.target_log if options.target_log is not None else default_target_log()
        target = ["--target", "replay", "--target-log", str(log)]
    argv = [
        *program,
        "--aircraft", str(options.n_aircraft),
        "--altitudes", ",".join(f"{h:g}" for h in options.altitudes_m),
        "--speedup", f"{options.sitl_speedup:g}",
        "--run-dir", str(paths.folder / "sitl"),
        f"--wind-speed={speed:.6f}", f"--wind-from-deg={from_deg:.6f}",
        *target,
        "--target-start-s", f"{options.warmup_s:g}",
        "--seed", str(seed),
        "--truth-log", str(paths.truth_log),
        "--gcs", f"127.0.0.1:{gcs_port}",
        "--duration", f"{options.sim_duration_s:g}",
        "--log-level", "WARNING",
    ]  # fmt: skip
    if options.sitl_binary is not None:
        argv += ["--sitl-binary", str(options.sitl_binary)]
    return argv


def _handover_s(path: Path) -> float | None:
    with contextlib.suppress(FileNotFoundError):
        m = _HANDOVER.search(path.read_bytes())
        if m is not None:
            return float(m.group(1))
    return None


def _prepare(
    case: CaseSpec, seed: int, options: RunOptions, folder: Path, daemon_program: tuple[str, ...] | None
) -> tuple[CasePaths, list[str]]:
    """Folder, daemon config file (listening on port 0) and its command line (synchronous file work)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = CasePaths(folder)
    for stale in (paths.truth_log, paths.run_log, paths.stdout("autopilot-sitl")):
        stale.unlink(missing_ok=True)
    config = sitl_daemon_config(case, options, seed, paths, 0)
    paths.daemon_config.write_text(to_toml(config), encoding="utf-8")
    program = list(daemon_program or resolve_program("gcs", "gcs.cli"))
    return paths, daemon_argv(program, paths.daemon_config, options)


async def run_case_sitl(
    case: CaseSpec,
    seed: int,
    options: RunOptions,
    folder: Path,
    daemon_program: tuple[str, ...] | None = None,
    progress: ProgressCallback | None = None,
) -> RunRecord:
    """Run one case on a SITL team to the end of its simulated duration after the hand-over."""
    paths, d_argv = _prepare(case, seed, options, folder, daemon_program)
    start = time.monotonic()
    deadline = start + options.case_timeout_s
    clock = TruthClock(paths.truth_log)
    daemon_spec = ProgramSpec("gcs", tuple(d_argv), paths.stderr("gcs"), paths.stdout("gcs"))
    handover: float | None = None
    async with running(daemon_spec) as daemon:

        def alive() -> None:
            daemon.check_exit(expect_running=True)

        port = await wait_for_daemon_port(daemon_spec.stderr_path, min(60.0, options.case_timeout_s), alive)
        s_argv = sitl_payload_argv(
            resolve_program("autopilot-sitl", "autopilot_sim.sitl.cli"), case, options, seed, paths, port
        )
        write_commands(folder, d_argv, "SITL team and payload", s_argv, port)
        sitl_spec = ProgramSpec(
            "autopilot-sitl", tuple(s_argv), paths.stderr("autopilot-sitl"), paths.stdout("autopilot-sitl")
        )
        await wait_for_marker(daemon_spec.stderr_path, PLANNER_READY_MARKERS,
                              min(options.wait_planner_ready_s, options.case_timeout_s), alive)
        async with running(sitl_spec) as sitl:
            while True:
                with contextlib.suppress(ProcessTimeoutError):
                    await sitl.wait(POLL_S)
                t = clock.poll()
                if handover is None:
                    handover = _handover_s(sitl_spec.stdout_path)
                if progress is not None and handover is not None:
                    progress(max(0.0, t - handover))
                if sitl.returncode is not None:
                    break
                alive()
                if time.monotonic() > deadline:
                    raise ProcessTimeoutError(
                        f"{case.name} seed {seed}: not finished after {options.case_timeout_s:.0f} s wall",
                        "autopilot-sitl", sitl_spec.stderr_path,
                    )
            sitl.check_exit()
        daemon.check_exit()
    t = clock.poll()
    handover = handover if handover is not None else _handover_s(sitl_spec.stdout_path)
    if handover is None or t < handover + options.sim_duration_s - options.margin_s:
        raise ProcessExitError(
            f"{case.name} seed {seed}: the SITL run stopped at t = {t:.1f} s "
            f"(hand-over at {handover} s), before the window ended", "autopilot-sitl", sitl_spec.stderr_path,
        )
    await asyncio.sleep(0)
    return RunRecord(
        case=case, seed=seed, planner=options.planner, paths=paths, wall_time_s=time.monotonic() - start,
        sim_time_s=t - handover, emulator_argv=tuple(s_argv), daemon_argv=tuple(d_argv),
        window_offset_s=handover,
    )  # fmt: skip
