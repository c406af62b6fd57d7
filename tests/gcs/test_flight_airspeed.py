"""The airspeed the planner uses is what the aircraft flies (issue 9): measured from a loiter orbit's
ground velocities (wind-proof) or from VFR_HUD (EAS, ISA-corrected to TAS), held once measured,
configured values always win. Pure estimator and tracker core against independent answers, then the
daemon against the real emulator flying 19 m/s in a 4 m/s wind."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from emulator_kit import Rig
from test_faults_emulator import dump

from autopilot_sim.wind import WindConfig
from gcs.airspeed import AirspeedEstimator, eas_to_tas_factor
from gcs.config import GcsConfig
from gcs.planning import PlannerSpec
from gcs.tracker import TrackerCore
from gcs.vehicle import VfrHud
from planner import Planner
from planner.baselines import StandoffPlanner


def isa_density(h_m: float) -> float:
    """rho = p / (R T) of the ISA troposphere, written independently of gcs.airspeed [kg/m^3]."""
    t = 288.15 - 0.0065 * h_m
    p = 101_325.0 * (t / 288.15) ** (9.80665 / (287.053 * 0.0065))
    return p / (287.053 * t)


def orbit_velocities(
    airspeed: float, wind: tuple[float, float], seconds: int, radius: float = 80.0, seed: int = 0
) -> list[tuple[float, float]]:
    """Ground velocities at 1 Hz of a loiter at constant airspeed in a constant wind, GPS noise 0.2 m/s."""
    rng = np.random.default_rng(seed)
    rate = airspeed / radius
    out = []
    for t in range(seconds):
        psi = 0.3 + rate * t
        v = airspeed * np.array([math.cos(psi), math.sin(psi)]) + np.array(wind) + rng.normal(0.0, 0.2, 2)
        out.append((float(v[0]), float(v[1])))
    return out


def test_orbit_fit_recovers_airspeed_and_wind_where_ground_speed_does_not() -> None:
    est = AirspeedEstimator()
    vel = orbit_velocities(22.0, (4.0, -3.0), 40)
    for v in vel:
        est.observe_ground_velocity(*v)
    fit = est.orbit()
    assert fit is not None
    assert fit.method == "orbit"
    assert fit.airspeed_mps == pytest.approx(22.0, abs=0.15)
    assert fit.wind_en_mps == pytest.approx((4.0, -3.0), abs=0.15)
    # the ground speed alone swings by twice the wind speed (5 m/s) around the turn
    speeds = [math.hypot(*v) for v in vel]
    assert max(speeds) - min(speeds) > 9.0
    # half a turn does not make an orbit: no fit
    partial = AirspeedEstimator()
    for v in orbit_velocities(22.0, (4.0, -3.0), 6):
        partial.observe_ground_velocity(*v)
    assert partial.orbit() is None


def test_vfr_hud_is_equivalent_airspeed_corrected_to_true_with_isa() -> None:
    independent = math.sqrt(isa_density(0.0) / isa_density(624.0))
    assert eas_to_tas_factor(624.0) == pytest.approx(independent, rel=1e-4)
    assert eas_to_tas_factor(624.0) == pytest.approx(1.031, abs=0.001)
    est = AirspeedEstimator()
    for a in (14.9, 15.0, 15.1, 30.0, 15.0):  # one wild value: the median ignores it
        est.observe_vfr_hud(a, 624.0)
    got = est.estimate()
    assert got is not None
    assert got.method == "vfr_hud"
    assert got.airspeed_mps == pytest.approx(15.0 * 1.031, abs=0.02)


def core(**planner: object) -> TrackerCore:
    return TrackerCore(GcsConfig().with_overrides({"planner": {"worker": "thread", **planner}}))


def test_held_when_first_planned_upgraded_once_by_an_orbit_configured_wins() -> None:
    c = core()
    assert c.airspeed_for(1) == 15.0  # nothing measured: Table 1
    for _ in range(5):
        c._airspeed_estimators[1].observe_vfr_hud(18.1, 300.0)
    events = c._hold_airspeeds((1,))
    assert events[0].extra["method"] == "vfr_hud"
    assert c.airspeed_for(1) == 18.5  # 18.1 * 1.0148 = 18.37, on the 0.5 m/s grid
    # later VFR_HUD values do not move it (held): the planner does not change every tick
    for _ in range(60):
        c._airspeed_estimators[1].observe_vfr_hud(16.0, 300.0)
    assert not c._hold_airspeeds((1,))
    # a measured orbit that differs replaces it, once
    for v in orbit_velocities(19.0, (3.0, 1.0), 40):
        c._airspeed_estimators[1].observe_ground_velocity(*v)
    assert c._hold_airspeeds((1,))[0].extra["method"] == "orbit"
    assert c.airspeed_for(1) == 19.0
    for v in orbit_velocities(21.0, (3.0, 1.0), 60):
        c._airspeed_estimators[1].observe_ground_velocity(*v)
    assert not c._hold_airspeeds((1,))
    # a configured airspeed always wins
    fixed = core(airspeeds_mps=(16.0,))
    for v in orbit_velocities(19.0, (3.0, 1.0), 40):
        fixed._airspeed_estimators[1].observe_ground_velocity(*v)
    assert not fixed._hold_airspeeds((1, 2))
    assert fixed._params_for((1, 2), {1: 40.0, 2: 45.0}).airspeeds_mps == (16.0, 16.0)


def test_vfr_hud_reduced_into_vehicle_state() -> None:
    from gcs.vehicle import VehicleState, reduce
    from mavlink_io import MavlinkCodec, dialect

    codec = MavlinkCodec(1, 1)
    raw = codec.pack(dialect.MAVLink_vfr_hud_message(14.6, 15.9, 90, 40, 624.0, 0.1))
    (msg,) = codec.parse(raw, ("127.0.0.1", 1))
    vs = reduce(VehicleState(1), msg, 5.0)
    assert vs.vfr_hud == VfrHud(pytest.approx(14.6), pytest.approx(15.9), pytest.approx(624.0), 5.0)
    bad = codec.pack(dialect.MAVLink_vfr_hud_message(float("nan"), 15.9, 90, 40, 624.0, 0.1))
    (msg,) = codec.parse(bad, ("127.0.0.1", 1))
    assert reduce(vs, msg, 6.0).rejected == 1


@pytest.mark.slow
@pytest.mark.timeout(120)
async def test_the_planner_flies_the_airspeed_the_emulator_flies(tmp_path: Path) -> None:
    specs: list[PlannerSpec] = []

    def factory(spec: PlannerSpec) -> Planner:
        specs.append(spec)
        return StandoffPlanner(spec.params)

    rig = Rig(
        tmp_path,
        duration_s=45.0,
        planner_factory=factory,
        real_time_factor=6.0,
        wall_limit_s=100.0,
        emulator_options={
            "airspeed_mps": 19.0,
            "loiter_radius_m": 70.0,
            "wind": WindConfig(steady_ned_mps=(-3.0, 2.5, 0.0)),  # 3.9 m/s from the North-East
        },
    )
    result = await rig.run()
    dump(result)
    measured = [e for e in result.events if e["what"] == "airspeed measured: held for the planner"]
    assert {e["sysid"] for e in measured} == {1, 2}
    # held: first from VFR_HUD (EAS -> TAS), an orbit fit later replaces it only if it differs by 2 %
    assert all(abs(e["airspeed_mps"] - 19.0) < 0.5 for e in measured)
    assert len(measured) <= 4
    assert specs
    assert specs[-1].params.airspeeds_mps == (19.0, 19.0)
    planned = [t for t in result.ticks if t["sysids"] == [1, 2] and t["status"] != "no_measurement"]
    assert len(planned) >= 10
