"""Tests of the geolocation geometry, its error covariance (eq. 6) and the BLUE fusion (eq. 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import InvalidMeasurementError
from planner.geolocation import (
    body_line_of_sight,
    camera_geolocation_covariance,
    euler_321_to_dcm,
    fuse_geolocations,
    geolocate_flat_earth,
    geolocation_covariance_quadrature,
)
from planner.params import GeolocationNoise

NOISE = GeolocationNoise()  # Table 1: 2.5 m, 4 m, 3 deg


# ---- geometry ------------------------------------------------------------------------------------


def test_dcm_is_the_3_2_1_sequence() -> None:
    # yaw 90 deg: body forward points East (NED y); pitch +90 deg: forward points Up (NED -z)
    np.testing.assert_allclose(euler_321_to_dcm([0.0, 0.0, math.pi / 2]) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(euler_321_to_dcm([0.0, math.pi / 2, 0.0]) @ [1, 0, 0], [0, 0, -1], atol=1e-15)
    # roll +90 deg: body right (y) points Down
    np.testing.assert_allclose(euler_321_to_dcm([math.pi / 2, 0.0, 0.0]) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    r = euler_321_to_dcm([0.3, -0.2, 2.0])
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)


def test_flat_earth_geolocation_of_hand_computed_rays() -> None:
    aircraft = np.array([10.0, 20.0, 40.0])
    down45 = [1.0, 0.0, 1.0]  # body forward and down at 45 deg
    # heading North: the ray hits 40 m North of the aircraft
    np.testing.assert_allclose(geolocate_flat_earth(aircraft, [0.0, 0.0, 0.0], down45), [10.0, 60.0])
    # heading East (yaw 90 deg from North, clockwise): 40 m East
    np.testing.assert_allclose(geolocate_flat_earth(aircraft, [0.0, 0.0, math.pi / 2], down45), [50.0, 20.0])
    # a right bank of 30 deg (right wing down) tilts the body-down axis to the left: East when heading South
    point = geolocate_flat_earth(aircraft, [math.radians(30.0), 0.0, math.pi], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(point, [10.0 + 40.0 * math.tan(math.radians(30.0)), 20.0])
    # a ground plane at 5 m shortens the range to 35 m
    np.testing.assert_allclose(geolocate_flat_earth(aircraft, [0.0, 0.0, 0.0], down45, 5.0), [10.0, 55.0])
    # rays at or above the horizon do not reach the ground
    assert np.all(np.isnan(geolocate_flat_earth(aircraft, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])))


@settings(max_examples=100, deadline=None)
@given(
    east=st.floats(-200, 200),
    north=st.floats(-200, 200),
    height=st.floats(20, 120),
    roll=st.floats(-0.8, 0.8),
    pitch=st.floats(-0.3, 0.3),
    yaw=st.floats(-math.pi, math.pi),
)
def test_line_of_sight_and_geolocation_are_inverse(
    east: float, north: float, height: float, roll: float, pitch: float, yaw: float
) -> None:
    aircraft = np.array([5.0, -7.0, height])
    attitude = np.array([roll, pitch, yaw])
    target = np.array([east, north, 0.0])
    los = body_line_of_sight(aircraft, attitude, target)
    assert np.linalg.norm(los) == pytest.approx(1.0)
    np.testing.assert_allclose(geolocate_flat_earth(aircraft, attitude, los), target[:2], atol=1e-8)


# ---- covariance: analytic answers -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("range_m", "azimuth_rad", "height_m"), [(0.0, 0.0, 40.0), (35.0, 0.4, 45.0), (120.0, -2.5, 40.0)]
)
def test_level_flight_covariance_is_the_closed_form_of_barber(
    range_m: float, azimuth_rad: float, height_m: float
) -> None:
    """Barber et al. 2006: sigma_theta^2 rho^4/h^2 + sigma_a^2 r^2/h^2 + sigma_p^2 along the range,
    sigma_theta^2 rho^2 + sigma_p^2 across it; independent of roll and heading in level flight."""
    aircraft = np.array([3.0, -4.0, height_m])
    along = np.array([math.cos(azimuth_rad), math.sin(azimuth_rad)])
    target = aircraft[:2] + range_m * along
    rho2 = range_m**2 + height_m**2
    sp, sa, st_ = NOISE.sigma_position_m, NOISE.sigma_altitude_m, NOISE.sigma_euler_rad
    var_along = sp**2 + sa**2 * range_m**2 / height_m**2 + st_**2 * rho2**2 / height_m**2
    var_across = sp**2 + st_**2 * rho2
    across = np.array([-along[1], along[0]])
    expected = var_along * np.outer(along, along) + var_across * np.outer(across, across)
    for attitude in (None, [0.4, 0.0, 1.0], [-0.6, 0.0, -2.0]):
        p = camera_geolocation_covariance(aircraft, target, NOISE, aircraft_attitude_ned_rad=attitude)
        np.testing.assert_allclose(p, expected, rtol=1e-12, atol=1e-12)


def test_covariance_matches_a_numerical_jacobian_of_the_exact_geometry_when_pitched() -> None:
    aircraft = np.array([0.0, 0.0, 42.0])
    attitude = np.array([0.3, 0.25, 0.8])
    target = np.array([60.0, -30.0])
    los = body_line_of_sight(aircraft, attitude, np.array([*target, 0.0]))

    def geolocate(x: np.ndarray) -> np.ndarray:  # x = (dE, dN, dU, d_roll, d_pitch, d_yaw)
        return geolocate_flat_earth(aircraft + x[:3], attitude + x[3:], los)

    step = 1e-6
    jac = np.column_stack([(geolocate(step * e) - geolocate(-step * e)) / (2 * step) for e in np.eye(6)])
    sigma = (
        np.diag([NOISE.sigma_position_m] * 2 + [NOISE.sigma_altitude_m] + [NOISE.sigma_euler_rad] * 3) ** 2
    )
    expected = jac @ sigma @ jac.T
    p = camera_geolocation_covariance(aircraft, target, NOISE, aircraft_attitude_ned_rad=attitude)
    np.testing.assert_allclose(p, expected, rtol=1e-6)


def test_covariance_is_circular_overhead_and_elongated_along_the_view() -> None:
    overhead = camera_geolocation_covariance(np.array([0.0, 0.0, 40.0]), np.zeros(2), NOISE)
    np.testing.assert_allclose(overhead, overhead[0, 0] * np.eye(2), atol=1e-12)
    far = camera_geolocation_covariance(np.array([0.0, 0.0, 40.0]), np.array([0.0, 100.0]), NOISE)
    eigenvalues, eigenvectors = np.linalg.eigh(far)
    assert eigenvalues[1] > 5.0 * eigenvalues[0]
    np.testing.assert_allclose(np.abs(eigenvectors[:, 1]), [0.0, 1.0], atol=1e-12)  # major axis North


# ---- covariance: Monte Carlo of the exact geometry ------------------------------------------------


def _monte_carlo_covariance(range_m: float, height_m: float, seed: int, samples: int = 200_000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    aircraft = np.array([0.0, 0.0, height_m])
    attitude = np.array([0.35, 0.0, 2.1])  # banked, heading roughly South-East
    azimuth = 0.9
    target = np.array([range_m * math.cos(azimuth), range_m * math.sin(azimuth), 0.0])
    los = body_line_of_sight(aircraft, attitude, target)
    sigma_position = np.array([NOISE.sigma_position_m, NOISE.sigma_position_m, NOISE.sigma_altitude_m])
    noisy_position = aircraft + rng.normal(size=(samples, 3)) * sigma_position
    noisy_attitude = attitude + rng.normal(size=(samples, 3)) * NOISE.sigma_euler_rad
    points = geolocate_flat_earth(noisy_position, noisy_attitude, np.broadcast_to(los, (samples, 3)))
    points = points[np.all(np.isfinite(points), axis=1)]  # rays above the horizon: no detection
    assert len(points) > 0.999 * samples
    return np.cov(points.T)


def _relative_error(model: np.ndarray, reference: np.ndarray) -> float:
    return float(np.linalg.norm(model - reference) / np.linalg.norm(reference))


def _eigen_error(model: np.ndarray, reference: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvalsh(model) / np.linalg.eigvalsh(reference) - 1.0)))


@pytest.mark.parametrize("height_m", [40.0, 45.0])
def test_first_order_covariance_matches_monte_carlo_where_the_linearisation_holds(height_m: float) -> None:
    for i, range_m in enumerate((0.0, 30.0, 60.0, 90.0, 100.0)):
        reference = _monte_carlo_covariance(range_m, height_m, seed=i)
        aircraft = np.array([0.0, 0.0, height_m])
        target = range_m * np.array([math.cos(0.9), math.sin(0.9)])
        p = camera_geolocation_covariance(aircraft, target, NOISE, aircraft_attitude_ned_rad=[0.35, 0.0, 2.1])
        assert _relative_error(p, reference) < 0.15, range_m
        assert _eigen_error(p, reference) < 0.15, range_m


@pytest.mark.parametrize("height_m", [40.0, 45.0])
def test_quadrature_covariance_matches_monte_carlo_out_to_150_m(height_m: float) -> None:
    for i, range_m in enumerate((0.0, 60.0, 120.0, 150.0)):
        reference = _monte_carlo_covariance(range_m, height_m, seed=100 + i)
        aircraft = np.array([0.0, 0.0, height_m])
        target = range_m * np.array([math.cos(0.9), math.sin(0.9)])
        p = geolocation_covariance_quadrature(
            aircraft, target, NOISE, aircraft_attitude_ned_rad=[0.35, 0.0, 2.1]
        )
        assert _relative_error(p, reference) < 0.15, range_m
        assert _eigen_error(p, reference) < 0.15, range_m


def test_first_order_covariance_underestimates_at_shallow_views() -> None:
    """The documented limit of the linearisation: at 150 m from 40 m altitude it misses >20 %."""
    reference = _monte_carlo_covariance(150.0, 40.0, seed=7)
    p = camera_geolocation_covariance(
        np.array([0.0, 0.0, 40.0]), 150.0 * np.array([math.cos(0.9), math.sin(0.9)]), NOISE
    )
    assert np.linalg.eigvalsh(p)[1] < 0.8 * np.linalg.eigvalsh(reference)[1]


def test_covariance_rejects_bad_geometry() -> None:
    with pytest.raises(InvalidMeasurementError):
        camera_geolocation_covariance(np.array([0.0, 0.0, -1.0]), np.zeros(2), NOISE)
    with pytest.raises(InvalidMeasurementError):
        camera_geolocation_covariance(np.array([0.0, 0.0, 40.0]), np.zeros(3), NOISE)
    with pytest.raises(InvalidMeasurementError):
        camera_geolocation_covariance(np.array([0.0, np.nan, 40.0]), np.zeros(2), NOISE)
    with pytest.raises(InvalidMeasurementError):
        geolocation_covariance_quadrature(np.array([0.0, 0.0, 40.0]), np.array([2000.0, 0.0]), NOISE)


# ---- fusion (eq. 7) ------------------------------------------------------------------------------


def _random_spd(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(2, 2)) * rng.uniform(0.5, 20.0)
    return a @ a.T + rng.uniform(0.1, 5.0) * np.eye(2)


@pytest.mark.parametrize("m", [1, 2, 3, 5])
def test_fusion_is_weighted_least_squares(m: int) -> None:
    rng = np.random.default_rng(m)
    positions = rng.normal(scale=30.0, size=(m, 2))
    covariances = np.array([_random_spd(rng) for _ in range(m)])
    fused, fused_cov = fuse_geolocations(positions, covariances)
    # Independent answer: whiten each measurement with its Cholesky factor and solve by lstsq.
    rows, rhs = [], []
    for p, c in zip(positions, covariances, strict=True):
        whitener = np.linalg.inv(np.linalg.cholesky(c))
        rows.append(whitener)
        rhs.append(whitener @ p)
    a = np.vstack(rows)
    solution, *_ = np.linalg.lstsq(a, np.concatenate(rhs), rcond=None)
    np.testing.assert_allclose(fused, solution, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fused_cov, np.linalg.inv(a.T @ a), rtol=1e-9)
    if m == 1:
        np.testing.assert_allclose(fused, positions[0])
        np.testing.assert_allclose(fused_cov, covariances[0], rtol=1e-12)


def test_fusion_shrinks_the_covariance() -> None:
    rng = np.random.default_rng(9)
    for _ in range(50):
        covariances = np.array([_random_spd(rng) for _ in range(3)])
        _, fused = fuse_geolocations(np.zeros((3, 2)), covariances)
        for c in covariances:
            assert np.linalg.eigvalsh(c - fused).min() >= -1e-9 * np.abs(c).max()
        # adding a camera never increases the fused covariance either
        _, fused_two = fuse_geolocations(np.zeros((2, 2)), covariances[:2])
        assert np.linalg.eigvalsh(fused_two - fused).min() >= -1e-9 * np.abs(fused_two).max()


def test_two_orthogonal_views_fuse_to_a_small_circle() -> None:
    # the standoff literature's argument: orthogonal ellipses fuse to a circle of the minor axes
    a = np.diag([100.0, 4.0])
    b = np.diag([4.0, 100.0])
    _, fused = fuse_geolocations(np.zeros((2, 2)), np.array([a, b]))
    np.testing.assert_allclose(fused, np.eye(2) / (1 / 100.0 + 1 / 4.0))


def test_fusion_rejects_invalid_input() -> None:
    good = np.array([[4.0, 0.0], [0.0, 9.0]])
    with pytest.raises(InvalidMeasurementError):
        fuse_geolocations(np.zeros((0, 2)), np.zeros((0, 2, 2)))
    with pytest.raises(InvalidMeasurementError):
        fuse_geolocations(np.zeros((2, 2)), np.array([good]))
    with pytest.raises(InvalidMeasurementError):
        fuse_geolocations(np.zeros((1, 2)), np.array([[[1.0, 1.0], [1.0, 1.0]]]))  # singular
    with pytest.raises(InvalidMeasurementError):
        fuse_geolocations(np.zeros((1, 2)), np.array([[[1.0, 0.0], [0.0, -1.0]]]))  # indefinite
    with pytest.raises(InvalidMeasurementError):
        fuse_geolocations(np.zeros((1, 2)), np.array([[[1.0, 0.5], [0.0, 1.0]]]))  # not symmetric
    with pytest.raises(InvalidMeasurementError):
        fuse_geolocations(np.array([[np.nan, 0.0]]), np.array([good]))
    with pytest.raises(InvalidMeasurementError):
        fuse_geolocations(np.zeros((1, 2)), np.array([[[np.inf, 0.0], [0.0, 1.0]]]))
