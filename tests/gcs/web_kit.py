"""Test kit for the operator's view: Debian's chromium driven by Playwright, synthetic tick records with
the shape of :meth:`gcs.tracker.TrackerCore._record` (real eq. 6 covariances and eq. 7 fusion), and
the geometry the page must draw (95 % ellipses, polylines), computed here independently of the page.

Browser tests skip, saying why, when /usr/bin/chromium or Playwright is absent.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest

from gcs.recorder import jsonable
from planner import GeolocationNoise
from planner.geolocation import camera_geolocation_covariance, fuse_geolocations

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
#: sqrt of chi-square(2 dof, 0.95): the page draws 95 % confidence ellipses.
K95 = math.sqrt(5.991464547107979)


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if shutil.which(CHROMIUM) is None:
        return f"{CHROMIUM} is not installed (Debian package chromium; scripts/install.sh dev installs it)"
    try:
        import playwright.async_api  # noqa: F401
    except ImportError:
        return "playwright for Python is not installed (pip install -e '.[dev]')"
    return None


needs_browser = pytest.mark.skipif(browser_missing() is not None, reason=str(browser_missing()))


async def open_browser() -> AsyncIterator[Any]:
    """Headless chromium (Playwright's async API); closed on exit."""
    from playwright.async_api import async_playwright

    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            yield browser
        finally:
            await browser.close()


async def open_page(browser: Any) -> AsyncIterator[Any]:
    """A page in a fresh context (viewport 1280x800) that records the page's uncaught errors."""
    context = await browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        page = await context.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.errors = errors
        yield page
    finally:
        await context.close()


def ellipse_of(cov: Any) -> tuple[float, float, float]:
    """(major radius, minor radius [m], angle of the major axis from East, CCW [deg]) at 95 %."""
    vals, vecs = np.linalg.eigh(np.asarray(cov, dtype=float))
    major = vecs[:, 1]
    return K95 * math.sqrt(vals[1]), K95 * math.sqrt(max(vals[0], 0.0)), math.degrees(
        math.atan2(major[1], major[0])
    )


def same_axis_deg(a: float, b: float) -> float:
    """Distance between two axis angles (an axis at a and a + 180 is the same) [deg]."""
    d = (a - b) % 180.0
    return min(d, 180.0 - d)


def synthetic_record(k: int, n: int = 3, horizon: int = 10, t0_s: float = 0.0) -> dict[str, Any]:
    """A tick record with numpy arrays like the tracker's: aircraft orbiting a target driving East at
    5 m/s, each camera's geolocation with its eq. (6) covariance, their eq. (7) fusion, an MHE state
    estimate, predicted states over the horizon, wind and solver figures."""
    t = t0_s + float(k)
    target = np.array([5.0 * t, 20.0])
    noise = GeolocationNoise(2.5, 4.0, math.radians(3.0))
    uav = []
    detections = []
    for j in range(n):
        ang = 0.15 * t + 2.0 * math.pi * j / n
        e, nn = target[0] + 120.0 * math.cos(ang), target[1] + 120.0 * math.sin(ang)
        psi = math.atan2(math.sin(ang + math.pi / 2), math.cos(ang + math.pi / 2))
        uav.append([e, nn, psi, 0.3])
        geo = target + np.array([3.0 * math.cos(j + t), 2.0 * math.sin(j - t)])
        cov = camera_geolocation_covariance(
            np.array([e, nn, 40.0 + 5.0 * j]), geo, noise,
            aircraft_attitude_ned_rad=np.array([-0.3, 0.05, 0.0]),
        )
        detections.append({"sysid": j + 1, "east_m": float(geo[0]), "north_m": float(geo[1]),
                           "cov_en_m2": np.asarray(cov), "age_s": 0.1, "source": "mavlink"})
    fused, fused_cov = fuse_geolocations(
        np.array([[d["east_m"], d["north_m"]] for d in detections]),
        np.array([d["cov_en_m2"] for d in detections]),
    )
    estimate = np.concatenate([np.array(uav).reshape(-1), target + 0.5, [5.0, 0.2]])
    predicted = np.zeros((horizon + 1, 4 * n + 4))
    for i in range(horizon + 1):
        for j in range(n):
            predicted[i, 4 * j: 4 * j + 4] = [uav[j][0] + 15.0 * i * math.cos(uav[j][2]),
                                               uav[j][1] + 15.0 * i * math.sin(uav[j][2]), uav[j][2], 0.3]
        predicted[i, 4 * n: 4 * n + 4] = [target[0] + 5.5 * i, target[1] - 0.4 * i * i, 5.5, -0.8 * i]
    sysids = list(range(1, n + 1))
    return {
        "kind": "tick", "k": k, "t_s": t, "engaged": True, "phase": "engaged", "sysids": sysids,
        "commanded_sysids": sysids[:-1], "uav_states": uav, "detections": detections,
        "fused_target_en_m": fused, "fused_cov_en_m2": fused_cov, "state_estimate": estimate,
        "target_estimate_en_m": estimate[4 * n: 4 * n + 2], "wind_estimate_en_mps": np.array([2.0, -1.5]),
        "worst_case_accel_en_mps2": np.array([0.3, -0.8]), "predicted_states": predicted,
        "roll_cmd_paper_rad": [0.1] * n, "roll_cmd_mav_rad": [-0.1] * n, "status": "converged",
        "iterations": 12, "attempts": 1, "solve_time_s": 0.0123, "first_attempt_converged": True,
        "latency_s": 0.015,
    }


def synthetic_aircraft(record: dict[str, Any]) -> dict[str, Any]:
    """The ``aircraft`` message matching a synthetic record's aircraft."""
    return {
        "t_s": record["t_s"],
        "phase": "engaged",
        "origin": {"lat_deg": 35.7185, "lon_deg": -120.7623, "alt_m": 250.0},
        "aircraft": [
            {"sysid": s, "time_boot_ms": int(record["t_s"] * 1000), "east_m": x[0], "north_m": x[1],
             "up_m": 40.0, "psi_rad": x[2], "phi_rad": x[3], "ground_speed_mps": 15.0, "mode": "GUIDED",
             "armed": True, "link": "up", "silence_s": 0.05, "authority": "controlled",
             "commanded": s in record["commanded_sysids"]}
            for s, x in zip(record["sysids"], record["uav_states"], strict=True)
        ],
    }


def web_config(**web: Any) -> dict[str, dict[str, Any]]:
    """Daemon overrides turning the view on at an ephemeral loopback port."""
    return {"web": {"enabled": True, "bind": "127.0.0.1", "port": 0, **web}}


async def dom_geometry(page: Any) -> dict[str, Any]:
    """The drawn geometry, read from the SVG's attributes in one go (world units: metres)."""
    return await page.evaluate(
        """() => {
        const num = (el, a) => el && el.getAttribute(a) !== null ? Number(el.getAttribute(a)) : null;
        const ell = (el) => el && el.getAttribute("visibility") === "visible" ? {
            cx: num(el, "cx"), cy: num(el, "cy"), rx: num(el, "rx"), ry: num(el, "ry"),
            angle: Number(/rotate\\(([-0-9.e]+)/.exec(el.getAttribute("transform"))[1]) } : null;
        const poly = (el) => el && el.getAttribute("visibility") !== "hidden" && el.getAttribute("points")
            ? el.getAttribute("points").trim().split(/\\s+/).map((p) => p.split(",").map(Number)) : null;
        const shown = document.getElementById("map").dataset.tick;
        const out = {tick: shown ? Number(shown) : null,
                     aircraft: {}, detections: {}, plans: {}};
        for (const g of document.querySelectorAll("g.aircraft")) {
            if (g.getAttribute("visibility") !== "visible") continue;
            out.aircraft[g.id.slice(3)] = {east: num(g, "data-east"), north: num(g, "data-north"),
                psi_deg: num(g, "data-psi-deg"), commanded: g.getAttribute("data-commanded") === "true"};
        }
        for (const el of document.querySelectorAll("ellipse.det-ellipse")) {
            const e = ell(el); if (e) out.detections[el.id.slice(12)] = e;
        }
        for (const el of document.querySelectorAll("polyline.plan")) {
            const p = poly(el); if (p) out.plans[el.id.slice(5)] = p;
        }
        out.fused = ell(document.getElementById("fused-ellipse"));
        const est = document.getElementById("target-estimate");
        out.estimate = est.getAttribute("visibility") === "visible" ? [num(est, "cx"), num(est, "cy")] : null;
        const vel = document.getElementById("target-velocity");
        out.velocity_line = vel.getAttribute("visibility") === "visible"
            ? [num(vel, "x1"), num(vel, "y1"), num(vel, "x2"), num(vel, "y2")] : null;
        out.worst_case = poly(document.getElementById("worst-case-target"));
        const w = document.getElementById("wind-arrow");
        out.wind = w.getAttribute("visibility") === "visible" ? {
            east: num(w, "data-east"), north: num(w, "data-north"),
            x1: num(w, "x1"), y1: num(w, "y1"), x2: num(w, "x2"), y2: num(w, "y2"),
            text: document.getElementById("wind-value").textContent} : null;
        const tw = document.getElementById("wind-truth-arrow");
        out.truth_wind = tw.getAttribute("visibility") === "visible"
            ? {east: num(tw, "data-east"), north: num(tw, "data-north")} : null;
        const tt = document.getElementById("truth-target");
        out.truth_target = tt.getAttribute("visibility") === "visible"
            ? [num(tt, "data-east"), num(tt, "data-north")] : null;
        return out;
    }"""
    )


def assert_geometry_matches(geom: dict[str, Any], record: dict[str, Any], tol_m: float = 0.02) -> None:
    """The page's drawing of a tick is the record's numbers: each camera's and the fused 95 % ellipse
    (centre, radii, axis), the MHE estimate, the planned paths and the worst-case target path."""
    rec = jsonable(record)
    n = len(rec["sysids"])
    assert geom["tick"] == rec["k"]
    for det in rec["detections"]:
        drawn = geom["detections"][str(det["sysid"])]
        major, minor, angle = ellipse_of(det["cov_en_m2"])
        assert (drawn["cx"], drawn["cy"]) == pytest.approx((det["east_m"], det["north_m"]), abs=tol_m)
        assert (drawn["rx"], drawn["ry"]) == pytest.approx((major, minor), rel=1e-3, abs=tol_m)
        assert same_axis_deg(drawn["angle"], angle) < 0.1
    fused = geom["fused"]
    major, minor, angle = ellipse_of(rec["fused_cov_en_m2"])
    assert (fused["cx"], fused["cy"]) == pytest.approx(tuple(rec["fused_target_en_m"]), abs=tol_m)
    assert (fused["rx"], fused["ry"]) == pytest.approx((major, minor), rel=1e-3, abs=tol_m)
    assert same_axis_deg(fused["angle"], angle) < 0.1
    assert geom["estimate"] == pytest.approx(rec["target_estimate_en_m"], abs=tol_m)
    predicted = rec.get("predicted_states")
    if predicted is not None:
        for j, sysid in enumerate(rec["sysids"]):
            want = [[row[4 * j], row[4 * j + 1]] for row in predicted]
            assert np.allclose(geom["plans"][str(sysid)], want, atol=tol_m)
        want = [[row[4 * n], row[4 * n + 1]] for row in predicted]
        assert np.allclose(geom["worst_case"], want, atol=tol_m)
    else:
        assert geom["plans"] == {}
        assert geom["worst_case"] is None
    wind = rec["wind_estimate_en_mps"]
    if wind is not None:
        w = geom["wind"]
        assert (w["east"], w["north"]) == pytest.approx(tuple(wind), abs=1e-6)
        # the arrow points downwind: screen x grows East, screen y grows South
        dx, dy = w["x2"] - w["x1"], -(w["y2"] - w["y1"])
        if math.hypot(*wind) > 0.05:
            assert math.degrees(abs(math.remainder(math.atan2(dy, dx) - math.atan2(wind[1], wind[0]),
                                                   2 * math.pi))) < 1.0
        assert f"{math.hypot(*wind):.1f} m/s" in w["text"]
