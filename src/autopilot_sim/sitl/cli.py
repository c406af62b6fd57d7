"""``autopilot-sitl`` (``python -m autopilot_sim.sitl``): a team of ArduPlane SITL aircraft and their world.

Starts the payload (target, cameras, truth log), N SITL aircraft (:class:`SitlTeam`) with SERIAL0 to
the daemon, takes them off into a loiter at their altitudes, then starts the target (after
``--target-start-s`` of warm-up) and the cameras, and runs until ``--duration`` simulated seconds after
the hand-over or SIGINT/SIGTERM; every SITL process is stopped by pid on the way out (and dies with
this process if it is killed). It prints one line when the team is handed over::

    autopilot-sitl: handed over at t=41.3 s: aircraft 1 pid 1234 (instance 17), aircraft 2 pid 1236 ...

Exit status: 0 on a normal end, 2 on bad flags, 1 when SITL cannot be started or a step times out.

Example::

    autopilot-sitl --sitl-binary ~/ardupilot/build/sitl/bin/arduplane --gcs 127.0.0.1:14550 \\
        --speedup 5 --wind-speed 3 --target constant-velocity --truth-log run/truth.jsonl
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from autopilot_sim.config import TargetConfig, wind_from_speed_direction
from autopilot_sim.errors import AutopilotSimError, SitlError
from autopilot_sim.mavlink.geo import Origin
from autopilot_sim.sitl.launcher import (
    SITL_DEFAULT_ORIGIN,
    SitlAircraftConfig,
    SitlTeam,
    SitlTeamConfig,
    find_sitl_binary,
    find_sitl_defaults,
)
from autopilot_sim.sitl.measured import (
    SITL_AIRSPEED_CRUISE_MPS,
    SITL_AIRSPEED_MIN_MPS,
    SITL_ROLL_TIME_CONSTANT_S,
)
from autopilot_sim.sitl.mqtt_cameras import MqttBroker
from autopilot_sim.sitl.payload import DETECTION_TRANSPORTS, Payload, PayloadConfig
from mavlink_io import AddressError, parse_address

__all__ = ["build_parser", "main"]

_log = logging.getLogger("autopilot_sim.sitl.cli")



def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(p) for p in text.replace(" ", "").split(",") if p)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: not numbers: {text!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what}: need finite comma-separated numbers, got {text!r}")
    return values


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        return name.strip().upper(), float(value) if sep else math.nan
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param wants NAME=VALUE, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="autopilot-sitl",
        description="A team of ArduPlane SITL aircraft with their payload (target, cameras, truth log).",
    )
    g = p.add_argument_group("SITL")
    g.add_argument("--sitl-binary", help="the arduplane SITL binary (default: $ARDUPLANE_SITL)")
    g.add_argument("--sitl-defaults", help="plane.parm (default: next to the binary)")
    g.add_argument("--aircraft", type=int, default=2, metavar="N", help="number of aircraft (sysids 1..N)")
    g.add_argument("--altitudes", default="40,45", metavar="H1,H2,...", help="loiter altitudes [m]")
    g.add_argument("--speedup", type=float, default=1.0, help="SITL --speedup (sim s per wall s)")
    g.add_argument("--run-dir", type=Path, default=Path("sitl-run"), help="working directories go here")
    g.add_argument("--origin", default=None, metavar="LAT,LON,ALT", help="home of aircraft 1 (deg, deg, m)")
    g.add_argument("--home-spacing-m", type=float, default=50.0, help="homes this far apart to the East [m]")
    g.add_argument("--airspeed-cruise", type=float, default=SITL_AIRSPEED_CRUISE_MPS,
                   help="AIRSPEED_CRUISE [m/s]")
    g.add_argument("--airspeed-min", type=float, default=SITL_AIRSPEED_MIN_MPS, help="AIRSPEED_MIN")
    g.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="extra SITL parameter (repeatable)")
    g.add_argument("--step-timeout-scale", type=float, default=1.0, help="scale the take-off step bounds")
    g.add_argument("--keep-logs", action="store_true", help="keep the SITL dataflash logs")
    g = p.add_argument_group("wind")
    g.add_argument("--wind-speed", type=float, default=0.0, metavar="MPS", help="SIM_WIND_SPD [m/s]")
    g.add_argument("--wind-from-deg", type=float, default=0.0, metavar="DEG",
                   help="SIM_WIND_DIR: direction the wind blows FROM, clockwise from North [deg]")
    g = p.add_argument_group("target and cameras")
    g.add_argument("--target", choices=["constant-velocity", "evasive", "replay", "casual"],
                   default="constant-velocity")
    g.add_argument("--target-speed", type=float, default=7.5, metavar="MPS")
    g.add_argument("--target-heading-deg", type=float, default=90.0, metavar="DEG")
    g.add_argument("--target-log", type=Path, metavar="PATH", help="CSV/GPX drive for --target replay")
    g.add_argument("--target-start-s", type=float, default=30.0, metavar="S",
                   help="the target waits at rest this long after the hand-over [s]")
    g.add_argument("--target-position", default="0,0", metavar="N,E", help="target start, NED [m]")
    g.add_argument("--target-sysid", type=int, default=50)
    g.add_argument("--camera-rate", type=float, default=5.0, metavar="HZ")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--truth-log", type=Path, metavar="PATH")
    g.add_argument("--detections", choices=DETECTION_TRANSPORTS, default="mavlink",
                   help="how the cameras deliver: CAMERA_TRACKING_GEO_STATUS from compid 100, or JSON on "
                        "the MQTT broker's <prefix>/detections (docs/MQTT.md)")
    g.add_argument("--mqtt-broker", default="127.0.0.1:1883", metavar="HOST:PORT",
                   help="the broker for --detections mqtt")
    g.add_argument("--mqtt-topic-prefix", default="gcs", metavar="PREFIX",
                   help="the daemon's mqtt.topic_prefix")
    g = p.add_argument_group("run")
    g.add_argument("--gcs", default="127.0.0.1:14550", metavar="HOST:PORT", help="the daemon's address")
    g.add_argument("--duration", type=float, metavar="S", help="simulated seconds after the hand-over")
    g.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


@dataclasses.dataclass(frozen=True, slots=True)
class _Run:
    team: SitlTeamConfig
    payload: PayloadConfig
    target: TargetConfig
    warmup_s: float
    duration_s: float | None
    keep_logs: bool


def _config(args: argparse.Namespace) -> _Run:
    try:
        gcs = parse_address(args.gcs)
    except AddressError as exc:
        raise SitlError(f"--gcs: {exc}") from exc
    binary = find_sitl_binary(args.sitl_binary)
    defaults = find_sitl_defaults(binary, args.sitl_defaults)
    alts = _floats(args.altitudes, "--altitudes")
    if args.aircraft < 1:
        raise SitlError("--aircraft must be >= 1")
    aircraft = tuple(
        SitlAircraftConfig(i + 1, alts[i] if i < len(alts) else alts[-1] + 5.0 * (i - len(alts) + 1),
                           east_m=args.home_spacing_m * i)
        for i in range(args.aircraft)
    )
    origin = SITL_DEFAULT_ORIGIN
    if args.origin is not None:
        lat, lon, alt = _floats(args.origin, "--origin")[:3]
        origin = Origin(lat, lon, alt)
    for name, value in args.param:
        if not math.isfinite(value):
            raise SitlError(f"--param {name}: needs NAME=VALUE")
    team = SitlTeamConfig(
        binary=binary, defaults=defaults, aircraft=aircraft, gcs=gcs, run_dir=args.run_dir, origin=origin,
        speedup=args.speedup, airspeed_cruise_mps=args.airspeed_cruise, airspeed_min_mps=args.airspeed_min,
        wind_speed_mps=args.wind_speed, wind_from_deg=args.wind_from_deg, params=tuple(args.param),
        step_timeout_scale=args.step_timeout_scale,
    )  # fmt: skip
    tn, te = _floats(args.target_position, "--target-position")[:2]
    target = TargetConfig(
        behaviour=args.target, north_m=tn, east_m=te, speed_mps=args.target_speed,
        heading_deg=args.target_heading_deg, start_time_s=0.0, log_path=args.target_log,
        sysid=args.target_sysid,
    )  # fmt: skip
    wind = wind_from_speed_direction(args.wind_speed, args.wind_from_deg).steady_ned_mps
    mqtt = None
    if args.detections == "mqtt":
        try:
            host, port = parse_address(args.mqtt_broker)
        except AddressError as exc:
            raise SitlError(f"--mqtt-broker: {exc}") from exc
        mqtt = MqttBroker(host=host, port=port, topic_prefix=args.mqtt_topic_prefix)
    payload = PayloadConfig(
        sysids=tuple(a.sysid for a in aircraft), origin=origin, gcs=gcs,
        target=dataclasses.replace(target, behaviour="constant-velocity", speed_mps=0.0, log_path=None),
        speedup=args.speedup, camera_rate_hz=args.camera_rate, seed=args.seed, truth_log=args.truth_log,
        wind_ned_mps=wind, roll_time_constant_s=SITL_ROLL_TIME_CONSTANT_S, send_detections=False,
        detections_via=args.detections, mqtt=mqtt,
    )  # fmt: skip
    return _Run(team, payload, target, args.target_start_s, args.duration, args.keep_logs)


async def _run(run: _Run) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with Payload(run.payload) as payload:
        team = SitlTeam(run.team, payload.serial1_addresses)
        try:
            started = asyncio.ensure_future(team.__aenter__())
            waiter = asyncio.ensure_future(stop.wait())
            done, _ = await asyncio.wait({started, waiter}, return_when=asyncio.FIRST_COMPLETED)
            if started not in done:
                started.cancel()
                return 0
            waiter.cancel()
            started.result()
            t0 = payload.reference_time_s() or 0.0
            payload.restart_target(dataclasses.replace(run.target, start_time_s=t0 + run.warmup_s))
            payload.send_detections = True
            crafts = ", ".join(f"aircraft {a.sysid} pid {a.pid} (instance {a.instance})"
                               for a in team.aircraft.values())
            print(f"autopilot-sitl: handed over at t={t0:.1f} s: {crafts}", flush=True)
            while not stop.is_set():
                now = payload.reference_time_s() or 0.0
                if run.duration_s is not None and now - t0 >= run.duration_s:
                    break
                try:
                    async with asyncio.timeout(0.2):
                        await stop.wait()
                except TimeoutError:
                    pass
            _log.info("stopping at t=%.1f s: %d detections sent", payload.reference_time_s() or 0.0,
                      payload.detections_sent)
        finally:
            team.stop()
            if not run.keep_logs:
                team.remove_logs()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (``autopilot-sitl``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    try:
        run = _config(args)
    except (AutopilotSimError, ValueError, argparse.ArgumentTypeError) as exc:
        parser.error(str(exc))
    t0 = time.monotonic()
    try:
        return asyncio.run(_run(run))
    except SitlError as exc:
        print(f"autopilot-sitl: {exc} ({time.monotonic() - t0:.0f} s after start)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # pragma: no cover
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
