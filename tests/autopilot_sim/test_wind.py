"""Wind tests: steady wind, Dryden gust statistics (std and correlation), determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot_sim.errors import InvalidConfigError
from autopilot_sim.wind import Wind, WindConfig


def test_steady_wind_only() -> None:
    w = Wind(WindConfig(steady_ned_mps=(3.0, -1.0, 0.0)))
    assert w.step(0.01, 15.0, 0.4) == (3.0, -1.0, 0.0)


def test_gust_statistics_match_dryden_light() -> None:
    cfg = WindConfig(gusts=True, seed=4)
    w = Wind(cfg)
    dt, va = 0.05, 15.0
    g = np.empty((60000, 3))
    for k in range(60000):
        w.step(dt, va, 0.0)
        g[k] = w.last_gust_body_mps
    g = g[2000:]
    std = g.std(axis=0)
    assert std[0] == pytest.approx(1.06, rel=0.15)
    assert std[1] == pytest.approx(1.06, rel=0.15)
    assert std[2] == pytest.approx(0.7, rel=0.15)
    # u is first-order Gauss-Markov: autocorrelation at lag L_u / Va is exp(-1).
    lag = round(cfg.length_u_m / va / dt)
    u = g[:, 0] - g[:, 0].mean()
    rho = float(np.dot(u[:-lag], u[lag:]) / np.dot(u, u))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.12)


def test_gusts_rotate_with_yaw_and_are_seeded() -> None:
    a, b = Wind(WindConfig(gusts=True, seed=1)), Wind(WindConfig(gusts=True, seed=1))
    c = Wind(WindConfig(gusts=True, seed=1), stream=1)
    ra = [a.step(0.01, 15.0, math.pi / 2) for _ in range(100)]
    rb = [b.step(0.01, 15.0, math.pi / 2) for _ in range(100)]
    rc = [c.step(0.01, 15.0, math.pi / 2) for _ in range(100)]
    assert ra == rb
    assert ra != rc
    gu, gv, _ = a.last_gust_body_mps
    n, e, _ = ra[-1]
    assert n == pytest.approx(-gv)  # heading East: body x = East, body y = South
    assert e == pytest.approx(gu)


def test_config_validation() -> None:
    with pytest.raises(InvalidConfigError):
        WindConfig(length_u_m=0.0)
    with pytest.raises(InvalidConfigError):
        WindConfig(sigma_w_mps=-1.0)
