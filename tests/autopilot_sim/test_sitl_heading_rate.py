"""The heading-rate fit (alpha_g of eq. 2) against turns whose rate is known analytically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot_sim.sitl.identify import fit_heading_rate

G = 9.81


def _sampled_turn(roll_of_t, coordination: float, speed: float, duration_s: float, rate_hz: float):
    """Velocities and roll at ``rate_hz`` of an aircraft whose course turns at coordination * g tan(phi) / V,
    integrated with a 1 ms classical Runge-Kutta step."""
    h = 1e-3
    n = round(duration_s / h)
    course = np.empty(n + 1)
    course[0] = 0.3

    def f(t: float) -> float:
        return coordination * G * math.tan(roll_of_t(t)) / speed

    for i in range(n):
        t = i * h
        k1, k2, k4 = f(t), f(t + 0.5 * h), f(t + h)
        course[i + 1] = course[i] + h * (k1 + 4.0 * k2 + k4) / 6.0  # the rate does not depend on the course
    every = round(1.0 / (rate_hz * h))
    idx = np.arange(0, n + 1, every)
    t = idx * h
    return t, speed * np.cos(course[idx]), speed * np.sin(course[idx]), np.array([roll_of_t(x) for x in t])


@pytest.mark.parametrize(("roll", "coordination"), [(0.61, 0.745), (0.35, 1.0), (-0.5, 0.8)])
def test_a_steady_bank_gives_the_analytic_gain_and_coordination(roll: float, coordination: float) -> None:
    t, vn, ve, phi = _sampled_turn(lambda _t: roll, coordination, 15.0, 60.0, 4.0)
    fit = fit_heading_rate(t, vn, ve, phi)
    assert fit.coordination == pytest.approx(coordination, rel=1e-9)
    # psi_dot = (alpha_g / V) phi matches psi_dot = k g tan(phi) / V at this roll
    assert fit.gain_mps2 == pytest.approx(coordination * G * math.tan(roll) / roll, rel=1e-9)
    assert fit.rms_residual_radps == pytest.approx(0.0, abs=1e-9)
    assert fit.samples == 240


def test_a_weaving_turn_recovers_the_coordination() -> None:
    t, vn, ve, phi = _sampled_turn(lambda x: 0.55 * math.sin(0.4 * x), 0.75, 15.0, 120.0, 4.0)
    fit = fit_heading_rate(t, vn, ve, phi)
    # midpoint roll over 0.25 s intervals: an O(h^2) error of the roll's curvature, well below 1 %
    assert fit.coordination == pytest.approx(0.75, rel=5e-3)
    # the small-angle model fits a weave's rate with a gain between k g (phi -> 0) and k g tan(u)/u
    assert 0.75 * G < fit.gain_mps2 < 0.75 * G * math.tan(0.55) / 0.55


def test_gaps_and_slow_samples_are_skipped_and_too_little_data_is_refused() -> None:
    t, vn, ve, phi = _sampled_turn(lambda _t: 0.4, 0.9, 15.0, 30.0, 4.0)
    t_gap = np.concatenate([t[:60], t[60:] + 5.0])  # a 5 s telemetry gap: its interval is not a rate
    assert fit_heading_rate(t_gap, vn, ve, phi).samples == len(t) - 2
    with pytest.raises(ValueError, match="usable intervals"):
        fit_heading_rate(t[:8], vn[:8], ve[:8], phi[:8])
    with pytest.raises(ValueError, match="usable intervals"):
        fit_heading_rate(t, 0.1 * vn, 0.1 * ve, phi)  # 1.5 m/s: on the ground, not flying
    with pytest.raises(ValueError, match="same length"):
        fit_heading_rate(t, vn, ve, phi[:-1])
