"""Launcher of a team of ArduPlane SITL aircraft: start, take off, loiter, hand over, stop.

Each aircraft is one ``arduplane`` process (ArduPilot's software-in-the-loop build with its built-in
``plane`` airframe) with its own working directory (``eeprom.bin``, ``logs/``), instance number
(``-I``: every SITL port shifted by 10 per instance; chosen free), ``--sysid`` (parameter
MAV_SYSID), ``--home`` and a defaults file: the airframe's ``plane.parm`` plus the run's own
parameters written next to it (take-off altitude, airspeeds, simulated wind, stream rates of the
side ports). Its serial ports:

* SERIAL0 ``udpclient`` to the daemon (the GCS link, MAVLink 2);
* SERIAL1 ``udpclient`` to the payload (true pose for the cameras, see :mod:`autopilot_sim.sitl.payload`),
  or ``none``;
* SERIAL2 ``udpclient`` to this launcher (take-off commands; the tests also read the autopilot's
  own telemetry here).

Take-off (measured with this SITL build, docs/SITL.md): TKOFF_ALT = the aircraft's altitude, mode
TAKEOFF (13), arm (retried until the pre-arm checks pass, about 21 s after boot), LOITER (12) once
within ``climb_margin_m`` of the altitude, MAV_CMD_DO_CHANGE_ALTITUDE to it (LOITER holds the
altitude it is entered at and the climb overshoots), then wait until the altitude is within
``altitude_tolerance_m``. Every step has a wall-clock bound derived from its duration on the
vehicle's clock and the speed-up; a step that overruns raises :class:`SitlStepTimeoutError` naming
the aircraft, the step and what the autopilot last reported.

Processes are started with :func:`autopilot_sim.sitl.process.spawn_tied_to_parent` (they die with
the thread that started them) and stopped by pid.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import random
import shutil
import socket
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from autopilot_sim._validate import require, require_finite_fields
from autopilot_sim.errors import SitlError, SitlStepTimeoutError
from autopilot_sim.mavlink.geo import LocalGeodetic, Origin
from autopilot_sim.sitl.link import SitlLink
from autopilot_sim.sitl.process import spawn_tied_to_parent, stop_process
from mavlink_io import Address, UdpTransport, dialect

__all__ = [
    "ARDUPLANE_SITL_ENV",
    "MODE_GUIDED",
    "MODE_LOITER",
    "MODE_TAKEOFF",
    "SITL_DEFAULT_ORIGIN",
    "SitlAircraft",
    "SitlAircraftConfig",
    "SitlTeam",
    "SitlTeamConfig",
    "find_sitl_binary",
    "find_sitl_defaults",
]

_log = logging.getLogger("autopilot_sim.sitl")

#: environment variable naming the ``arduplane`` SITL binary.
ARDUPLANE_SITL_ENV = "ARDUPLANE_SITL"
MODE_LOITER = 12
MODE_TAKEOFF = 13
MODE_GUIDED = 15
_SITL_PORT_BASES_TCP = (5760, 5762, 5763)
_SITL_PORT_BASES_UDP = (5501,)
_MAX_INSTANCE = 200
#: ArduPilot's usual SITL home (CMAC, Canberra), where plane.parm's airframe is tested.
SITL_DEFAULT_ORIGIN = Origin(-35.363261, 149.165230, 584.0)


def find_sitl_binary(explicit: str | Path | None = None) -> Path:
    """The SITL binary: ``explicit`` if given, else ``$ARDUPLANE_SITL``; raises SitlError if neither
    names an executable file."""
    text = str(explicit) if explicit is not None else os.environ.get(ARDUPLANE_SITL_ENV, "")
    if not text:
        raise SitlError(f"no ArduPlane SITL binary: give --sitl-binary or set {ARDUPLANE_SITL_ENV}")
    path = Path(text).expanduser()
    if not path.is_file() or not os.access(path, os.X_OK):
        raise SitlError(f"ArduPlane SITL binary {path} is not an executable file")
    return path.resolve()


def find_sitl_defaults(binary: Path, explicit: str | Path | None = None) -> Path:
    """The airframe defaults file: ``explicit`` if given, else ``plane.parm`` next to the binary."""
    path = Path(explicit).expanduser() if explicit is not None else binary.with_name("plane.parm")
    if not path.is_file():
        raise SitlError(
            f"SITL defaults file {path} not found (give --sitl-defaults: ArduPilot's "
            "Tools/autotest/models/plane.parm)"
        )
    return path.resolve()


@dataclass(frozen=True, slots=True)
class SitlAircraftConfig:
    """One aircraft of the team.

    Attributes:
        sysid: MAV_SYSID.
        altitude_m: loiter altitude handed over, above home [m].
        north_m, east_m: home relative to the team's origin [m] (same ground altitude).
    """

    sysid: int
    altitude_m: float
    north_m: float = 0.0
    east_m: float = 0.0

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(1 <= self.sysid <= 250, "SITL sysid must be in 1..250")
        require(10.0 <= self.altitude_m <= 1000.0, "SITL altitude must be in [10, 1000] m")


@dataclass(frozen=True, slots=True)
class SitlTeamConfig:
    """A SITL team and how it is flown until the hand-over.

    Attributes:
        binary: the ``arduplane`` SITL executable.
        defaults: the airframe's defaults file (ArduPilot's plane.parm).
        aircraft: the aircraft (distinct sysids).
        gcs: where SERIAL0 sends (the daemon's listening address).
        run_dir: one working directory per aircraft is made under it (``plane<sysid>``).
        origin: home of an aircraft at (0, 0); the homes' ground altitude.
        home_yaw_deg: heading of every aircraft on the ground (the take-off run) [deg].
        speedup: SITL's ``--speedup`` (simulated seconds per wall second).
        airspeed_cruise_mps, airspeed_min_mps: AIRSPEED_CRUISE and AIRSPEED_MIN [m/s]
            (None: plane.parm's 22 and 10).
        wind_speed_mps, wind_from_deg: SIM_WIND_SPD [m/s] and SIM_WIND_DIR (the direction the wind
            blows FROM, clockwise from North [deg]); no turbulence.
        params: further parameters (name, value) for the defaults file.
        climb_margin_m: switch from TAKEOFF to LOITER this far below the altitude [m].
        altitude_tolerance_m: hand over when the altitude is this close [m].
        step_timeout_scale: multiplies every step's wall-clock bound (slow or loaded hosts).
        wipe: start from a wiped EEPROM (``-w``).
    """

    binary: Path
    defaults: Path
    aircraft: tuple[SitlAircraftConfig, ...]
    gcs: Address
    run_dir: Path
    origin: Origin = field(default_factory=lambda: SITL_DEFAULT_ORIGIN)
    home_yaw_deg: float = 0.0
    speedup: float = 1.0
    airspeed_cruise_mps: float | None = None
    airspeed_min_mps: float | None = None
    wind_speed_mps: float = 0.0
    wind_from_deg: float = 0.0
    params: tuple[tuple[str, float], ...] = ()
    climb_margin_m: float = 5.0
    altitude_tolerance_m: float = 4.0
    step_timeout_scale: float = 1.0
    wipe: bool = True

    def __post_init__(self) -> None:
        require(len(self.aircraft) >= 1, "a SITL team needs at least one aircraft")
        sysids = [a.sysid for a in self.aircraft]
        require(len(set(sysids)) == len(sysids), "SITL aircraft sysids must be distinct")
        require(0.1 <= self.speedup <= 100.0, "SITL speedup must be in [0.1, 100]")
        require(0.0 <= self.wind_speed_mps <= 20.0, "SITL wind speed must be in [0, 20] m/s")
        require(math.isfinite(self.wind_from_deg), "SITL wind direction must be finite")
        require(self.climb_margin_m >= 0.0 and self.altitude_tolerance_m > 0.0, "bad altitude margins")
        require(self.step_timeout_scale > 0.0, "step_timeout_scale must be positive")
        for name, value in self.params:
            require(name.isidentifier() and name.upper() == name, f"bad parameter name {name!r}")
            require(math.isfinite(value), f"parameter {name} must be finite")

    def parameters(self, aircraft: SitlAircraftConfig) -> dict[str, float]:
        """The run's parameters of one aircraft (written after plane.parm, so they win)."""
        p: dict[str, float] = {
            "TKOFF_ALT": aircraft.altitude_m,
            "SIM_WIND_SPD": self.wind_speed_mps,
            "SIM_WIND_DIR": self.wind_from_deg % 360.0,
            "SIM_WIND_TURB": 0.0,
            "SERIAL1_PROTOCOL": 2.0,
            "SERIAL2_PROTOCOL": 2.0,
        }
        # side ports: nothing streamed unless asked for with SET_MESSAGE_INTERVAL
        for port in (2, 3):
            for stream in ("RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2",
                           "EXTRA3", "PARAMS", "ADSB"):
                p[f"MAV{port}_{stream}"] = 0.0
        if self.airspeed_cruise_mps is not None:
            p["AIRSPEED_CRUISE"] = self.airspeed_cruise_mps
        if self.airspeed_min_mps is not None:
            p["AIRSPEED_MIN"] = self.airspeed_min_mps
        p.update(dict(self.params))
        return p

    def home(self, aircraft: SitlAircraftConfig) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], alt AMSL [m]) of one aircraft's home."""
        return LocalGeodetic(self.origin).to_geodetic(aircraft.north_m, aircraft.east_m, 0.0)


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def _instance_free(instance: int) -> bool:
    return all(_port_free(b + 10 * instance, socket.SOCK_STREAM) for b in _SITL_PORT_BASES_TCP) and all(
        _port_free(b + 10 * instance, socket.SOCK_DGRAM) for b in _SITL_PORT_BASES_UDP
    )


