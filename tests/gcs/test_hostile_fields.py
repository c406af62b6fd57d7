"""The daemon against well-formed MAVLink carrying hostile field values, sent from the aircraft's own
system id (so routing, CRC and parsing all accept them): every message of the dialect with NaN, +-inf,
+-1e38, integer extremes and random strings in its fields, interleaved with real ticks.

What must hold (docs/DESIGN.md: the daemon never crashes on what arrives from the network): the daemon keeps
running and ticking, everything it sends back is a finite roll setpoint within the roll limit, the
hostile values are rejected (counted), and it still stops cleanly. Seeded, so a failure reproduces.
"""

from __future__ import annotations

import math
import random
from typing import Any

import pytest
from test_daemon_memory import Harness

from mavlink_io import MavlinkCodec, dialect

pytestmark = pytest.mark.timeout(120)

FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1e-40, 3.0, -7.5)
INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}
#: the messages the daemon acts on, drawn more often than the rest of the dialect
HANDLED = (
    dialect.MAVLink_attitude_message,
    dialect.MAVLink_global_position_int_message,
    dialect.MAVLink_home_position_message,
    dialect.MAVLink_camera_tracking_geo_status_message,
    dialect.MAVLink_command_ack_message,
    dialect.MAVLink_heartbeat_message,
)


def hostile_value(rng: random.Random, ftype: str) -> Any:
    if ftype in ("float", "double"):
        return rng.choice(FLOATS)
    if ftype == "char":
        return "".join(chr(rng.randrange(32, 127)) for _ in range(rng.randrange(0, 8)))
    lo, hi = INT_RANGES[ftype]
    return rng.choice((lo, hi, 0, 1, rng.randint(lo, hi)))


def hostile_message(rng: random.Random, cls: type[Any]) -> Any:
    args = []
    for ftype, length in zip(cls.fieldtypes, cls.array_lengths, strict=True):
        if ftype == "char" or length == 0:
            args.append(hostile_value(rng, ftype))
        else:
            args.append([hostile_value(rng, ftype) for _ in range(length)])
    return cls(*args)


def rolls_sent(harness: Harness) -> list[float]:
    return [roll for a in harness.aircraft.values() for _, roll, _ in a.setpoints]


async def test_hostile_field_values_from_a_known_system_are_survived() -> None:
    rng = random.Random(20261213)
    everything = [cls for cls in dialect.mavlink_map.values() if cls.fieldtypes]
    async with Harness() as h:
        await h.engage()
        rejected0 = sum(h.daemon.stats()["vehicle_rejected"].values())
        sent = 0
        for _round in range(20):
            for _ in range(60):
                sysid = rng.choice((1, 2))
                cls = rng.choice(HANDLED) if rng.random() < 0.6 else rng.choice(everything)
                try:
                    msg = hostile_message(rng, cls)
                    component = rng.choice((1, 1, dialect.MAV_COMP_ID_CAMERA, 0, 255))
                    data = MavlinkCodec(sysid, component).pack(msg)
                except Exception:  # a value this message cannot even be packed with: nothing to send
                    continue
                h.aircraft[sysid].transport.send_to(data, ("127.0.0.1", 14550))
                sent += 1
            record = await h.tick()
            assert not h.task.done(), "the daemon stopped"
            assert record["k"] == h.k - 1
        assert sent > 1000
        stats = h.daemon.stats()
        # the non-finite / out-of-range telemetry and detections were seen and refused, not used
        assert sum(stats["vehicle_rejected"].values()) > rejected0 + 50
        # a well-formed HEARTBEAT in another mode is an operator takeover (without signing nobody can
        # tell it from a spoof), so commanding may stop here; test_rejected_values_... covers continuity
        rolls = rolls_sent(h)
        assert rolls
        limit = h.config.planner.max_roll_rad
        assert all(math.isfinite(r) and abs(r) <= limit + 1e-6 for r in rolls)
    assert h.task.done()  # a clean stop
    assert h.task.exception() is None


async def test_rejected_values_do_not_disturb_tracking() -> None:
    """Non-finite or out-of-range telemetry, detections and home, stamped with the tick's own time:
    each one is refused and counted, and both aircraft stay commanded on every tick."""
    nan, bad_lat = math.nan, 2**31 - 1  # 214.7 deg
    async with Harness() as h:
        await h.engage()
        rejected0 = dict(h.daemon.stats()["vehicle_rejected"])
        rounds = 10
        for _ in range(rounds):
            t_ms = h.k * 1000
            for a in h.aircraft.values():
                a._send(dialect.MAVLink_attitude_message(t_ms, nan, 0.0, math.inf, 0, 0, 0))
                a._send(dialect.MAVLink_global_position_int_message(t_ms, bad_lat, 0, 0, 0, 0, 0, 0, 0))
                a._send(dialect.MAVLink_home_position_message(bad_lat, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
                a._send(
                    dialect.MAVLink_camera_tracking_geo_status_message(
                        dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, bad_lat, bad_lat, nan,
                        nan, nan, nan, nan, nan, nan, nan, nan, nan,
                    ),
                    component=dialect.MAV_COMP_ID_CAMERA,
                )
            record = await h.tick()
            assert record["commanded_sysids"] == [1, 2]
            assert record["fused_target_en_m"] is not None
        rejected = h.daemon.stats()["vehicle_rejected"]
        assert {s: rejected[s] - rejected0[s] for s in rejected} == {1: 4 * rounds, 2: 4 * rounds}
