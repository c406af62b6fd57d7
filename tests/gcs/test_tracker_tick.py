"""TrackerCore.prepare_tick and TrackerCore.finish_tick, table-driven: a scripted scene of two aircraft
and their cameras' detections, varied one fact at a time (stale telemetry, old or missing detections,
an unknown clock offset, an overridden aircraft, a planner result, a route conflict, a failure streak,
the PX4 pre-stream, an evasive target), and the outputs worked out by hand: which aircraft are
planned, the eq. (8) outputs in the paper's convention (psi = pi/2 - yaw, phi = -roll), the eq. (7)
fusion of the detections (inverse-covariance weights: 4 I and 12 I fuse to 3 I, at a quarter of the
way from the first to the second), the events, the commands in the MAVLink convention (u = -roll) and
the tick record."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from gcs import frames
from gcs.config import GcsConfig
from gcs.detections import Detection
from gcs.safety import Authority
from gcs.tracker import Phase, TickInput, TrackerCore
from gcs.vehicle import Attitude, GlobalPosition, Heartbeat, VehicleState
from mavlink_io import dialect
from planner import PlanResult, PlanStatus

ORIGIN = (35.7185, -120.7623, 250.0)
FRAME = frames.LocalFrame(frames.GeodeticOrigin(*ORIGIN))
ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED
ACTIVE = dialect.MAV_STATE_ACTIVE
GUIDED, LOITER, TAKEOFF = 15, 12, 13
K, T_MS, NOW = 10, 10_000, 1000.0
#: per aircraft: ENU position [m], MAVLink roll and yaw [rad], and its camera's target geolocation
#: (East, North [m]) with the covariance it sends [m^2]
AIRCRAFT = {
    1: ((-100.0, 0.0, 40.0), 0.1, 0.0, (10.0, 0.0), 4.0),
    2: ((100.0, 50.0, 45.0), -0.2, math.pi / 2, (20.0, 0.0), 12.0),
}
#: the outputs of eq. (8) of each aircraft: (east, north, psi, phi), psi = pi/2 - yaw, phi = -roll
ROW = {1: [-100.0, 0.0, math.pi / 2, -0.1], 2: [100.0, 50.0, 0.0, 0.2]}


def core(**sections: dict[str, Any]) -> TrackerCore:
    base: dict[str, dict[str, Any]] = {
        "origin": {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1], "alt_m": ORIGIN[2]},
        "planner": {"kind": "standoff", "altitudes_m": (40.0, 45.0), "worker": "thread"},
    }
    for name, values in sections.items():
        base.setdefault(name, {}).update(values)
    return TrackerCore(GcsConfig().with_overrides(base))


def detection(sysid: int, t_ms: int, en: tuple[float, float] | None = None) -> Detection:
    _, _, _, target, var = AIRCRAFT[sysid]
    east, north = en or target
    # a geolocation's latitude and longitude are read at height 0 (the ground plane is its alt_m)
    lat, lon, _ = FRAME.geodetic_from_enu(east, north, -ORIGIN[2])
    return Detection(sysid, lat, lon, ORIGIN[2], t_ms, cov_en_m2=np.eye(2) * var, source="mqtt")


def vehicle(sysid: int, *, age_ms: int = 0, det_age_ms: int | None = 0, mode: int = GUIDED,
            status: int = ACTIVE) -> VehicleState:
    (e, n, u), roll, yaw, _, _ = AIRCRAFT[sysid]
    lat, lon, alt = FRAME.geodetic_from_enu(e, n, u)
    t = T_MS - age_ms
    hb = Heartbeat(mode, ARMED, status, 3, 1, NOW)
    att = Attitude(roll, 0.0, yaw, t, NOW)
    pos = GlobalPosition(lat, lon, alt, u, 0.0, 0.0, 0.0, t, NOW)
    det = None if det_age_ms is None else detection(sysid, T_MS - det_age_ms)
    return VehicleState(sysid, NOW, hb, att, pos, None, NOW, det)


class OneClockKnown:
    """A ClockSync stand-in: aircraft 1's clock is the reference; aircraft 2's offset is unknown."""

    def to_reference(self, sysid: int, vehicle_ms: int | None) -> int | None:
        return vehicle_ms if sysid == 1 else None


# -- prepare_tick --------------------------------------------------------------------------------
@dataclass
class Prepare:
    name: str
    #: per aircraft: keyword arguments of vehicle()
    vehicles: dict[int, dict[str, Any]] = field(default_factory=dict)
    authority: dict[int, Authority] = field(default_factory=dict)
    #: MQTT detections (sysid, age [ms], (east, north))
    mqtt: tuple[tuple[int, int, tuple[float, float]], ...] = ()
    origin: bool = True
    clocks: Any = None
    # expected
    sysids: tuple[int, ...] = (1, 2)
    fused: tuple[float, float] | None = (12.5, 0.0)
    fused_var: float | None = 3.0
    target_measured: bool = True
    detections: tuple[tuple[int, float, str], ...] = ((1, 0.0, "mqtt"), (2, 0.0, "mqtt"))
    #: (level, what, a subset of its extra)
    events: tuple[tuple[str, str, dict[str, Any]], ...] = ()
    stale: set[int] = field(default_factory=set)
    authority_after: dict[int, Authority] = field(default_factory=dict)


STALE = "aircraft telemetry stale at the tick: left out of the plan"

PREPARE = [
    Prepare("both fresh: fused, planned together"),
    Prepare("no origin yet: nothing", origin=False, sysids=(), fused=None, fused_var=None, detections=()),
    Prepare("aircraft 2 telemetry 3 s old: left out, with its camera", vehicles={2: {"age_ms": 3000}},
            sysids=(1,), fused=(10.0, 0.0), fused_var=4.0, detections=((1, 0.0, "mqtt"),),
            events=(("warning", STALE, {"sysid": 2, "age_s": 3.0, "reason": "old telemetry"}),), stale={2}),
    Prepare("aircraft 2 telemetry exactly max_state_age_s old: still fresh", vehicles={2: {"age_ms": 1000}}),
    Prepare("aircraft 2's clock offset unknown: left out like a stale one", clocks=OneClockKnown(),
            sysids=(1,), fused=(10.0, 0.0), fused_var=4.0, detections=((1, 0.0, "mqtt"),),
            events=(("warning", STALE, {"sysid": 2, "age_s": None, "reason": "clock offset not known yet"}),),
            stale={2}),
    Prepare("aircraft 2 not flying (standby): left out, no stale event", vehicles={2: {"status": 3}},
            sysids=(1,), fused=(10.0, 0.0), fused_var=4.0, detections=((1, 0.0, "mqtt"),)),
    Prepare("aircraft 2 requesting control while not ready: back to standby", vehicles={2: {"status": 3}},
            authority={2: Authority.REQUESTING}, sysids=(1,), fused=(10.0, 0.0), fused_var=4.0,
            detections=((1, 0.0, "mqtt"),), authority_after={2: Authority.STANDBY}),
    Prepare("aircraft 2 overridden: its camera still counts, it is not planned",
            authority={2: Authority.OVERRIDDEN}, sysids=(1,)),
    Prepare("no detection at all: nothing to plan",
            vehicles={1: {"det_age_ms": None}, 2: {"det_age_ms": None}}, sysids=(), fused=None,
            fused_var=None, detections=()),
    Prepare("detections older than max_detection_age_s: not used",
            vehicles={1: {"det_age_ms": 2600}, 2: {"det_age_ms": 2600}}, sysids=(), fused=None,
            fused_var=None, detections=()),
    Prepare("detections from the future by more than 1 s (a clock mismatch): not used",
            vehicles={1: {"det_age_ms": -1100}, 2: {"det_age_ms": -1100}}, sysids=(), fused=None,
            fused_var=None, detections=()),
    Prepare("only 1.5 s old detections: held, the target output is not measured",
            vehicles={1: {"det_age_ms": 1500}, 2: {"det_age_ms": 1500}}, target_measured=False,
            detections=((1, 1.5, "mqtt"), (2, 1.5, "mqtt"))),
    Prepare("one current, one old detection: only the current one is fused",
            vehicles={2: {"det_age_ms": 1500}}, fused=(10.0, 0.0), fused_var=4.0,
            detections=((1, 0.0, "mqtt"), (2, 1.5, "mqtt"))),
    Prepare("a newer MQTT detection wins over the camera's", vehicles={2: {"det_age_ms": 500}},
            mqtt=((2, 0, (30.0, 0.0)),), fused=(15.0, 0.0), detections=((1, 0.0, "mqtt"), (2, 0.0, "mqtt2"))),
    Prepare("an older MQTT detection loses to the camera's", mqtt=((2, 500, (30.0, 0.0)),)),
    # a tick planned late (a loaded daemon, SITL sped up): pictures taken after its instant are known
    # to be later (an MQTT detection carries its time), and only the one of the instant is put at k
    Prepare("an MQTT picture taken after the tick's instant is not used: the instant's is",
            vehicles={2: {"det_age_ms": 500}}, mqtt=((2, 0, (30.0, 0.0)), (2, -200, (50.0, 0.0)),
                                                      (2, -400, (70.0, 0.0))),
            fused=(15.0, 0.0), detections=((1, 0.0, "mqtt"), (2, 0.0, "mqtt2"))),
    Prepare("an MQTT picture within a fifth of its camera's interval after the instant belongs to it",
            vehicles={2: {"det_age_ms": 500}}, mqtt=((2, 220, (50.0, 0.0)), (2, -30, (30.0, 0.0))),
            fused=(15.0, 0.0), detections=((1, 0.0, "mqtt"), (2, -0.03, "mqtt2"))),
    Prepare("... and one later than that does not", vehicles={2: {"det_age_ms": 500}},
            mqtt=((2, 200, (30.0, 0.0)), (2, -60, (50.0, 0.0))),
            fused=(15.0, 0.0), detections=((1, 0.0, "mqtt"), (2, 0.2, "mqtt2"))),
]


def _prepared(case: Prepare, c: TrackerCore) -> TickInput:
    vehicles = {s: vehicle(s, **case.vehicles.get(s, {})) for s in (1, 2)}
    for s, a in case.authority.items():
        c.authority[s] = a
    for s, age, en in case.mqtt:
        assert c.on_mqtt_detection(dataclasses.replace(detection(s, T_MS - age, en=en), source="mqtt2"))
    return c.prepare_tick(K, T_MS, vehicles, NOW, case.clocks)


@pytest.mark.parametrize("case", PREPARE, ids=[c.name for c in PREPARE])
def test_prepare_tick(case: Prepare) -> None:
    c = core()
    if not case.origin:
        c.frame = None  # neither configured nor learnt from a HOME_POSITION yet
    tick = _prepared(case, c)
    assert tick.k == K
    assert tick.t_ms == T_MS
    assert tick.sysids == case.sysids
    assert [(d.sysid, round(d.age_s, 9), d.source) for d in tick.detections] == list(case.detections)
    if case.fused is None:
        assert tick.fused_en_m is None
        assert tick.fused_cov_m2 is None
    else:
        assert tick.fused_en_m == pytest.approx(case.fused, abs=1e-6)
        assert tick.fused_cov_m2 == pytest.approx(np.eye(2) * case.fused_var)
    assert tick.target_measured is case.target_measured
    if case.sysids:
        assert tick.measurement is not None
        assert tick.spec is not None
        assert np.array(tick.uav_states) == pytest.approx(np.array([ROW[s] for s in case.sysids]), abs=1e-6)
        assert tick.measurement.uav_states == pytest.approx(np.array([ROW[s] for s in case.sysids]), abs=1e-6)
        assert tick.measurement.target_position_m == pytest.approx(case.fused, abs=1e-6)
        # the first tick of a session: the roll in force is the measured one
        assert tick.measurement.applied_roll_input_rad == pytest.approx([ROW[s][3] for s in case.sysids])
        assert tick.reset
        assert tick.history == []
        assert tick.spec.params.altitudes_m == tuple({1: 40.0, 2: 45.0}[s] for s in case.sysids)
    else:
        assert tick.measurement is None
        assert tick.spec is None
    assert len(tick.events) == len(case.events), tick.events
    for ev, (level, what, extra) in zip(tick.events, case.events, strict=True):
        assert (ev.level, ev.what) == (level, what)
        assert {k: ev.extra.get(k) for k in extra} == extra
    assert c.stale == case.stale
    for s, a in case.authority_after.items():
        assert c.authority[s] is a


def test_prepare_tick_continues_the_session_and_reports_staleness_once() -> None:
    c = core()
    first = c.prepare_tick(K, T_MS, {s: vehicle(s) for s in (1, 2)}, NOW)
    assert first.reset
    # the next tick, same team: no reset, the session goes on
    step = c.prepare_tick(K + 1, T_MS + 1000, {s: vehicle(s, age_ms=-1000, det_age_ms=-1000) for s in (1, 2)},
                          NOW + 1.0)
    assert step.sysids == (1, 2)
    assert not step.reset
    # aircraft 2 goes stale: one warning, a new session for aircraft 1 alone seeded from its window
    later = {1: vehicle(1, age_ms=-2000, det_age_ms=-2000), 2: vehicle(2, age_ms=0)}
    lost = c.prepare_tick(K + 2, T_MS + 2000, later, NOW + 2.0)
    assert lost.sysids == (1,)
    assert lost.reset
    assert [e.what for e in lost.events] == [STALE, "planner restarted"]
    assert lost.events[1].extra == {"sysids": [1], "previous": [1, 2], "seeded_ticks": 2}
    # still stale at the next tick: no second warning
    again = {1: vehicle(1, age_ms=-3000, det_age_ms=-3000), 2: vehicle(2, age_ms=0)}
    assert c.prepare_tick(K + 3, T_MS + 3000, again, NOW + 3.0).events == []
    # fresh again: one info event
    back = {s: vehicle(s, age_ms=-4000, det_age_ms=-4000) for s in (1, 2)}
    assert [e.what for e in c.prepare_tick(K + 4, T_MS + 4000, back, NOW + 4.0).events][:1] == [
        "aircraft telemetry fresh again"
    ]


def test_an_mqtt_detection_of_an_unknown_aircraft_is_refused() -> None:
    c = core()
    assert not c.on_mqtt_detection(dataclasses.replace(detection(1, T_MS), sysid=7))
    assert c.mqtt_detections == {}


# -- finish_tick ---------------------------------------------------------------------------------
def converged(rolls: tuple[float, ...], accel: tuple[float, float] | None = None,
              status: PlanStatus = PlanStatus.CONVERGED) -> PlanResult:
    return PlanResult(
        status,
        np.array(rolls),
        worst_case_target_accel_mps2=None if accel is None else np.array(accel),
        iterations=12,
        attempts=1,
        first_attempt_converged=True,
        solve_time_s=0.25,
    )


@dataclass
class Finish:
    name: str
    result: PlanResult | None
    phase: Phase = Phase.ENGAGED
    authority: Authority = Authority.CONTROLLED
    mode: int = GUIDED
    profile: str = "ardupilot"
    failures: int = 0
    evasive: bool = False
    held_accel_ned: tuple[float, float] | None = None
    route_conflicts: frozenset[int] = frozenset()
    planner_building: bool = False
    # expected
    phase_after: Phase = Phase.ENGAGED
    events: tuple[str, ...] = ()
    commands: dict[int, float] = field(default_factory=dict)
    prestream: dict[int, float] = field(default_factory=dict)
    mode_requests: tuple[int, ...] = ()
    release: tuple[int, ...] = ()
    authority_after: dict[int, Authority] = field(default_factory=dict)
    evasive_ned: tuple[float, float] | None = None
    evasive_source: str | None = None
    status: str = "converged"


LIMIT = math.radians(35.0)
DISENGAGED = "disengaged"
FINISH = [
    Finish("idle, everything ready: engages (no commands before a plan)", None, phase=Phase.IDLE,
           authority=Authority.STANDBY, events=("engaging",), release=(1, 2), status="no_measurement"),
    Finish("latched: stays latched, nothing commanded", converged((0.2, -0.1)), phase=Phase.LATCHED,
           phase_after=Phase.LATCHED, release=(1, 2)),
    Finish("engaged, controlled: commands u = -roll", converged((0.2, -0.1)), commands={1: -0.2, 2: 0.1}),
    Finish("engaged, commands beyond the roll limit: clamped", converged((1.0, -2.0)),
           commands={1: -LIMIT, 2: LIMIT}),
    Finish("engaged, a NaN command: not sent, that aircraft released", converged((0.2, math.nan)),
           commands={1: -0.2}, release=(2,)),
    Finish("standby in a hand-over mode (LOITER): control requested, nothing sent yet",
           converged((0.2, -0.1)), authority=Authority.STANDBY, mode=LOITER, mode_requests=(1, 2),
           release=(1, 2),
           authority_after={1: Authority.REQUESTING, 2: Authority.REQUESTING}),
    Finish("standby in TAKEOFF: never taken over", converged((0.2, -0.1)), authority=Authority.STANDBY,
           mode=TAKEOFF, release=(1, 2), authority_after={1: Authority.STANDBY, 2: Authority.STANDBY}),
    Finish("PX4 standby in AUTO.LOITER: requested and pre-streamed, not released", converged((0.2, -0.1)),
           profile="px4", authority=Authority.STANDBY, mode=(3 << 24) | (4 << 16),
           mode_requests=(1, 2), prestream={1: -0.2, 2: 0.1},
           authority_after={1: Authority.REQUESTING, 2: Authority.REQUESTING}),
    Finish("aircraft 2's routes conflict: neither commanded nor asked for", converged((0.2, -0.1)),
           route_conflicts=frozenset({2}), commands={1: -0.2}, release=(2,)),
    Finish("a fallback solve is flown and counted as a failure",
           converged((0.2, -0.1), status=PlanStatus.FALLBACK), failures=3, commands={1: -0.2, 2: 0.1},
           status="fallback"),
    Finish("the fifth failure in a row: disengaged and latched",
           converged((0.2, -0.1), status=PlanStatus.FAILED), failures=4, phase_after=Phase.LATCHED,
           events=(DISENGAGED,), release=(1, 2), status="failed",
           authority_after={1: Authority.STANDBY, 2: Authority.STANDBY}),
    Finish("warming up: not a failure", PlanResult(PlanStatus.WARMING_UP, None), failures=4, release=(1, 2),
           status="warming_up"),
    Finish("a converged solve after failures: the streak ends", converged((0.2, -0.1)), failures=4,
           commands={1: -0.2, 2: 0.1}),
    Finish("evasive target: d* East-North (1, -0.5) goes North-East (-0.5, 1)",
           converged((0.2, -0.1), (1.0, -0.5)), evasive=True, commands={1: -0.2, 2: 0.1},
           evasive_ned=(-0.5, 1.0), evasive_source="converged"),
    Finish("evasive target, no d* this tick: the last one held", converged((0.2, -0.1)), evasive=True,
           held_accel_ned=(-0.5, 1.0), commands={1: -0.2, 2: 0.1}, evasive_ned=(-0.5, 1.0),
           evasive_source="held"),
    Finish("evasive target, non-finite d*: the last one held", converged((0.2, -0.1), (math.nan, 0.0)),
           evasive=True, held_accel_ned=(0.25, 0.0), commands={1: -0.2, 2: 0.1}, evasive_ned=(0.25, 0.0),
           evasive_source="held"),
    Finish("evasive target, none ever sent, no d*: nothing", converged((0.2, -0.1)), evasive=True,
           commands={1: -0.2, 2: 0.1}),
    Finish("not an evasive target: d* is not sent", converged((0.2, -0.1), (1.0, -0.5)),
           commands={1: -0.2, 2: 0.1}),
    Finish("planner still building: recorded so", None, planner_building=True, release=(1, 2),
           status="planner_building"),
]


@pytest.mark.parametrize("case", FINISH, ids=[c.name for c in FINISH])
def test_finish_tick(case: Finish) -> None:
    c = core(engagement={"profile": case.profile, "evasive_target": case.evasive})
    vehicles = {s: vehicle(s, mode=case.mode) for s in (1, 2)}
    tick = c.prepare_tick(K, T_MS, vehicles, NOW)
    assert tick.sysids == (1, 2)
    c.phase = case.phase
    c.authority.update(dict.fromkeys((1, 2), case.authority))
    c.failures.consecutive = case.failures
    c._evasive_accel_ned = case.held_accel_ned
    actions = c.finish_tick(tick, case.result, vehicles, NOW, route_conflicts=case.route_conflicts,
                            trigger="wall", planner_building=case.planner_building,
                            clock_offsets_ms={1: 0, 2: -37_200})
    assert c.phase is case.phase_after
    assert [e.what for e in actions.events] == list(case.events)
    assert actions.disengaged is (DISENGAGED in case.events)
    assert dict(actions.commands_mav_rad) == pytest.approx(case.commands)
    assert dict(actions.prestream_mav_rad) == pytest.approx(case.prestream)
    assert actions.mode_requests == case.mode_requests
    assert actions.release == case.release
    for s, a in case.authority_after.items():
        assert c.authority[s] is a
    if case.evasive_ned is None:
        assert actions.evasive_accel_ned is None
    else:
        assert actions.evasive_accel_ned == pytest.approx(case.evasive_ned)
    # ArduPilot: each commanded aircraft loiters on the fused target at its planned altitude
    if case.profile == "ardupilot":
        altitudes = {1: 40.0, 2: 45.0}
        expected_points = {s: FRAME.geodetic_from_enu(12.5, 0.0, altitudes[s]) for s in case.commands}
        assert set(actions.loiter_points) == set(expected_points)
        for s, point in actions.loiter_points.items():
            assert point == pytest.approx(expected_points[s], abs=1e-7)
    else:
        assert dict(actions.loiter_points) == {}
    record = actions.record
    commanded = tuple(s for s in (1, 2) if s in case.commands)
    assert record.k == K
    assert record.t_s == 10.0
    assert record.phase == case.phase_after.value
    assert record.sysids == (1, 2)
    assert record.commanded_sysids == commanded
    assert record.engaged is bool(commanded)
    if commanded == (1, 2):
        assert record.roll_cmd_mav_rad == pytest.approx((case.commands[1], case.commands[2]))
        assert record.roll_cmd_paper_rad == pytest.approx([-case.commands[1], -case.commands[2]])
    else:
        assert record.roll_cmd_mav_rad is None
        assert record.roll_cmd_paper_rad is None
    assert record.status == case.status
    assert record.evasive_accel_source == case.evasive_source
    assert record.tick_trigger == "wall"
    assert record.clock_offsets_ms == ((1, 0), (2, -37_200))
    assert record.latency_s is None  # the shell's to measure
    assert record.fused_target_en_m == pytest.approx((12.5, 0.0), abs=1e-6)
    assert np.array(record.uav_states) == pytest.approx(np.array([ROW[1], ROW[2]]), abs=1e-6)
    if case.result is None:
        assert (record.iterations, record.attempts, record.solve_time_s) == (0, 0, 0.0)
    elif case.result.status is not PlanStatus.WARMING_UP:
        assert (record.iterations, record.attempts, record.solve_time_s) == (12, 1, 0.25)


def test_a_finished_tick_is_immutable() -> None:
    c = core()
    vehicles = {s: vehicle(s) for s in (1, 2)}
    actions = c.finish_tick(c.prepare_tick(K, T_MS, vehicles, NOW), None, vehicles, NOW)
    with pytest.raises(dataclasses.FrozenInstanceError):
        actions.record.status = "converged"  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        actions.release = ()  # type: ignore[misc]
    assert dataclasses.replace(actions.record, latency_s=0.01).latency_s == 0.01
    assert actions.record.latency_s is None


# -- the shell's other decisions -----------------------------------------------------------------
LINK_CASES = [
    # (connected before, heard last [s before now], component heard now or None, connected after, events)
    ("first autopilot message connects", False, None, 1, True, ["aircraft connected"]),
    ("a camera message does not connect", False, None, 100, False, []),
    ("already connected: no event", True, 0.5, 1, True, []),
    ("silent for longer than link_timeout_s: lost", True, 3.5, None, False, ["aircraft link lost"]),
    ("silent for exactly link_timeout_s: still up", True, 3.0, None, True, []),
    ("not connected and silent: no second loss", False, 10.0, None, False, []),
]


@pytest.mark.parametrize(("before", "silence_s", "component", "after", "events"),
                         [c[1:] for c in LINK_CASES], ids=[c[0] for c in LINK_CASES])
def test_link_up_and_down(before: bool, silence_s: float | None, component: int | None, after: bool,
                          events: list[str]) -> None:
    c = core()
    c.connected[1] = before
    seen = []
    if component is not None:
        ev = c.on_heard(1, component)
        seen += [] if ev is None else [ev.what]
    if silence_s is not None:
        vs = dataclasses.replace(vehicle(1), last_heard_s=NOW - silence_s)
        lost = c.links_lost({1: vs}, NOW)
        assert [s for s, _ in lost] == ([1] if "aircraft link lost" in events else [])
        seen += [ev.what for _, ev in lost]
        if lost:
            assert lost[0][1].extra == {"sysid": 1, "silence_s": pytest.approx(silence_s)}
    assert seen == events
    assert c.connected[1] is after


MAY_COMMAND = [
    # (authority, HEARTBEAT mode, profile, route conflicted, may command)
    ("controlled in GUIDED", Authority.CONTROLLED, GUIDED, "ardupilot", False, True),
    ("controlled, mode changed by a pilot", Authority.CONTROLLED, LOITER, "ardupilot", False, False),
    ("controlled, conflicting routes", Authority.CONTROLLED, GUIDED, "ardupilot", True, False),
    ("standby", Authority.STANDBY, GUIDED, "ardupilot", False, False),
    ("requesting (ArduPilot: no pre-stream)", Authority.REQUESTING, LOITER, "ardupilot", False, False),
    ("requesting (PX4: pre-stream)", Authority.REQUESTING, (3 << 24) | (4 << 16), "px4", False, True),
    ("overridden", Authority.OVERRIDDEN, GUIDED, "ardupilot", False, False),
]


@pytest.mark.parametrize(("authority", "mode", "profile", "conflicted", "expected"),
                         [c[1:] for c in MAY_COMMAND], ids=[c[0] for c in MAY_COMMAND])
def test_may_command(authority: Authority, mode: int, profile: str, conflicted: bool, expected: bool) -> None:
    c = core(engagement={"profile": profile})
    c.authority[1] = authority
    assert c.may_command(1, vehicle(1, mode=mode), conflicted) is expected
    assert c.may_command(1, None, conflicted) is (expected and authority is Authority.REQUESTING)


@pytest.mark.parametrize(("profile", "setting", "mode"), [
    ("ardupilot", "loiter", (12, 0)), ("ardupilot", "rtl", (11, 0)), ("ardupilot", "none", None),
    ("px4", "loiter", (4, 3)), ("px4", "rtl", (4, 5)),
])
def test_fallback_mode(profile: str, setting: str, mode: tuple[int, int] | None) -> None:
    assert core(engagement={"profile": profile}, safety={"disengage_mode": setting}).fallback_mode() == mode


AWAITED = [
    # (latest detection [ms], camera interval [ms], awaited at the tick of 10 000 ms)
    ("5 Hz camera, the tick's detection not here yet", 9_800, 200, True),
    ("the tick's detection already here", 10_000, 200, False),
    ("free-running 10 Hz camera, next one 70 ms after the tick", 9_970, 100, False),
    ("next one within a fifth of an interval after the tick", 9_820, 200, True),
    ("camera period not known yet", 9_800, None, False),
    ("silent camera (last one 1 s ago)", 9_000, 200, False),
    ("no detection at all", None, 200, False),
]


@pytest.mark.parametrize(("det_ms", "interval_ms", "awaited"), [c[1:] for c in AWAITED],
                         ids=[c[0] for c in AWAITED])
def test_detections_awaited(det_ms: int | None, interval_ms: int | None, awaited: bool) -> None:
    det_age = None if det_ms is None else T_MS - det_ms
    vs = dataclasses.replace(vehicle(2, det_age_ms=det_age), detection_interval_ms=interval_ms)
    c = core()
    assert c.detections_awaited({2: vs}, T_MS) == ([2] if awaited else [])
    # on a clock whose offset is unknown, nothing can be placed on the timeline: nothing awaited
    assert c.detections_awaited({2: vs}, T_MS, OneClockKnown()) == []  # type: ignore[arg-type]


class AircraftTwoAhead:
    """A ClockSync stand-in: aircraft 2's clock reads 37.2 s more than the reference."""

    def to_reference(self, sysid: int, vehicle_ms: int | None) -> int | None:
        return None if vehicle_ms is None else vehicle_ms - (37_200 if sysid == 2 else 0)


