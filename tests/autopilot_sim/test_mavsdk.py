"""A real third-party GCS library, MAVSDK (PyPI ``mavsdk`` 4.x, ctypes over libmavsdk), connects to
a two-aircraft emulator, finds both ArduPilot autopilots and reads their position, attitude and a
parameter; the values agree with the emulator's truth."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from contextlib import aclosing
from typing import Any

import pytest
from mavpeer import ephemeral, free_udp_port

from autopilot_sim.world import Emulator, EmulatorConfig

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")


async def first(gen: AsyncIterator[Any], timeout_s: float = 5.0) -> Any:
    async with aclosing(gen):  # type: ignore[type-var]
        return await asyncio.wait_for(anext(gen), timeout=timeout_s)


@pytest.mark.slow
async def test_mavsdk_finds_both_autopilots_and_reads_position_and_attitude() -> None:
    from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = free_udp_port()
    # Exact telemetry (nav_noise none): the checks below compare MAVSDK's values with the truth.
    cfg = ephemeral(EmulatorConfig(airframe="kinematic", real_time_factor=1.0, nav_noise="none"), port)
    async with Emulator(cfg) as emu:
        conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(conf) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            assert await sdk.first_autopilot(timeout_s=5.0) is not None
            autopilots: dict[int, Any] = {}
            for _ in range(50):
                for system in await sdk.get_systems():
                    if await system.autopilot_type() == Autopilot.ARDUPILOT:
                        autopilots[await system.get_system_id()] = system
                if len(autopilots) == 2:
                    break
                await asyncio.sleep(0.1)
            assert sorted(autopilots) == [1, 2]
            o = cfg.origin
            for sysid, system in sorted(autopilots.items()):
                assert await system.is_connected()
                assert 100 in await system.component_ids()  # the camera component
                telemetry = TelemetryAsync(system)
                pos = await first(telemetry.subscribe_position())
                att = await first(telemetry.subscribe_attitude_euler())
                truth = emu.world.slots[sysid - 1].state
                # Position: within the distance flown since the sample (15 m/s, < 1 s).
                dn = (pos.latitude_deg - o.lat_deg) * 111_000.0
                de = (pos.longitude_deg - o.lon_deg) * 111_000.0 * math.cos(math.radians(o.lat_deg))
                assert math.hypot(dn - truth.north_m, de - truth.east_m) < 20.0
                assert pos.relative_altitude_m == pytest.approx(cfg.altitude_m(sysid - 1), abs=0.5)
                assert pos.absolute_altitude_m == pytest.approx(o.alt_m + cfg.altitude_m(sysid - 1), abs=0.5)
                # Attitude: the warm-up bank, atan(V^2 / (g R)) right wing down.
                assert att.roll_deg == pytest.approx(
                    math.degrees(math.atan(15.0**2 / (9.81 * 60.0))), abs=2.0
                )
                param = ParamAsync(system)
                roll_limit = await asyncio.wait_for(param.get_param_float("ROLL_LIMIT_DEG"), timeout=5.0)
                assert roll_limit == pytest.approx(35.0)
