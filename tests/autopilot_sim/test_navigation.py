"""Navigation-estimate error (paper eq. 5-6, Table 1): Gauss-Markov statistics by Monte Carlo against
the analytic stationary law and autocorrelation, and its consistent use by telemetry, camera and truth
log in the world; with ``nav_noise="none"`` telemetry is exactly the truth."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot_sim.camera import CameraConfig, GimbalCamera
from autopilot_sim.cli import build_parser, config_from_args
from autopilot_sim.errors import InvalidConfigError
from autopilot_sim.messages import AircraftState
from autopilot_sim.navigation import NavigationError, NavigationNoiseConfig
from autopilot_sim.world import EmulatorConfig, World

SIGMAS = (2.5, 2.5, 4.0, math.radians(3.0), math.radians(3.0), math.radians(3.0))


def _samples(cfg: NavigationNoiseConfig, n: int, dt_us: int) -> list[tuple[float, ...]]:
    nav = NavigationError(cfg, 0)
    return [nav.error_at(k * dt_us) for k in range(n)]


def _std(xs: list[float]) -> float:
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def _lag1(xs: list[float]) -> float:
    m = sum(xs) / len(xs)
    num = sum((a - m) * (b - m) for a, b in itertools.pairwise(xs))
    return num / sum((x - m) ** 2 for x in xs)


@pytest.mark.parametrize("tau_s", [0.0, 0.3, 2.0])
def test_each_channel_has_the_table1_sigma_and_the_configured_autocorrelation(tau_s: float) -> None:
    dt_s = 0.1
    n = 40_000
    e = _samples(NavigationNoiseConfig(correlation_time_s=tau_s, seed=11), n, round(dt_s * 1e6))
    rho = math.exp(-dt_s / tau_s) if tau_s > 0.0 else 0.0
    # Effective sample count of an AR(1) sequence: n (1 - rho) / (1 + rho).
    n_eff = n * (1.0 - rho) / (1.0 + rho)
    for ch, sigma in enumerate(SIGMAS):
        xs = [s[ch] for s in e]
        assert sum(xs) / n == pytest.approx(0.0, abs=5.0 * sigma / math.sqrt(n_eff))
        assert _std(xs) == pytest.approx(sigma, rel=5.0 / math.sqrt(2.0 * n_eff))
        assert _lag1(xs) == pytest.approx(rho, abs=5.0 / math.sqrt(n))
    # Channels are independent of each other.
    cross = sum(a[0] * a[1] for a in e) / n / (SIGMAS[0] * SIGMAS[1])
    assert cross == pytest.approx(0.0, abs=5.0 / math.sqrt(n_eff))


def test_default_tau_makes_1hz_samples_nearly_independent_and_dt_need_not_be_regular() -> None:
    cfg = NavigationNoiseConfig(seed=3)
    assert cfg.correlation_time_s == pytest.approx(0.3)
    e = _samples(cfg, 20_000, 1_000_000)
    assert _lag1([s[3] for s in e]) == pytest.approx(math.exp(-1.0 / 0.3), abs=0.035)
    # Irregular sampling (0.1 s and 0.4 s alternating): the exact discretisation keeps the law.
    nav = NavigationError(cfg, 0)
    t, pairs_short, pairs_long, seq = 0, [], [], []
    prev = nav.error_at(0)
    for k in range(40_000):
        dt = 100_000 if k % 2 == 0 else 400_000
        t += dt
        cur = nav.error_at(t)
        (pairs_short if dt == 100_000 else pairs_long).append((prev[0], cur[0]))
        seq.append(cur[0])
        prev = cur
    assert _std(seq) == pytest.approx(2.5, rel=0.05)
    for pairs, dt_s in ((pairs_short, 0.1), (pairs_long, 0.4)):
        corr = sum(a * b for a, b in pairs) / len(pairs) / 2.5**2
        assert corr == pytest.approx(math.exp(-dt_s / 0.3), abs=0.04)


def test_one_sample_per_instant_distinct_streams_and_no_time_travel() -> None:
    cfg = NavigationNoiseConfig(seed=5)
    a, b = NavigationError(cfg, 0), NavigationError(cfg, 1)
    assert a.error_at(100_000) == a.error_at(100_000)
    assert a.error_at(100_000) != b.error_at(100_000)
    assert NavigationError(cfg, 0).error_at(100_000) == a.error_at(100_000)  # reproducible
    with pytest.raises(ValueError, match="back in time"):
        a.error_at(50_000)
    with pytest.raises(InvalidConfigError):
        NavigationNoiseConfig(correlation_time_s=-1.0)
    with pytest.raises(InvalidConfigError):
        NavigationNoiseConfig(sigma_position_m=math.nan)


def _telemetry_vs_truth(w: World, seconds: float) -> dict[str, list[float]]:
    """Run ``w`` and collect reported-minus-true per channel for aircraft 1 at every telemetry instant."""
    d: dict[str, list[float]] = {k: [] for k in ("n", "e", "d", "roll", "pitch", "yaw", "vfr", "gps")}
    g = w.geodetic
    for _ in range(round(seconds * 100)):
        out = w.step()
        s = w.slots[0].state
        msgs = {m.get_type(): m for link, comp, m in out if link == 0 and comp == 1}
        if (m := msgs.get("ATTITUDE")) is not None:
            d["roll"].append(m.roll - s.roll_rad)
            d["pitch"].append(m.pitch - s.pitch_rad)
            d["yaw"].append(math.remainder(m.yaw - s.yaw_rad, 2.0 * math.pi))
        if (m := msgs.get("GLOBAL_POSITION_INT")) is not None:
            lat, lon, _alt = g.to_geodetic(s.north_m, s.east_m, s.down_m)
            d["n"].append((m.lat - round(lat * 1e7)) * 1e-7 * 111_000.0)
            d["e"].append((m.lon - round(lon * 1e7)) * 1e-7 * 111_000.0 * math.cos(math.radians(lat)))
            d["d"].append(-(m.relative_alt * 1e-3 - s.altitude_m))
            if (gps := msgs.get("GPS_RAW_INT")) is not None:
                d["gps"].append((gps.alt - m.alt) * 1e-3)  # same instant, same estimate
        if (m := msgs.get("VFR_HUD")) is not None:
            d["vfr"].append(m.alt - (g.origin.alt_m + s.altitude_m))
    return d


def test_world_telemetry_carries_the_paper_noise_and_the_camera_uses_the_same_pose(tmp_path: Path) -> None:
    w = World(EmulatorConfig(airframe="kinematic", nav_noise="paper"))
    w.open_truth_log(tmp_path / "truth.jsonl")
    w.initial_output()
    d = _telemetry_vs_truth(w, 150.0)
    w.close_truth_log()
    # 1500 samples at 10 Hz, rho = e^(-1/3) = 0.72: about 250 effective samples -> ~5 % on a sigma.
    for key, sigma in (("n", 2.5), ("e", 2.5), ("d", 4.0), ("vfr", 4.0)):
        assert _std(d[key]) == pytest.approx(sigma, rel=0.2), key
        assert abs(sum(d[key]) / len(d[key])) < 0.6 * sigma, key
    for key in ("roll", "pitch", "yaw"):
        assert math.degrees(_std(d[key])) == pytest.approx(3.0, rel=0.2), key
    assert len(d["gps"]) > 100
    assert max(abs(x) for x in d["gps"]) <= 1e-3
    # Truth log: true state plus the reported pose of the same instant.
    recs = [json.loads(line) for line in (tmp_path / "truth.jsonl").read_text().splitlines()]
    assert recs[0]["nav_noise"] == "paper"
    assert recs[0]["nav_noise_tau_s"] == pytest.approx(0.3)
    ac = [r for r in recs if r["kind"] == "aircraft" and r["sysid"] == 1]
    dn = [r["nav_north_m"] - r["north_m"] for r in ac]
    droll = [r["nav_roll_rad"] - r["roll_rad"] for r in ac]
    assert _std(dn) == pytest.approx(2.5, rel=0.2)
    assert math.degrees(_std(droll)) == pytest.approx(3.0, rel=0.2)


def test_detection_is_the_geolocation_from_the_reported_pose() -> None:
    w = World(EmulatorConfig(airframe="kinematic", nav_noise="paper", seed=4))
    w.initial_output()
    ideal = GimbalCamera(CameraConfig(sigma_position_m=0.0, sigma_altitude_m=0.0, sigma_euler_rad=0.0), 0)
    checked = 0
    for _ in range(1000):
        out = w.step()
        for link, comp, m in out:
            if link == 0 and comp == 100 and m.get_type() == "CAMERA_TRACKING_GEO_STATUS":
                s = w.slots[0]
                assert s.navigation is not None
                pose = s.navigation.pose(s.state, w.time_us)
                # The reported GLOBAL_POSITION_INT of this instant carries the same pose.
                gpi = [x for lk, c, x in out if lk == 0 and c == 1 and x.get_type() == "GLOBAL_POSITION_INT"]
                lat, lon, _ = w.geodetic.to_geodetic(pose.north_m, pose.east_m, pose.down_m)
                assert gpi[-1].lat == round(lat * 1e7)
                assert gpi[-1].lon == round(lon * 1e7)
                det = ideal.measure(s.state, w.target_state, w.time_s, pose)
                assert det is not None
                lat, lon, _ = w.geodetic.to_geodetic(det.north_m, det.east_m, 0.0)
                assert m.lat == round(lat * 1e7)
                assert m.lon == round(lon * 1e7)
                checked += 1
    assert checked >= 40


def test_nav_noise_none_reports_the_truth() -> None:
    w = World(EmulatorConfig(airframe="kinematic", nav_noise="none"))
    w.initial_output()
    g = w.geodetic
    seen = set()
    for _ in range(300):
        out = w.step()
        s: AircraftState = w.slots[0].state
        for link, comp, m in out:
            if link != 0 or comp != 1:
                continue
            t = m.get_type()
            seen.add(t)
            if t == "ATTITUDE":
                assert (m.roll, m.pitch, m.yaw) == (s.roll_rad, s.pitch_rad, s.yaw_rad)
            elif t in ("GLOBAL_POSITION_INT", "GPS_RAW_INT"):
                lat, lon, alt = g.to_geodetic(s.north_m, s.east_m, s.down_m)
                assert (m.lat, m.lon, m.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1e3))
            elif t == "VFR_HUD":
                assert m.alt == g.origin.alt_m - s.down_m
    assert {"ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "VFR_HUD"} <= seen


def test_cli_flags() -> None:
    def parse(*argv: str) -> EmulatorConfig:
        return config_from_args(build_parser().parse_args(list(argv)))

    assert (parse().nav_noise, parse().nav_noise_tau_s) == ("paper", 0.3)
    cfg = parse("--nav-noise", "none", "--nav-noise-tau-s", "0")
    assert (cfg.nav_noise, cfg.nav_noise_tau_s) == ("none", 0.0)
    with pytest.raises(InvalidConfigError):
        parse("--nav-noise-tau-s", "-1")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--nav-noise", "bogus"])


def test_attitude_setpoint_sign_test_still_sees_the_true_turn() -> None:
    """Flight control flies on truth: a GUIDED roll command turns the aircraft as before."""
    from test_mavlink_endpoint import command, deliver

    from autopilot_sim.modes import quaternion_from_euler

    w = World(EmulatorConfig(airframe="kinematic"))
    w.initial_output()
    command(w, mav.MAV_CMD_DO_SET_MODE, 1, 15)
    q = quaternion_from_euler(math.radians(20.0), 0.0, 0.0)
    for _ in range(4):
        deliver(w, mav.MAVLink_set_attitude_target_message(w.time_boot_ms, 1, 1, 198, q, 0, 0, 0, 0))
        for _ in range(100):
            w.step()
    assert w.slots[0].state.roll_rad == pytest.approx(math.radians(20.0), abs=math.radians(2.0))


def test_request_message_reports_the_same_estimate_as_the_stream_of_that_instant() -> None:
    from test_mavlink_endpoint import command

    w = World(EmulatorConfig(airframe="kinematic", nav_noise="paper", seed=9))
    w.initial_output()
    streamed = None
    for _ in range(200):
        out = w.step()
        att = [m for lk, c, m in out if lk == 0 and c == 1 and m.get_type() == "ATTITUDE"]
        if att:
            streamed = att[-1]
            break
    assert streamed is not None
    replies = command(w, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_ATTITUDE)
    asked = [m for m in replies if m.get_type() == "ATTITUDE"]
    assert len(asked) == 1
    assert (asked[0].roll, asked[0].pitch, asked[0].yaw) == pytest.approx(
        (streamed.roll, streamed.pitch, streamed.yaw), abs=1e-6
    )
    truth = w.slots[0].state
    assert asked[0].roll != pytest.approx(truth.roll_rad, abs=1e-9)  # the estimate, not the truth