def _free_instances(n: int, taken: set[int], rng: random.Random) -> list[int]:
    """``n`` instance numbers whose SITL ports are free now (random start: concurrent launchers)."""
    out: list[int] = []
    start = rng.randrange(1, _MAX_INSTANCE)
    for k in range(_MAX_INSTANCE):
        i = 1 + (start + k) % (_MAX_INSTANCE - 1)
        if i not in taken and _instance_free(i):
            out.append(i)
            if len(out) == n:
                return out
    raise SitlError("no free SITL instance numbers (ports 5501/5760 + 10 I all taken)")


@dataclass(slots=True)
class SitlAircraft:
    """One running SITL aircraft: its process, instance, working directory and launcher link."""

    config: SitlAircraftConfig
    instance: int
    workdir: Path
    process: subprocess.Popen[bytes]
    link: SitlLink
    payload: Address | None
    output_path: Path
    _output: IO[bytes] | None = None
    _rx: asyncio.Task[None] | None = None
    restarts: int = 0
    handed_over: bool = False
    log_lines: list[str] = field(default_factory=list)

    @property
    def sysid(self) -> int:
        return self.config.sysid

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def describe(self) -> str:
        hb, pos = self.link.heartbeat, self.link.position
        mode = "none" if hb is None else str(hb.custom_mode)
        armed = "?" if hb is None else ("armed" if hb.armed else "disarmed")
        alt = "?" if pos is None else f"{pos.relative_alt_m:.1f} m"
        texts = "; ".join(self.link.statustexts) or "none"
        status = "running" if self.alive() else f"exited with {self.process.returncode}"
        return (
            f"process {status}, mode {mode}, {armed}, altitude {alt}, last messages: {texts}; "
            f"SITL output in {self.output_path}"
        )


