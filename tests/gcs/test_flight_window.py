"""The tracker core keeps its estimation window across planner sessions (gcs.window): a lost aircraft,
a missed tick, a short detection gap or a reboot re-plan at the next tick from the window projected
onto the remaining team, instead of L ticks of warm-up from nothing. Pure core, scripted vehicle
states (two aircraft on circles, a target driving East); the answers are the outputs fed in."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs import frames
from gcs.config import GcsConfig
from gcs.detections import Detection
from gcs.planning import PlannerSpec, _Cache, _call, make_planner
from gcs.tracker import TickInput, TrackerCore
from gcs.vehicle import Attitude, GlobalPosition, Heartbeat, VehicleState
from gcs.window import MeasurementWindow, WindowEntry
from mavlink_io import dialect
from planner import PlanStatus

ORIGIN = (35.7185, -120.7623, 250.0)
L = 8
GUIDED = 15


def core(kind: str = "standoff") -> TrackerCore:
    cfg = GcsConfig().with_overrides(
        {
            "origin": {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1], "alt_m": ORIGIN[2]},
            "planner": {"kind": kind, "altitudes_m": (40.0, 45.0), "worker": "thread"},
        }
    )
    return TrackerCore(cfg)


class Scene:
    """Aircraft j on a 60 m circle about the target, which drives East at 5 m/s; states at t = k s."""

    def __init__(self) -> None:
        self.frame = frames.LocalFrame(frames.GeodeticOrigin(*ORIGIN))

    def aircraft_enu(self, sysid: int, t_s: float) -> tuple[float, float, float, float]:
        """(east, north, psi_paper, phi_paper) of aircraft ``sysid`` at ``t_s``."""
        phase = 0.25 * t_s + math.pi * (sysid - 1)
        e, n = 5.0 * t_s + 60.0 * math.cos(phase), 60.0 * math.sin(phase)
        return e, n, phase + math.pi / 2.0, math.radians(20.0)

    def vehicle(self, sysid: int, t_ms: int, now_s: float, det_ms: int | None) -> VehicleState:
        e, n, psi, phi = self.aircraft_enu(sysid, t_ms * 1e-3)
        lat, lon, alt = self.frame.geodetic_from_enu(e, n, 35.0 + 5.0 * sysid)
        hb = Heartbeat(GUIDED, dialect.MAV_MODE_FLAG_SAFETY_ARMED, dialect.MAV_STATE_ACTIVE, 3, 1, now_s)
        att = Attitude(-phi, 0.0, frames.mav_yaw_from_paper(psi), t_ms, now_s)
        pos = GlobalPosition(lat, lon, alt, alt - ORIGIN[2], 0.0, 0.0, 0.0, t_ms, now_s)
        det = None
        if det_ms is not None:
            tlat, tlon, _ = self.frame.geodetic_from_enu(5.0 * det_ms * 1e-3, 0.0, 0.0)
            det = Detection(sysid, tlat, tlon, ORIGIN[2], det_ms, cov_en_m2=np.eye(2) * 4.0, source="mqtt")
        return VehicleState(sysid, now_s, hb, att, pos, None, now_s, det)

    def vehicles(
        self, k: int, *, stale: tuple[int, ...] = (), det_k: int | None = None
    ) -> dict[int, VehicleState]:
        """States at tick k; ``stale`` aircraft last reported 3 s before; detections of tick ``det_k``
        (default k)."""
        now = 1000.0 + k
        d = k if det_k is None else det_k
        return {
            s: self.vehicle(s, (k - 3) * 1000 if s in stale else k * 1000, now, d * 1000) for s in (1, 2)
        }


def run_ticks(c: TrackerCore, scene: Scene, ks: range, **kw: object) -> dict[int, TickInput]:
    out = {}
    for k in ks:
        out[k] = c.prepare_tick(k, k * 1000, scene.vehicles(k, **kw), 1000.0 + k)  # type: ignore[arg-type]
    return out


def test_a_lost_aircraft_is_replanned_at_the_next_tick_from_its_projected_window() -> None:
    c, scene = core(), Scene()
    before = run_ticks(c, scene, range(0, 12))
    assert before[0].reset
    assert not before[0].history
    assert all(not t.reset for t in list(before.values())[1:])
    lost = c.prepare_tick(12, 12_000, scene.vehicles(12, stale=(2,)), 1012.0)
    assert lost.sysids == (1,)
    assert lost.reset
    assert lost.measurement is not None
    # the window of aircraft 1 alone: ticks 4..11, its own outputs and the targets fed then
    assert len(lost.history) == L
    for j, m in enumerate(lost.history):
        fed = before[4 + j]
        assert m.uav_states == pytest.approx(np.array([fed.uav_states[0]]))
        assert m.target_position_m == pytest.approx(fed.fused_en_m)
    # a real MHE seeded with it plans at once (no WARMING_UP)
    cache = _Cache(make_planner)
    spec = PlannerSpec("minmax", lost.spec.params, lost.spec.options)  # type: ignore[union-attr]
    _call(cache, "prime", spec, lost.history)
    result = _call(cache, "step", spec, lost.measurement)
    assert result.status is not PlanStatus.WARMING_UP
    assert result.roll_commands_rad is not None
    assert result.roll_commands_rad.shape == (1,)


def test_an_aircraft_back_rejoins_once_its_window_is_full_the_others_never_stop() -> None:
    c, scene = core(), Scene()
    run_ticks(c, scene, range(0, 12))
    run_ticks(c, scene, range(12, 15), stale=(2,))
    back = run_ticks(c, scene, range(15, 15 + L + 1))
    # aircraft 1 planned at every tick, by the same session, until 2 has L ticks of its own
    assert all(back[k].sysids == (1,) and not back[k].reset for k in range(15, 15 + L))
    joined = back[15 + L]
    assert joined.sysids == (1, 2)
    assert joined.reset
    assert len(joined.history) == L


def test_one_missed_tick_is_interpolated_not_a_warm_up() -> None:
    c, scene = core(), Scene()
    ticks = run_ticks(c, scene, range(0, 20))
    after = c.prepare_tick(21, 21_000, scene.vehicles(21), 1021.0)  # tick 20 never came
    assert after.reset
    assert after.sysids == (1, 2)
    assert len(after.history) == L
    mid = after.history[-1]  # tick 20: between 19 and 21
    expected = 0.5 * (np.array(ticks[19].uav_states) + np.array(after.uav_states))
    assert mid.uav_states == pytest.approx(expected)
    truth = np.array([scene.aircraft_enu(s, 20.0)[:2] for s in (1, 2)])
    assert np.max(np.abs(mid.uav_states[:, :2] - truth)) < 2.5  # the chord's error, below GPS noise
    # two missed ticks are not bridged
    c.prepare_tick(24, 24_000, scene.vehicles(24), 1024.0)
    assert not c.window.history((1, 2), 24, L)


def test_a_short_detection_gap_carries_the_planners_prediction() -> None:
    c, scene = core(), Scene()
    cache = _Cache(make_planner)
    vehicles = {}
    for k in range(0, 14):
        det_k = 11 if k >= 12 else None  # detections stop after tick 11 (2 s dropout)
        vehicles = scene.vehicles(k, det_k=det_k)
        tick = c.prepare_tick(k, k * 1000, vehicles, 1000.0 + k)
        assert tick.measurement is not None
        assert tick.spec is not None
        if tick.reset:
            _call(cache, "prime", tick.spec, tick.history)
        result = _call(cache, "step", tick.spec, tick.measurement)
        if k == 11:
            est = result.state_estimate
            predicted = est[8:10] + est[10:12]
        if k >= 12:
            assert not tick.reset  # the session goes on
            assert not tick.target_measured
            if k == 12:  # the plan of tick 11 predicted the target at 12
                assert tick.measurement.target_position_m == pytest.approx(predicted)
        else:
            assert tick.target_measured
        c.finish_tick(tick, result, vehicles, 1000.0 + k)
    assert abs(tick.measurement.target_position_m[0] - 5.0 * 13) < 5.0  # held would be 55 m


def test_a_reboot_drops_that_aircrafts_window_and_replans_the_other_at_once() -> None:
    c, scene = core(), Scene()
    run_ticks(c, scene, range(0, 12))
    events = c.on_reboot(2)
    assert events
    assert events[0].extra == {"sysid": 2}
    assert c.window.latest is not None
    assert 2 not in c.window.latest.rows
    after = run_ticks(c, scene, range(12, 12 + L + 1))
    assert after[12].sysids == (1,)
    assert after[12].reset
    assert len(after[12].history) == L
    assert all(after[k].sysids == (1,) and not after[k].reset for k in range(13, 12 + L))
    assert after[12 + L].sysids == (1, 2)
    assert len(after[12 + L].history) == L


def test_window_history_rules() -> None:
    w = MeasurementWindow(12)

    def entry(k: int, measured: bool = True) -> WindowEntry:
        return WindowEntry(k, {1: (k, 0.0, 0.0, 0.0)}, {1: 0.0}, np.array([k, 0.0]), None, measured)

    for k in range(10):
        w.record(entry(k, measured=k not in (5, 6, 7, 8)))
    # four ticks in a row without a target measurement: the run is cut after three
    assert [m.uav_states[0, 0] for m in w.history((1,), 10, 8)] == [6.0, 7.0, 8.0, 9.0]
    assert not w.history((2,), 10, 8)
    w.record(entry(3))  # a restarted tick count never mixes with the old one
    assert len(w) == 1


def test_guided_loiter_point_follows_the_target_estimate_at_the_held_altitude() -> None:
    from gcs.safety import Authority
    from gcs.tracker import Phase
    from planner import PlanResult

    c, scene = core(), Scene()
    c.phase = Phase.ENGAGED
    c.authority = {1: Authority.CONTROLLED, 2: Authority.CONTROLLED}
    points = []
    for k in range(3):
        vehicles = scene.vehicles(k)
        tick = c.prepare_tick(k, k * 1000, vehicles, 1000.0 + k)
        est = np.concatenate([np.array(tick.uav_states).reshape(-1), [5.0 * k + 3.0, -4.0, 5.0, 0.0]])
        result = PlanResult(PlanStatus.CONVERGED, np.array([0.1, -0.1]), state_estimate=est)
        if k == 2:  # the aircraft climbed 6 m meanwhile: the point keeps the altitude first held
            vehicles = {s: dataclasses_replace_alt(v, 6.0) for s, v in vehicles.items()}
        actions = c.finish_tick(tick, result, vehicles, 1000.0 + k)
        assert set(actions.commands_mav_rad) == {1, 2}
        points.append(actions.loiter_points)
    for k, pts in enumerate(points):
        for s in (1, 2):
            lat, lon, alt = pts[s]
            e, n, _ = scene.frame.enu_from_geodetic(lat, lon, 0.0)
            assert e == pytest.approx(5.0 * k + 3.0, abs=0.01)  # the estimate, not the measurement
            assert n == pytest.approx(-4.0, abs=0.01)
            assert alt == pytest.approx(ORIGIN[2] + 35.0 + 5.0 * s, abs=0.01)
    # an aircraft no longer controlled gets no point (and its altitude is captured afresh later)
    c.authority[2] = Authority.OVERRIDDEN
    tick = c.prepare_tick(3, 3000, scene.vehicles(3), 1003.0)
    est = np.concatenate([np.array(tick.uav_states).reshape(-1), [18.0, -4.0, 5.0, 0.0]])
    actions = c.finish_tick(tick, PlanResult(PlanStatus.CONVERGED, np.array([0.1]), state_estimate=est),
                            scene.vehicles(3), 1003.0)
    assert set(actions.loiter_points) == {1}


def dataclasses_replace_alt(vs: VehicleState, climb_m: float) -> VehicleState:
    import dataclasses

    assert vs.position is not None
    climbed = dataclasses.replace(vs.position, alt_m=vs.position.alt_m + climb_m)
    return dataclasses.replace(vs, position=climbed)
