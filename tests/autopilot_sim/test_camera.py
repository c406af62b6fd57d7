"""Camera tests: exact geolocation without noise; Monte Carlo covariance vs the first-order model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot_sim.camera import CameraConfig, GimbalCamera
from autopilot_sim.messages import AircraftState, TargetState


def _aircraft(n: float, e: float, h: float, roll: float, pitch: float, yaw: float) -> AircraftState:
    return AircraftState(
        time_s=1.0, north_m=n, east_m=e, down_m=-h, v_north_mps=15.0, v_east_mps=0.0, v_down_mps=0.0,
        u_mps=15.0, v_mps=0.0, w_mps=0.0, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, p_radps=0.0,
        q_radps=0.0, r_radps=0.0, airspeed_mps=15.0, alpha_rad=0.0, beta_rad=0.0, throttle=0.5,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("pose", "target"),
    [
        ((0.0, 0.0, 40.0, 0.0, 0.0, 0.0), (30.0, -20.0)),
        ((10.0, 5.0, 45.0, 0.6, 0.05, 2.0), (-80.0, 40.0)),
        ((-3.0, 7.0, 42.0, -0.5, -0.1, -1.2), (-3.0, 7.0)),  # straight below
    ],
)
def test_zero_noise_geolocation_is_exact(
    pose: tuple[float, float, float, float, float, float], target: tuple[float, float]
) -> None:
    cam = GimbalCamera(CameraConfig(sigma_position_m=0.0, sigma_altitude_m=0.0, sigma_euler_rad=0.0), 1)
    ac = _aircraft(*pose)
    tgt = TargetState(1.0, target[0], target[1], 0.0, 0.0)
    d = cam.measure(ac, tgt)
    assert d is not None
    assert d.error_north_m == pytest.approx(0.0, abs=1e-9)
    assert d.error_east_m == pytest.approx(0.0, abs=1e-9)
    assert d.aircraft_index == 1
    assert d.range_m == pytest.approx(math.dist((pose[0], pose[1], -pose[2]), (target[0], target[1], 0.0)))


def _first_order_covariance(
    r: float, h: float, bearing: float, roll: float, pitch: float, yaw: float, sp: float, sa: float, st: float
) -> np.ndarray:
    """Barber et al. 2006: P = J Sigma_abc J^T (+ altitude, + GPS), written independently."""
    rho2 = r * r + h * h
    e_r = np.array([math.cos(bearing), math.sin(bearing), 0.0])
    e_d = np.array([0.0, 0.0, 1.0])
    e_c = np.cross(e_d, e_r)
    # Euler-angle errors -> small rotation vector in NED: eps = dpsi z + dtheta Rz(psi) y + dphi Rz Ry x.
    cy, sy, cp, spp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    x_axis = np.array([cp * cy, cp * sy, -spp])
    y_axis = np.array([-sy, cy, 0.0])
    e_mat = np.column_stack([x_axis, y_axis, e_d])
    sigma_eps = st * st * e_mat @ e_mat.T
    t = np.vstack([e_r, e_c, e_d])
    sigma_abc = t @ sigma_eps @ t.T
    j = np.array([[0.0, rho2 / h, 0.0], [-h, 0.0, r]])
    p_rc = j @ sigma_abc @ j.T
    p_rc[0, 0] += (r / h) ** 2 * sa * sa
    basis = np.column_stack([e_r[:2], e_c[:2]])
    out: np.ndarray = basis @ p_rc @ basis.T + sp * sp * np.eye(2)
    return out


@pytest.mark.parametrize(
    ("r", "h", "bearing", "attitude"),
    [
        (20.0, 40.0, 0.3, (0.0, 0.05, 0.0)),
        (60.0, 45.0, 2.0, (0.35, 0.05, 1.0)),
        (100.0, 45.0, -1.0, (-0.4, 0.02, 2.5)),
    ],
)
def test_monte_carlo_error_covariance_matches_first_order_model(
    r: float, h: float, bearing: float, attitude: tuple[float, float, float]
) -> None:
    cfg = CameraConfig(seed=11)
    cam = GimbalCamera(cfg, 0)
    ac = _aircraft(0.0, 0.0, h, *attitude)
    tgt = TargetState(1.0, r * math.cos(bearing), r * math.sin(bearing), 0.0, 0.0)
    n = 20000
    errs = np.empty((n, 2))
    for i in range(n):
        d = cam.measure(ac, tgt)
        assert d is not None
        errs[i] = (d.error_north_m, d.error_east_m)
    emp = np.cov(errs.T)
    model = _first_order_covariance(
        r, h, bearing, *attitude, cfg.sigma_position_m, cfg.sigma_altitude_m, cfg.sigma_euler_rad
    )
    # Compare the covariance along its principal axes and its total (trace); loose: 3 deg errors and
    # the range error's rho^4/h^2 growth make the exact geometry non-linear (at r = 100 m, h = 40 m the
    # exact trace is ~11 % above the first-order one; at h = 45 m it is within the tolerance).
    w, v = np.linalg.eigh(model)
    for k in range(2):
        axis = v[:, k]
        assert float(axis @ emp @ axis) == pytest.approx(float(w[k]), rel=0.12)
    assert float(np.trace(emp)) == pytest.approx(float(np.trace(model)), rel=0.1)
    assert np.abs(errs.mean(axis=0)).max() < 0.1 * math.sqrt(float(np.trace(model)))


def test_seeded_and_independent_per_camera() -> None:
    ac = _aircraft(0.0, 0.0, 40.0, 0.2, 0.0, 0.0)
    tgt = TargetState(1.0, 50.0, 10.0, 0.0, 0.0)
    a = [GimbalCamera(CameraConfig(seed=5), 0).measure(ac, tgt) for _ in range(2)]
    assert a[0] == a[1]
    b = GimbalCamera(CameraConfig(seed=5), 1).measure(ac, tgt)
    assert b != a[0]


def test_beyond_max_range_no_detection() -> None:
    cam = GimbalCamera(CameraConfig(max_range_m=100.0), 0)
    assert (
        cam.measure(_aircraft(0.0, 0.0, 40.0, 0.0, 0.0, 0.0), TargetState(0.0, 150.0, 0.0, 0.0, 0.0)) is None
    )