def _on_clock(vs: VehicleState, offset_ms: int) -> VehicleState:
    """``vs`` with every time on a clock ``offset_ms`` ahead of the reference."""
    assert vs.attitude is not None
    assert vs.position is not None
    assert vs.detection is not None
    det = dataclasses.replace(vs.detection, time_boot_ms=vs.detection.time_boot_ms + offset_ms)
    return dataclasses.replace(
        vs,
        attitude=dataclasses.replace(vs.attitude, time_boot_ms=vs.attitude.time_boot_ms + offset_ms),
        position=dataclasses.replace(vs.position, time_boot_ms=vs.position.time_boot_ms + offset_ms),
        detection=det,
        recent_detections=(det,),
    )


def later(vs: VehicleState, dt_ms: int, dets_ms: tuple[int, ...], offset_ms: int) -> VehicleState:
    """``vs`` ``dt_ms`` later: its telemetry moved on, and detections taken at ``dets_ms`` (reference
    timeline) came in."""
    assert vs.attitude is not None
    assert vs.position is not None
    att = dataclasses.replace(vs.attitude, roll_rad=vs.attitude.roll_rad + 0.3,
                              time_boot_ms=vs.attitude.time_boot_ms + dt_ms, received_s=NOW + 0.05)
    pos = dataclasses.replace(vs.position, lat_deg=vs.position.lat_deg + 1e-4,
                              time_boot_ms=vs.position.time_boot_ms + dt_ms, received_s=NOW + 0.05)
    recent = (*vs.recent_detections, *(detection(vs.sysid, t + offset_ms) for t in dets_ms))
    return dataclasses.replace(
        vs, attitude=att, position=pos, detection=recent[-1], recent_detections=recent,
        last_heard_s=NOW + 0.05, camera_heard_s=NOW + 0.05 if dets_ms else vs.camera_heard_s,
        detection_interval_ms=100 if dets_ms else vs.detection_interval_ms,
    )