class SitlTeam:
    """Start, take off and stop a team of ArduPlane SITL aircraft (see module docstring).

    Use ``async with SitlTeam(config, payload_addresses) as team: ...`` (started and handed over on
    entry, stopped on exit) or :meth:`start` / :meth:`take_off` / :meth:`stop`.

    Args:
        config: the team.
        payload: SERIAL1 destination per sysid (the payload's sockets); missing = no SERIAL1.
    """

    def __init__(self, config: SitlTeamConfig, payload: Mapping[int, Address] | None = None) -> None:
        self.config = config
        self.payload = dict(payload or {})
        self.aircraft: dict[int, SitlAircraft] = {}
        self._rng = random.Random()
        # GPS time of SITL = --start-time (whole seconds) + its boot clock, which runs at the
        # speed-up: an instance (re)started d wall seconds after the team must start S d "GPS seconds"
        # later, or the daemon's GPS-time clock offsets are off by (S - 1) d (docs/SITL.md, "clocks")
        self._wall0 = time.time()
        self._epoch0 = int(self._wall0)

    async def __aenter__(self) -> SitlTeam:
        try:
            await self.start()
            await self.take_off()
        except BaseException:
            self.stop()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.stop()

    # -- processes ---------------------------------------------------------------------------------
    def _argv(self, ac: SitlAircraftConfig, instance: int, control: Address, wipe: bool) -> list[str]:
        cfg = self.config
        lat, lon, alt = cfg.home(ac)
        extra = self._write_params(ac)
        payload = self.payload.get(ac.sysid)
        argv = [
            str(cfg.binary),
            "--model", "plane",
            "--speedup", f"{cfg.speedup:g}",
            "-I", str(instance),
            "--sysid", str(ac.sysid),
            "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},{cfg.home_yaw_deg % 360.0:.1f}",
            "--defaults", f"{cfg.defaults},{extra}",
            "--serial0", f"udpclient:{cfg.gcs[0]}:{cfg.gcs[1]}",
            "--serial1", "none" if payload is None else f"udpclient:{payload[0]}:{payload[1]}",
            "--serial2", f"udpclient:{control[0]}:{control[1]}",
            "--start-time", str(self._epoch0 + round(cfg.speedup * (time.time() - self._wall0))),
        ]  # fmt: skip
        if wipe:
            argv.append("-w")
        return argv

    def _workdir(self, ac: SitlAircraftConfig) -> Path:
        return (self.config.run_dir / f"plane{ac.sysid}").resolve()

    def _write_params(self, ac: SitlAircraftConfig) -> Path:
        wd = self._workdir(ac)
        wd.mkdir(parents=True, exist_ok=True)
        path = wd / "run.parm"
        lines = [f"{k} {v:.6g}" for k, v in self.config.parameters(ac).items()]
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return path

    async def _spawn(self, ac: SitlAircraftConfig, instance: int, wipe: bool) -> SitlAircraft:
        return (await self._spawn_all([(ac, instance)], wipe))[0]

    async def _spawn_all(self, which: list[tuple[SitlAircraftConfig, int]], wipe: bool) -> list[SitlAircraft]:
        """Prepare every aircraft first (sockets, files), then start the processes back to back: at a
        speed-up S, two boot clocks started d apart differ by S d, which GPS time does not show
        (docs/SITL.md)."""
        prepared = []
        for ac, instance in which:
            wd = self._workdir(ac)
            wd.mkdir(parents=True, exist_ok=True)
            transport = await UdpTransport.open(("127.0.0.1", 0))
            output_path = wd / "sitl.out"
            argv = self._argv(ac, instance, transport.local_address, wipe)
            prepared.append((ac, instance, wd, transport, output_path, output_path.open("ab"), argv))
        crafts: list[SitlAircraft] = []
        for ac, instance, wd, transport, output_path, out, argv in prepared:
            try:
                proc = spawn_tied_to_parent(argv, wd, out)
            except OSError as exc:
                for _, _, _, t, _, o, _ in prepared[len(crafts):]:
                    o.close()
                    t.close()
                what = f"SITL aircraft {ac.sysid}: cannot start {self.config.binary}: {exc}"
                raise SitlError(what) from exc
            link = SitlLink(transport, ac.sysid)
            craft = SitlAircraft(ac, instance, wd, proc, link, self.payload.get(ac.sysid), output_path, out)
            craft._rx = asyncio.get_running_loop().create_task(
                link.receive_forever(), name=f"sitl-{ac.sysid}-rx"
            )
            crafts.append(craft)
            self.aircraft[ac.sysid] = craft
        for c in crafts:
            _log.info("SITL aircraft %d: pid %d, instance %d, in %s", c.sysid, c.pid, c.instance, c.workdir)
        return crafts

    async def start(self) -> None:
        """Start every aircraft's process and wait for its first HEARTBEAT."""
        taken = {a.instance for a in self.aircraft.values()}
        instances = _free_instances(len(self.config.aircraft), taken, self._rng)
        await self._spawn_all(list(zip(self.config.aircraft, instances, strict=True)), self.config.wipe)
        await asyncio.gather(*(self._await_boot(a) for a in self.aircraft.values()))

    async def _await_boot(self, craft: SitlAircraft) -> None:
        await self._step(craft, "boot (first HEARTBEAT)", 20.0, lambda: craft.link.heartbeat is not None,
                         wall_floor_s=30.0)

    def _bound_s(self, vehicle_s: float, wall_floor_s: float = 15.0) -> float:
        cfg = self.config
        return cfg.step_timeout_scale * (wall_floor_s + 3.0 * vehicle_s / cfg.speedup)

    async def _step(
        self,
        craft: SitlAircraft,
        step: str,
        vehicle_s: float,
        condition: object,
        wall_floor_s: float = 15.0,
    ) -> None:
        bound = self._bound_s(vehicle_s, wall_floor_s)

        def done() -> bool:
            if not craft.alive():
                raise SitlError(f"SITL aircraft {craft.sysid}: died during step '{step}': {craft.describe()}")
            return bool(condition())  # type: ignore[operator]

        if not await craft.link.wait_until(done, bound):
            raise SitlStepTimeoutError(
                f"SITL aircraft {craft.sysid} (instance {craft.instance}): step '{step}' timed out after "
                f"{bound:.0f} s wall: {craft.describe()}"
            )

    # -- take-off ----------------------------------------------------------------------------------
    async def take_off(self, sysids: Sequence[int] | None = None) -> None:
        """Take every (or the given) aircraft off and into a loiter at its altitude, in parallel."""
        crafts = [self.aircraft[s] for s in (sysids or list(self.aircraft))]
        await asyncio.gather(*(self._take_off(c) for c in crafts))

    async def _set_mode(self, craft: SitlAircraft, mode: int, name: str) -> None:
        link = craft.link

        async def request() -> None:
            while True:
                flag = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                await link.command(dialect.MAV_CMD_DO_SET_MODE, (flag, mode), timeout_s=1.0, retries=0)
                await asyncio.sleep(0.5)

        task = asyncio.get_running_loop().create_task(request(), name=f"sitl-{craft.sysid}-mode")
        try:
            await self._step(craft, f"mode {name} ({mode}) confirmed by HEARTBEAT", 10.0,
                             lambda: (hb := link.heartbeat) is not None and hb.custom_mode == mode)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _take_off(self, craft: SitlAircraft) -> None:
        cfg, link, alt = self.config, craft.link, craft.config.altitude_m
        craft.handed_over = False
        await link.wait_until(lambda: link.peer is not None, self._bound_s(5.0))
        await link.request_interval(dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 4.0)
        await self._step(craft, "position (GLOBAL_POSITION_INT)", 30.0, lambda: link.position is not None)
        # ArduPlane sets INITIAL_MODE when its start-up ends (about 2 s), over any earlier mode change,
        # and arming is refused until the pre-arm checks pass (about 21 s): ask for TAKEOFF and then
        # for arming, again and again, until a HEARTBEAT reports both.
        def in_takeoff() -> bool:
            return (hb := link.heartbeat) is not None and hb.custom_mode == MODE_TAKEOFF

        async def arm() -> None:
            while True:
                if not in_takeoff():
                    await link.command(dialect.MAV_CMD_DO_SET_MODE,
                                       (dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_TAKEOFF),
                                       timeout_s=1.0, retries=0)
                else:
                    await link.command(dialect.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout_s=1.0, retries=0)
                await asyncio.sleep(1.0 / max(1.0, cfg.speedup))

        task = asyncio.get_running_loop().create_task(arm(), name=f"sitl-{craft.sysid}-arm")
        try:
            await self._step(craft, "TAKEOFF mode and arm (pre-arm checks)", 90.0,
                             lambda: in_takeoff() and (hb := link.heartbeat) is not None and hb.armed)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        await self._step(craft, f"climb in TAKEOFF to {alt - cfg.climb_margin_m:.0f} m", 90.0,
                         lambda: (p := link.position) is not None
                         and p.relative_alt_m >= alt - cfg.climb_margin_m)
        await self._set_mode(craft, MODE_LOITER, "LOITER")
        result = await link.command(dialect.MAV_CMD_DO_CHANGE_ALTITUDE,
                                    (alt, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT), timeout_s=1.0, retries=5)
        if result != dialect.MAV_RESULT_ACCEPTED:
            raise SitlError(f"SITL aircraft {craft.sysid}: DO_CHANGE_ALTITUDE {alt} m answered {result}: "
                            f"{craft.describe()}")
        since_ms = link.time_boot_ms or 0

        def settled() -> bool:  # within the tolerance, level, for the last 3 s of vehicle time
            p = link.position
            if p is None or p.time_boot_ms - since_ms < 3000:
                return False
            recent = [q for q in link.positions if q.time_boot_ms >= p.time_boot_ms - 3000]
            return all(abs(q.relative_alt_m - alt) <= cfg.altitude_tolerance_m and abs(q.v_down_mps) < 1.0
                       for q in recent)

        await self._step(craft, f"settle in LOITER at {alt:.0f} +- {cfg.altitude_tolerance_m:.0f} m", 150.0,
                         settled)
        craft.handed_over = True
        _log.info("SITL aircraft %d: loitering at %.0f m, handed over", craft.sysid, alt)

    # -- restart / stop ----------------------------------------------------------------------------
    def kill(self, sysid: int) -> None:
        """Kill one aircraft's process (SIGKILL: an autopilot crash or power loss)."""
        craft = self.aircraft[sysid]
        with contextlib.suppress(ProcessLookupError):
            os.kill(craft.pid, 9)
        craft.process.wait(timeout=10.0)

    async def restart(self, sysid: int, take_off: bool = True) -> SitlAircraft:
        """Restart one aircraft in the same working directory and instance (a reboot: it comes back on
        the ground, disarmed, with its EEPROM), and take it off again if asked."""
        old = self.aircraft[sysid]
        self._close(old)
        craft = await self._spawn(old.config, old.instance, wipe=False)
        craft.restarts = old.restarts + 1
        self.aircraft[sysid] = craft
        await self._await_boot(craft)
        if take_off:
            await self._take_off(craft)
        return craft

    def _close(self, craft: SitlAircraft) -> None:
        stop_process(craft.process)
        if craft._rx is not None:
            craft._rx.cancel()
        craft.link.close()
        if craft._output is not None:
            craft._output.close()
            craft._output = None

    def stop(self) -> None:
        """Stop every aircraft (by pid) and close the links."""
        for craft in self.aircraft.values():
            try:
                self._close(craft)
            except (OSError, subprocess.TimeoutExpired) as exc:  # pragma: no cover - best effort
                _log.warning("SITL aircraft %d (pid %d): stop failed: %s", craft.sysid, craft.pid, exc)

    def remove_logs(self) -> None:
        """Delete the aircraft's flight logs (a few MB per simulated minute each)."""
        for craft in self.aircraft.values():
            shutil.rmtree(craft.workdir / "logs", ignore_errors=True)

