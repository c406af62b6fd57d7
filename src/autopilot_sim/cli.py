"""``autopilot-sim``: run the MAVLink fixed-wing emulator (N aircraft + cameras + ground target).

Flags are parsed here only; everything else takes a validated :class:`~autopilot_sim.config.EmulatorConfig`.
SIGINT / SIGTERM stop the run in order (sockets closed, truth log flushed). Exit status: 0 on a
normal end, 2 on bad flags or files, 1 when the emulator cannot start.

Examples::

    autopilot-sim                                   # 2 aircraft, SITL-like ports, real time
    autopilot-sim --wind 0,6,0 --target evasive --lockstep --rtf max --truth-log run/truth.jsonl
    autopilot-sim --aircraft-port 0 --target-port 0 --gcs 127.0.0.1:14551 --duration 60
    autopilot-sim --boot-offsets 0,37.2                 # aircraft 2 booted 37.2 s before aircraft 1
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from autopilot_sim.config import EmulatorConfig, NetworkConfig, TargetConfig, wind_from_speed_direction
from autopilot_sim.emulator import Emulator
from autopilot_sim.errors import AutopilotSimError, EmulatorStartError, InvalidConfigError
from autopilot_sim.mavlink.geo import DEFAULT_ORIGIN, Origin
from autopilot_sim.modes import Profile
from autopilot_sim.wind import WindConfig
from mavlink_io import AddressError, parse_address

__all__ = ["build_parser", "config_from_args", "main"]

_log = logging.getLogger("autopilot_sim.cli")


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = [p for p in text.replace(" ", "").split(",") if p]
    if len(parts) != n:
        raise argparse.ArgumentTypeError(f"{what} needs {n} comma-separated numbers, got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} has a non-numeric part: {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what} must be finite: {text!r}")
    return values


def _rtf(text: str) -> float | None:
    if text.lower() in ("max", "inf", "asap", "0"):
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"real-time factor must be a number or 'max', got {text!r}"
        ) from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"real-time factor must be positive, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="autopilot-sim",
        description="ArduPlane-like MAVLink emulator: N camera aircraft and a ground vehicle over UDP.",
    )
    p.add_argument("--aircraft", type=int, default=2, metavar="N", help="number of aircraft (sysids 1..N)")
    g = p.add_argument_group("wind")
    g.add_argument("--wind", metavar="N,E[,D]", help="air-mass velocity NED [m/s] (blowing towards)")
    g.add_argument("--wind-speed", type=float, metavar="MPS", help="wind speed [m/s] (with --wind-from-deg)")
    g.add_argument(
        "--wind-from-deg",
        type=float,
        default=0.0,
        metavar="DEG",
        help="direction the wind blows FROM, clockwise from North [deg]",
    )
    g.add_argument("--gusts", action=argparse.BooleanOptionalAction, default=False, help="Dryden gusts")
    g = p.add_argument_group("target")
    g.add_argument(
        "--target",
        choices=["constant-velocity", "evasive", "replay", "casual"],
        default="constant-velocity",
        help="ground-vehicle behaviour",
    )
    g.add_argument("--target-speed", type=float, default=7.5, metavar="MPS", help="constant-velocity speed")
    g.add_argument(
        "--target-heading-deg",
        type=float,
        default=90.0,
        metavar="DEG",
        help="constant-velocity course, clockwise from North (90 = East)",
    )
    g.add_argument("--target-velocity", metavar="N,E", help="constant-velocity velocity NED [m/s] instead")
    g.add_argument("--target-log", type=Path, metavar="PATH", help="CSV/GPX drive for --target replay")
    g.add_argument(
        "--target-start-s",
        type=float,
        default=30.0,
        metavar="S",
        help="the target waits at rest until then (warm-up) [s]",
    )
    g.add_argument("--target-position", metavar="N,E", default="0,0", help="target start, local NED [m]")
    g.add_argument("--target-sysid", type=int, default=50, help="MAVLink system id of the target")
    g = p.add_argument_group("network")
    g.add_argument("--host", default="127.0.0.1", help="local address to bind")
    g.add_argument(
        "--gcs",
        default="127.0.0.1:14550",
        metavar="HOST:PORT",
        help="where telemetry goes ('none': only to peers that write to us)",
    )
    g.add_argument(
        "--aircraft-port",
        type=int,
        default=14580,
        metavar="BASE",
        help="aircraft j binds BASE+j (0 = ephemeral)",
    )
    g.add_argument("--target-port", type=int, default=14590, help="target port (0 = ephemeral)")
    g.add_argument(
        "--signing-passphrase",
        metavar="TEXT",
        help="MAVLink 2 signing passphrase; unsigned input is then rejected",
    )
    g = p.add_argument_group("simulation")
    g.add_argument(
        "--origin",
        metavar="LAT,LON,ALT",
        default=f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},{DEFAULT_ORIGIN.alt_m}",
        help="world origin / home (deg, deg, m AMSL)",
    )
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--airframe", choices=["6dof", "kinematic"], default="6dof")
    g.add_argument("--profile", choices=[p.value for p in Profile], default="ardupilot")
    g.add_argument("--duration", type=float, metavar="S", help="simulated seconds to run (default: forever)")
    g.add_argument("--truth-log", type=Path, metavar="PATH", help="JSON Lines truth log")
    g.add_argument(
        "--rtf",
        "--real-time-factor",
        dest="rtf",
        type=_rtf,
        default=1.0,
        metavar="X|max",
        help="simulated seconds per wall second ('max' = as fast as possible)",
    )
    g.add_argument("--lockstep", action="store_true", help="hold each control tick for the GCS")
    g.add_argument("--lockstep-timeout", type=float, default=2.0, metavar="S", help="wall bound per tick")
    g.add_argument(
        "--lockstep-acks",
        action="store_true",
        help="with --lockstep: hold every tick, warm-up included, until the GCS acknowledges it "
        "(NAMED_VALUE_INT LOCKSTEP, docs/INTERFACES.md section 2): runs repeat at any host speed",
    )
    g.add_argument(
        "--rtf-unheld",
        dest="rtf_unheld",
        type=_rtf,
        default=None,
        metavar="X|max",
        help="with --lockstep: cap on the real-time factor until the GCS holds the clock (every aircraft "
        "GUIDED/OFFBOARD, an evasive target driven), so mode switches land on the same ticks at any "
        "host speed (default, or max: --rtf throughout)",
    )
    g.add_argument("--control-period", type=float, default=1.0, metavar="S", help="control tick Ts [s]")
    g.add_argument("--camera-rate", type=float, default=5.0, metavar="HZ", help="detection rate [Hz]")
    g.add_argument("--physics-rate", type=float, default=100.0, metavar="HZ")
    g.add_argument("--loiter-radius", type=float, default=60.0, metavar="M", help="WP_LOITER_RAD [m]")
    g.add_argument("--altitudes", default="40,45", metavar="H1,H2,...", help="aircraft altitudes [m]")
    g.add_argument(
        "--initial-mode",
        choices=["loiter", "guided"],
        default="loiter",
        help="start in the warm-up LOITER (default) or already in GUIDED (ArduPlane)",
    )
    g.add_argument(
        "--nav-noise",
        choices=["paper", "none"],
        default="paper",
        help="navigation-estimate error on the reported position/altitude/Euler angles, also used by "
        "the camera (paper eq. 5-6, Table 1 sigmas; default) or none (telemetry = truth)",
    )
    g.add_argument(
        "--nav-noise-tau-s",
        type=float,
        default=0.3,
        metavar="S",
        help="correlation time of the navigation error (first-order Gauss-Markov) [s]; 0 = white",
    )
    g.add_argument(
        "--boot-offsets",
        metavar="S1,S2,...",
        help="each aircraft's boot clock minus the world clock [s], one per aircraft, >= 0, whole ms "
        "(as if booted that long before the emulator started: every time_boot_ms it sends is on that "
        "clock); default: all 0 (one clock)",
    )
    g.add_argument(
        "--unix-time-at-start",
        type=float,
        default=None,
        metavar="S",
        help="GPS/UTC time at world time 0, for SYSTEM_TIME [s since the Unix epoch] "
        "(default 2026-01-01T00:00:00Z)",
    )
    g.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    """Validated config from parsed flags (raises InvalidConfigError / ArgumentTypeError)."""
    if args.wind is not None and args.wind_speed is not None:
        raise InvalidConfigError("give either --wind or --wind-speed/--wind-from-deg, not both")
    if args.wind is not None:
        parts = [p for p in args.wind.split(",") if p.strip()]
        w = _floats(args.wind, 3 if len(parts) == 3 else 2, "--wind")
        wind = WindConfig((w[0], w[1], w[2] if len(w) == 3 else 0.0), args.gusts)
    elif args.wind_speed is not None:
        if args.wind_speed < 0:
            raise InvalidConfigError("--wind-speed must be >= 0")
        wind = wind_from_speed_direction(args.wind_speed, args.wind_from_deg, args.gusts)
    else:
        wind = WindConfig(gusts=args.gusts)
    tn, te = _floats(args.target_position, 2, "--target-position")
    speed, heading = args.target_speed, args.target_heading_deg
    if args.target_velocity is not None:
        vn, ve = _floats(args.target_velocity, 2, "--target-velocity")
        speed, heading = math.hypot(vn, ve), math.degrees(math.atan2(ve, vn))
    if args.target == "replay" and args.target_log is None:
        raise InvalidConfigError("--target replay needs --target-log PATH")
    if args.target_log is not None and not args.target_log.is_file():
        raise InvalidConfigError(f"--target-log {args.target_log} does not exist or is not a file")
    target = TargetConfig(
        behaviour=args.target,
        north_m=tn,
        east_m=te,
        speed_mps=speed,
        heading_deg=heading,
        start_time_s=args.target_start_s,
        log_path=args.target_log,
        sysid=args.target_sysid,
    )
    try:
        gcs = None if args.gcs.lower() == "none" else parse_address(args.gcs)
    except AddressError as exc:
        raise InvalidConfigError(f"--gcs: {exc}") from exc
    network = NetworkConfig(args.host, args.aircraft_port, args.target_port, gcs)
    lat, lon, alt = _floats(args.origin, 3, "--origin")
    offsets: tuple[float, ...] = ()
    if args.boot_offsets is not None:
        offsets = _floats(args.boot_offsets, args.aircraft, "--boot-offsets")
    timing: dict[str, float] = {}
    if args.unix_time_at_start is not None:
        timing["unix_time_at_start_s"] = args.unix_time_at_start
    return EmulatorConfig(
        n_aircraft=args.aircraft,
        origin=Origin(lat, lon, alt),
        wind=wind,
        target=target,
        network=network,
        seed=args.seed,
        airframe=args.airframe,
        duration_s=args.duration,
        truth_log=args.truth_log,
        real_time_factor=args.rtf,
        lockstep=args.lockstep,
        lockstep_timeout_s=args.lockstep_timeout,
        lockstep_acks=args.lockstep_acks,
        unheld_real_time_factor=args.rtf_unheld,
        control_period_s=args.control_period,
        profile=Profile(args.profile),
        signing_passphrase=args.signing_passphrase,
        camera_rate_hz=args.camera_rate,
        physics_rate_hz=args.physics_rate,
        loiter_radius_m=args.loiter_radius,
        initial_mode=args.initial_mode,
        nav_noise=args.nav_noise,
        nav_noise_tau_s=args.nav_noise_tau_s,
        boot_offsets_s=offsets,
        **timing,
        altitudes_m=_floats(
            args.altitudes, len([p for p in args.altitudes.split(",") if p.strip()]), "--altitudes"
        ),
    )


async def _run(config: EmulatorConfig) -> int:
    emu = Emulator(config)
    try:
        await emu.start()
    except EmulatorStartError as exc:
        print(f"autopilot-sim: {exc}", file=sys.stderr)
        return 1
    loop = asyncio.get_running_loop()
    installed: list[signal.Signals] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, emu.request_stop)
            installed.append(sig)
        except (NotImplementedError, RuntimeError):  # pragma: no cover - non-Unix
            pass
    try:
        ports = ",".join(str(p) for _, p in emu.addresses)
        print(f"autopilot-sim: aircraft ports {ports}; target port {emu.target_address[1]}", flush=True)
        await emu.wait_finished()
    finally:
        await emu.stop()
        for sig in installed:
            loop.remove_signal_handler(sig)
    w = emu.world
    _log.info(
        "stopped at t=%.1f s: %d detections sent, %d lockstep timeouts",
        w.time_s,
        w.detections_sent,
        emu.lockstep_timeouts,
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (``autopilot-sim``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr
    )
    try:
        config = config_from_args(args)
    except (AutopilotSimError, argparse.ArgumentTypeError, ValueError) as exc:
        parser.error(str(exc))
    try:
        return asyncio.run(_run(config))
    except KeyboardInterrupt:  # pragma: no cover - a second Ctrl-C during shutdown
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