STATES_AT_TICK = [
    # (case, detections arriving after the trigger [ms, reference], the one taken (index) or None)
    ("nothing new from the camera: the trigger's state", (), None),
    ("the tick's detection came during the wait: taken", (T_MS,), 0),
    ("a late one from before the instant: taken", (T_MS - 50,), 0),
    ("within the awaited margin (a fifth of the 100 ms interval)", (T_MS + 20,), 0),
    ("a later instant's only: not at time k", (T_MS + 100,), None),
    ("read late: the tick's, then three more; the tick's is taken",
     (T_MS, T_MS + 100, T_MS + 200, T_MS + 300), 0),
]


@pytest.mark.parametrize("offset_ms", [0, 37_200], ids=["one clock", "aircraft 2 ahead 37.2 s"])
@pytest.mark.parametrize(("dets_ms", "taken"), [c[1:] for c in STATES_AT_TICK],
                         ids=[c[0] for c in STATES_AT_TICK])
def test_states_at_tick_keep_the_instants_telemetry(dets_ms: tuple[int, ...], taken: int | None,
                                                     offset_ms: int) -> None:
    """Telemetry is the trigger's (the tick's instant) even when 300 ms more of it arrived (an
    emulator not held at the tick, a busy daemon); of the detections that came since, the newest
    taken no later than the tick (plus the awaited margin) is used, its time mapped from aircraft
    2's own clock."""
    clocks = AircraftTwoAhead() if offset_ms else None
    shift = {1: 0, 2: offset_ms}
    at_trigger = {s: _on_clock(vehicle(s, det_age_ms=200), shift[s]) for s in (1, 2)}
    latest = {s: later(at_trigger[s], 300, dets_ms, shift[s]) for s in (1, 2)}
    states = core().states_at_tick(at_trigger, latest, T_MS, clocks)  # type: ignore[arg-type]
    assert set(states) == {1, 2}
    for s in (1, 2):
        assert states[s].attitude == at_trigger[s].attitude
        assert states[s].position == at_trigger[s].position
        assert states[s].heartbeat == at_trigger[s].heartbeat
        if taken is None:
            assert states[s] == at_trigger[s]
        else:
            det = latest[s].recent_detections[1 + taken]
            assert states[s].detection == det
            assert states[s].recent_detections == latest[s].recent_detections[: 2 + taken]
            assert states[s].detection_interval_ms == 100
            assert states[s].camera_heard_s == latest[s].camera_heard_s


