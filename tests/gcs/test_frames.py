"""Frame conversions at the gcs boundary (docs/DESIGN.md section 2), checked against independent answers:
pymavlink's own quaternion code and the ArduPlane turn convention."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.quaternion import Quaternion

from gcs import frames

ORIGIN = frames.GeodeticOrigin(35.7185, -120.7623, 250.0)


def test_positive_mavlink_roll_makes_paper_heading_decrease() -> None:
    """A right wing down roll (MAVLink +) is a right turn: yaw (from North, CW) grows, psi (from East,
    CCW) falls, and in the paper's model psi' = (g/s) phi with phi = -roll_mav < 0."""
    roll_mav, speed, dt = math.radians(20.0), 15.0, 0.01
    yaw = 0.3
    psi0 = frames.paper_heading_from_mav_yaw(yaw)
    psi = psi0
    for _ in range(100):  # 1 s of a coordinated turn in the NED convention
        yaw += 9.81 / speed * math.tan(roll_mav) * dt
        psi = frames.unwrap_angle(psi, frames.paper_heading_from_mav_yaw(yaw))
    assert psi < psi0
    phi = frames.paper_roll_from_mav(roll_mav)
    assert phi < 0
    assert psi - psi0 == pytest.approx(9.81 / speed * math.tan(-phi) * -1.0, rel=1e-9)
    # and the command path: a paper command u maps to MAVLink -u and back
    assert frames.mav_roll_from_paper(0.3) == -0.3
    assert frames.paper_roll_from_mav(frames.mav_roll_from_paper(0.3)) == 0.3


@given(st.floats(-math.pi, math.pi))
def test_heading_round_trip(yaw: float) -> None:
    psi = frames.paper_heading_from_mav_yaw(yaw)
    assert frames.wrap_pi(frames.mav_yaw_from_paper(psi) - yaw) == pytest.approx(0.0, abs=1e-12)


def test_cardinal_headings() -> None:
    assert frames.paper_heading_from_mav_yaw(0.0) == pytest.approx(math.pi / 2)  # North
    assert frames.paper_heading_from_mav_yaw(math.pi / 2) == pytest.approx(0.0)  # East


@given(st.floats(-1.2, 1.2), st.floats(-0.5, 0.5), st.floats(-3.1, 3.1))
def test_quaternion_matches_pymavlink(roll: float, pitch: float, yaw: float) -> None:
    ours = np.array(frames.quaternion_from_euler(roll, pitch, yaw))
    theirs = np.array(Quaternion([roll, pitch, yaw]).q)
    assert np.allclose(ours, theirs, atol=1e-12) or np.allclose(ours, -theirs, atol=1e-12)


def test_enu_round_trip_and_axes() -> None:
    frame = frames.LocalFrame(ORIGIN)
    lat, lon, alt = frame.geodetic_from_enu(100.0, 200.0, 40.0)
    assert lat > ORIGIN.lat_deg  # North is north
    assert lon > ORIGIN.lon_deg  # East is east
    e, n, u = frame.enu_from_geodetic(lat, lon, alt)
    assert (e, n, u) == pytest.approx((100.0, 200.0, 40.0), abs=1e-6)
    e, n, u = frame.enu_from_global_position_int(round(lat * 1e7), round(lon * 1e7), round(alt * 1e3))
    assert (e, n, u) == pytest.approx((100.0, 200.0, 40.0), abs=0.02)


def test_worst_case_accel_enu_to_ned() -> None:
    assert frames.enu_accel_to_ned(np.array([1.0, -2.0])) == (-2.0, 1.0)
