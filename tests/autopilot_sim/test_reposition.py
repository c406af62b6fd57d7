"""MAV_CMD_DO_REPOSITION on the emulated ArduPlane, sans I/O (facts from ArduPlane's
GCS_MAVLink_Plane.cpp handle_command_int_do_reposition and mode_guided.cpp): in GUIDED the guided
loiter moves to the point without re-entering GUIDED, so a roll override goes on; outside GUIDED it
fails; invalid points are denied. The command is the daemon's own (gcs.setpoints.guided_reposition)."""

from __future__ import annotations

import math
from typing import Any

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from test_mavlink_endpoint import ack_of, command, deliver, make_world

from autopilot_sim.modes import quaternion_from_euler
from gcs.setpoints import guided_reposition


def reposition(w: Any, east: float, north: float, alt_amsl: float) -> int:
    o = w.slots[0].endpoint.geodetic.origin
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, o.lat_deg, o.lon_deg, o.alt_m)
    replies = deliver(w, guided_reposition(1, float(lat), float(lon), alt_amsl))
    return ack_of(replies, mav.MAV_CMD_DO_REPOSITION)


def test_reposition_moves_the_guided_loiter_and_keeps_the_roll_override() -> None:
    w = make_world()
    modes = w.slots[0].modes
    origin_alt = w.slots[0].endpoint.geodetic.origin.alt_m
    # outside GUIDED (the warm-up LOITER) it fails and changes nothing: no mode change is implied
    before = modes.orbit
    assert reposition(w, 300.0, -120.0, origin_alt + 42.0) == mav.MAV_RESULT_FAILED
    assert modes.orbit == before
    assert modes.mode_name == "LOITER"
    command(w, mav.MAV_CMD_DO_SET_MODE, 1, 15)
    q = quaternion_from_euler(0.3, 0.0, 0.0)
    deliver(w, mav.MAVLink_set_attitude_target_message(0, 1, 1, 198, q, 0, 0, 0, 0))
    assert reposition(w, 300.0, -120.0, origin_alt + 42.0) == mav.MAV_RESULT_ACCEPTED
    o = modes.orbit
    assert math.hypot(o.center_east_m - 300.0, o.center_north_m + 120.0) < 0.5
    assert o.altitude_m == 42.0
    assert o.clockwise
    assert o.radius_m == before.radius_m
    assert modes.mode_name == "GUIDED"
    # the forced roll is still flown (GUIDED was not re-entered)
    targets = modes.loop_targets(w.slots[0].aircraft.state, 0.5)
    assert targets.roll_rad == pytest.approx(0.3)
    assert targets.altitude_m == 42.0  # and TECS holds the point's altitude (the guided waypoint's)
    assert w.slots[0].endpoint.stats.repositions == 1
    # a point at 0, 0 (ArduPlane: "use the current location", refused) is denied
    nowhere = guided_reposition(1, 0.0, 0.0, origin_alt + 40.0)
    assert ack_of(deliver(w, nowhere), mav.MAV_CMD_DO_REPOSITION) == mav.MAV_RESULT_DENIED