def test_states_at_tick_take_the_latest_when_the_telemetry_did_not_move() -> None:
    """Live, nothing ran on: the latest states, whatever came meanwhile (a detection stamped 60 ms
    after the telemetry by its arrival, a heartbeat); an aircraft not at the tick's instant when the
    tick was found (heard right after the first one) is taken from its latest if that is of the
    tick's period, and left as it was when it is already a later period's (a queue of ticks)."""
    at_trigger = {1: vehicle(1, det_age_ms=200), 2: vehicle(2, age_ms=900, det_age_ms=1000)}
    hb = dataclasses.replace(at_trigger[1].heartbeat, custom_mode=LOITER)  # type: ignore[arg-type]
    det = detection(1, T_MS + 60)
    latest = {
        1: dataclasses.replace(at_trigger[1], detection=det, recent_detections=(det,), heartbeat=hb),
        2: vehicle(2, age_ms=-10),  # its telemetry of the tick's instant (10 ms after it)
    }
    states = core().states_at_tick(at_trigger, latest, T_MS)
    assert states == latest
    ahead = {1: latest[1], 2: vehicle(2, age_ms=-1000)}  # aircraft 2 already at the next tick
    assert core().states_at_tick(at_trigger, ahead, T_MS) == {1: latest[1], 2: at_trigger[2]}
    absent = {1: at_trigger[1]}  # aircraft 2 first heard after the trigger
    assert core().states_at_tick(absent, latest, T_MS) == latest
    # the next instant's ATTITUDE came (its GLOBAL_POSITION_INT not yet): the trigger's state, whose
    # attitude is of the tick's instant, with the detection that came
    assert at_trigger[1].attitude is not None
    att = dataclasses.replace(at_trigger[1].attitude, roll_rad=0.5, time_boot_ms=T_MS + 100)
    own = detection(1, T_MS)
    half = {
        1: dataclasses.replace(latest[1], attitude=att, detection=own, recent_detections=(own,)),
        2: latest[2],
    }
    moved = core().states_at_tick(at_trigger, half, T_MS)
    assert moved[1].attitude == at_trigger[1].attitude
    assert moved[1].detection is own
