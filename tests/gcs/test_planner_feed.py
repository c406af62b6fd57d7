"""What the daemon hands to the planner, checked against an independent producer of the same input:
planner.simulation.TruthSimulation.measure() started from the emulator's TRUE state at the same tick
(the paper's own measurement model, eq. 5-8). Closed loop with the real emulator (in-process,
lockstep, kinematic); the planner is the standoff baseline wrapped to record every call."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from emulator_kit import Rig

from gcs.planning import PlannerSpec
from planner import Measurement, Planner, PlanResult
from planner.baselines import StandoffPlanner
from planner.simulation import TruthSimulation

# a run is bounded by Rig.wall_limit_s; the timeout turns any hang into a failure, not a stuck suite
pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


class RecordingPlanner:
    """The standoff baseline, recording (spec, measurement) of every step (None: a reset)."""

    def __init__(self, spec: PlannerSpec, calls: list[tuple[PlannerSpec, Measurement | None]]) -> None:
        self.spec = spec
        self.inner = StandoffPlanner(spec.params)
        self.calls = calls

    def reset(self) -> None:
        self.calls.append((self.spec, None))
        self.inner.reset()

    def step(self, measurement: Measurement) -> PlanResult:
        self.calls.append((self.spec, measurement))
        return self.inner.step(measurement)


def truth_paper_state(truth: list[dict[str, Any]], t_s: float, sysids: list[int]) -> np.ndarray:
    """x_k of eq. (2)-(4) in the planner frame from the emulator's truth log at ``t_s``."""
    key = round(t_s, 1)
    rows = {(round(r["t_s"], 1), r.get("sysid")): r for r in truth if r["kind"] in ("aircraft", "target")}
    x = []
    for s in sysids:
        a = rows[(key, s)]
        x += [a["east_m"], a["north_m"], math.pi / 2.0 - a["yaw_rad"], -a["roll_rad"]]
    tgt = rows[(key, None)]
    x += [tgt["east_m"], tgt["north_m"], tgt["v_east_mps"], tgt["v_north_mps"]]
    return np.array(x)


async def test_daemon_feeds_the_planner_what_the_measurement_model_produces(tmp_path: Path) -> None:
    recorded: list[tuple[PlannerSpec, Measurement | None]] = []

    def factory(spec: PlannerSpec) -> Planner:
        return RecordingPlanner(spec, recorded)

    # altitudes NOT configured: the daemon must take them from telemetry (height above the ground
    # plane of the detections), as the emulator flies them (40 and 45 m)
    rig = Rig(tmp_path, duration_s=80.0, planner_factory=factory)
    result = await rig.run()
    ticks = {t["k"]: t for t in result.ticks}
    planned = [t for t in result.ticks if t["sysids"] == [1, 2] and t["status"] != "no_measurement"]
    # a new session is seeded with its window (gcs.window) right after its reset: those are not ticks
    sessions = ("planner started", "planner restarted")
    seeded = [e["seeded_ticks"] for e in result.events if e["what"] in sessions]
    calls: list[tuple[PlannerSpec, Measurement]] = []
    skip = 0
    for spec_, m in recorded:
        if m is None:
            skip = seeded.pop(0) if seeded else 0
        elif skip:
            skip -= 1
        else:
            calls.append((spec_, m))
    assert not seeded
    assert len(calls) == len(planned)
    assert len(calls) >= 60
    spec = calls[-1][0]
    # parameters: altitudes from telemetry, units and period; the time budget fits in the tick
    assert spec.params.altitudes_m == pytest.approx((40.0, 45.0), abs=2.0)  # 10-tick mean of GPS heights
    assert spec.params.sample_period_s == 1.0
    assert spec.params.max_roll_rad == pytest.approx(math.radians(35.0))
    cfg = rig.config()
    budget = spec.options.time_budget_s
    assert budget == cfg.planner.time_budget_s
    assert budget + cfg.engagement.detection_wait_s + cfg.engagement.tick_wait_s < spec.params.sample_period_s
    noise = spec.params.noise
    psi_offsets = []
    cov_ratio, axis_err = [], []
    for (_, m), tick in zip(calls, planned, strict=True):
        t_s = tick["t_s"]
        if t_s < 25.0:
            continue
        x = truth_paper_state(result.truth, t_s, [1, 2])
        sim = TruthSimulation(spec.params, initial_state=x, seed=tick["k"])
        draws = [sim.measure() for _ in range(40)]
        y = np.array([d.uav_states for d in draws])
        # aircraft states: same frame, units and signs, within the telemetry noise (4 sigma)
        sig = np.array([noise.sigma_position_m] * 2 + [noise.sigma_euler_rad] * 2)
        diff = m.uav_states - y.mean(axis=0)
        diff[:, 2] = (diff[:, 2] + math.pi) % (2 * math.pi) - math.pi  # heading compared modulo 2 pi
        assert np.all(np.abs(diff) < 4.0 * sig + np.array([1.0, 1.0, 0.02, 0.02])), (t_s, diff)
        psi_offsets.append(m.uav_states[:, 2] - x[[2, 6]])
        # fused target position and its covariance (eq. 7) of the same geometry
        cov_sim = np.mean([d.target_covariance_m2 for d in draws], axis=0)
        assert m.target_covariance_m2 is not None
        err = m.target_position_m - x[8:10]
        assert float(err @ np.linalg.solve(cov_sim, err)) < 25.0  # chi^2(2) far tail
        cov_ratio.append(np.trace(m.target_covariance_m2) / np.trace(cov_sim))
        wd, vd = np.linalg.eigh(m.target_covariance_m2)
        _, vs = np.linalg.eigh(cov_sim)
        if wd[1] > 2.0 * wd[0]:  # elongated: the long axes must agree (East-North order, not N-E)
            axis_err.append(math.degrees(math.acos(min(1.0, abs(float(vd[:, 1] @ vs[:, 1]))))))
        # the applied input: the command of the previous tick when the daemon commanded then, else
        # the measured roll (what TruthSimulation reports as applied for a plant on its own autopilot)
        prev = ticks.get(tick["k"] - 1)
        if prev is not None and prev["commanded_sysids"] == [1, 2]:
            assert m.applied_roll_input_rad == pytest.approx(prev["roll_cmd_paper_rad"], abs=1e-12)
        else:
            assert m.applied_roll_input_rad == pytest.approx(m.uav_states[:, 3], abs=1e-12)
    assert len(psi_offsets) >= 40
    # heading unwrapped: continuous tick to tick (no 2 pi jumps) and a whole number of turns from truth
    offsets = np.array(psi_offsets)
    turns = offsets / (2 * math.pi)
    assert np.all(np.abs(turns - np.round(turns)) < 0.05)
    psi = np.array([m.uav_states[:, 2] for _, m in calls])
    assert np.all(np.abs(np.diff(psi, axis=0)) < 1.0)  # |psi'| <= g tan(35 deg)/s = 0.46 rad/s
    assert float(np.median(cov_ratio)) == pytest.approx(1.0, rel=0.5)
    assert axis_err
    assert float(np.median(axis_err)) < 15.0
