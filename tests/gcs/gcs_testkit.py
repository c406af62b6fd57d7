"""Test kit for gcs: a scripted MAVLink aircraft on a MemoryNetwork and a fake planner.

The scripted aircraft is a deliberately simple peer: it answers every COMMAND_LONG with COMMAND_ACK,
switches mode on DO_SET_MODE, flies a unicycle model (ArduPlane sign convention: positive roll turns
right, yaw increases), applies the roll of the last SET_ATTITUDE_TARGET while in GUIDED, and reports
a perfect camera detection of a target it is told about. Time advances only when the test says so.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from mavlink_io import MavlinkCodec, MemoryNetwork, MemoryTransport, TransportClosedError, dialect
from planner import Measurement, PlanResult, PlanStatus

ORIGIN = (35.7185, -120.7623, 250.0)
GCS_ADDRESS = ("127.0.0.1", 14550)
GUIDED, LOITER, AUTO = 15, 12, 10


def geodetic(east: float, north: float, up: float) -> tuple[float, float, float]:
    lat, lon, alt = pymap3d.enu2geodetic(east, north, up, *ORIGIN)
    return float(lat), float(lon), float(alt)


@dataclass
class ScriptedAircraft:
    network: MemoryNetwork
    sysid: int
    east: float
    north: float
    up: float = 40.0
    yaw: float = 0.0
    roll: float = math.radians(10)
    speed: float = 15.0
    mode: int = AUTO
    camera: bool = True
    signing: object = None
    setpoints: list[tuple[int, float, int]] = field(default_factory=list)
    commands: list[tuple[int, int]] = field(default_factory=list)
    acks: bool = True

    def __post_init__(self) -> None:
        self.codec = MavlinkCodec(self.sysid, 1, signing=self.signing)  # type: ignore[arg-type]
        self.transport: MemoryTransport = self.network.open(("127.0.0.1", 0))
        self.roll_cmd: float | None = None
        self.task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self.task = asyncio.get_running_loop().create_task(self._serve(), name=f"aircraft-{self.sysid}")

    def close(self) -> None:
        self.transport.close()

    def _send(self, msg: object, component: int = 1) -> None:
        self.transport.send_to(self.codec.pack(msg, source_component=component), GCS_ADDRESS)

    async def _serve(self) -> None:
        while True:
            try:
                dg = await self.transport.receive()
            except TransportClosedError:
                return
            for msg in self.codec.parse(dg.data, dg.source):
                kind = msg.get_type()
                if getattr(msg, "target_system", self.sysid) != self.sysid:
                    continue
                if kind == "COMMAND_LONG":
                    self.commands.append((msg.command, msg.confirmation))
                    if msg.command == dialect.MAV_CMD_DO_SET_MODE:
                        self.mode = int(msg.param2)
                    if self.acks:
                        self._send(
                            dialect.MAVLink_command_ack_message(msg.command, dialect.MAV_RESULT_ACCEPTED)
                        )
                elif kind == "COMMAND_INT":  # DO_REPOSITION of the guided loiter point: ArduPlane acks it
                    self.commands.append((msg.command, 0))
                    if self.acks:
                        self._send(
                            dialect.MAVLink_command_ack_message(msg.command, dialect.MAV_RESULT_ACCEPTED)
                        )
                elif kind == "SET_ATTITUDE_TARGET":
                    q = msg.q
                    roll = math.atan2(2 * (q[0] * q[1] + q[2] * q[3]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
                    self.setpoints.append((msg.time_boot_ms, roll, msg.type_mask))
                    if self.mode == GUIDED:
                        self.roll_cmd = roll

    def advance(self, dt: float) -> None:
        """Fly dt seconds: roll follows the command in GUIDED (else levels to a 10 deg right orbit)."""
        target = self.roll_cmd if (self.mode == GUIDED and self.roll_cmd is not None) else math.radians(10)
        self.roll = target
        self.yaw += 9.81 / self.speed * math.tan(self.roll) * dt
        self.east += self.speed * math.sin(self.yaw) * dt
        self.north += self.speed * math.cos(self.yaw) * dt

    def emit(self, t_ms: int, target_en: tuple[float, float] | None, *, heartbeat: bool = True) -> None:
        lat, lon, alt = geodetic(self.east, self.north, self.up)
        if heartbeat:
            self._send(
                dialect.MAVLink_heartbeat_message(
                    dialect.MAV_TYPE_FIXED_WING,
                    dialect.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    dialect.MAV_MODE_FLAG_SAFETY_ARMED | dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    self.mode,
                    dialect.MAV_STATE_ACTIVE,
                    3,
                )
            )
            self._send(
                dialect.MAVLink_home_position_message(
                    int(ORIGIN[0] * 1e7),
                    int(ORIGIN[1] * 1e7),
                    int(ORIGIN[2] * 1e3),
                    0,
                    0,
                    0,
                    [1, 0, 0, 0],
                    0,
                    0,
                    0,
                )
            )
        self._send(dialect.MAVLink_attitude_message(t_ms, self.roll, 0.0, self.yaw, 0, 0, 0))
        self._send(
            dialect.MAVLink_global_position_int_message(
                t_ms,
                int(lat * 1e7),
                int(lon * 1e7),
                int(alt * 1e3),
                int(self.up * 1e3),
                int(self.speed * math.cos(self.yaw) * 100),
                int(self.speed * math.sin(self.yaw) * 100),
                0,
                0,
            )
        )
        if self.camera and target_en is not None:
            tlat, tlon, _ = geodetic(target_en[0], target_en[1], 0.0)
            nan = float("nan")
            self._send(
                dialect.MAVLink_camera_tracking_geo_status_message(
                    dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
                    int(tlat * 1e7),
                    int(tlon * 1e7),
                    ORIGIN[2],
                    nan,
                    nan,
                    nan,
                    nan,
                    nan,
                    nan,
                    50.0,
                    nan,
                    nan,
                ),
                component=dialect.MAV_COMP_ID_CAMERA,
            )


class FakePlanner:
    """Planner protocol stand-in: warm-up for L steps, then a constant paper-frame roll command."""

    def __init__(self, n: int, past_horizon: int = 8, roll_paper: float = 0.2, fail_after: int | None = None):
        self.n = n
        self.L = past_horizon
        self.roll_paper = roll_paper
        self.fail_after = fail_after
        self.measurements: list[Measurement] = []
        self.resets = 0

    def reset(self) -> None:
        self.measurements.clear()
        self.resets += 1

    def step(self, m: Measurement) -> PlanResult:
        self.measurements.append(m)
        steps = len(self.measurements)
        if steps <= self.L:
            return PlanResult(PlanStatus.WARMING_UP, None)
        if self.fail_after is not None and steps > self.fail_after:
            return PlanResult(
                PlanStatus.FALLBACK, np.full(m.n_aircraft, self.roll_paper), iterations=140, attempts=5
            )
        est = np.concatenate([m.uav_states.reshape(-1), m.target_position_m, [0.0, 0.0]])
        return PlanResult(
            PlanStatus.CONVERGED,
            np.full(m.n_aircraft, self.roll_paper),
            state_estimate=est,
            wind_estimate_mps=np.zeros(2),
            worst_case_target_accel_mps2=np.array([1.0, -0.5]),
            iterations=12,
            attempts=1,
            first_attempt_converged=True,
            solve_time_s=0.001,
        )


class EnvProbePlanner(FakePlanner):
    """Reports, through ``iterations``, the number of threads its process's BLAS library actually uses
    (threadpoolctl reads it from the loaded library, whatever the environment says)."""

    def step(self, m: Measurement) -> PlanResult:
        from threadpoolctl import threadpool_info

        blas = [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]
        return PlanResult(PlanStatus.WARMING_UP, None, iterations=max(blas, default=-1))


def env_probe_factory(spec: object) -> EnvProbePlanner:
    """Module-level (picklable) factory for the process worker."""
    return EnvProbePlanner(2)
