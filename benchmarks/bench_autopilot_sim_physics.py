"""Physics figures of the emulator: real-time factor, roll time constant, turn radius, altitude hold.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/bench_autopilot_sim_physics.py [--seconds 60]``.
Times are wall-clock on a shared machine: expect noise while others run.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from autopilot_sim import (
    ROLL_TIME_CONSTANT_S,
    Aircraft,
    AircraftConfig,
    CameraConfig,
    ConstantVelocityConfig,
    ConstantVelocityTarget,
    GimbalCamera,
    LoopTargets,
    Wind,
    WindConfig,
    identify_roll_time_constant,
    orbit_loop_targets,
)
from autopilot_sim.aircraft import AirframeKind


def real_time_factor(kind: AirframeKind, seconds: float, gusts: bool) -> tuple[float, float]:
    """Two aircraft orbiting + target + two cameras at 5 Hz, physics at 100 Hz.

    Returns simulated seconds per wall-clock second and per CPU second of this process (the latter
    is less sensitive to other people's load on a shared machine).
    """
    acs = [
        Aircraft(AircraftConfig(airframe=kind, north_m=60.0 * j, altitude_m=40.0 + 5 * j)) for j in range(2)
    ]
    winds = [Wind(WindConfig(steady_ned_mps=(3.0, 0.0, 0.0), gusts=gusts, seed=1), j) for j in range(2)]
    cams = [GimbalCamera(CameraConfig(seed=2), j) for j in range(2)]
    target = ConstantVelocityTarget(ConstantVelocityConfig(v_east_mps=7.5))
    dt = 0.01
    n = round(seconds / dt)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(n):
        tg = target.step(dt)
        for j, ac in enumerate(acs):
            s = ac.state
            w = winds[j].step(dt, s.airspeed_mps, s.yaw_rad)
            s = ac.step(dt, orbit_loop_targets(s, tg.north_m, tg.east_m, 60.0, j == 0, 40.0 + 5 * j, 15.0), w)
            if k % 20 == 0:
                cams[j].measure(s, tg)
    return seconds / (time.perf_counter() - t0), seconds / (time.process_time() - c0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per RTF run")
    args = ap.parse_args()

    for step_deg in (10.0, 20.0, 30.0):
        fit = identify_roll_time_constant(step_rad=math.radians(step_deg))
        print(
            f"roll step {step_deg:4.0f} deg: tau = {fit.time_constant_s:.3f} s (alpha_phi = "
            f"{1 / fit.time_constant_s:.2f} 1/s), gain {fit.gain:.3f}, rms residual "
            f"{math.degrees(fit.rms_residual_rad):.2f} deg"
        )
    print(f"documented ROLL_TIME_CONSTANT_S = {ROLL_TIME_CONSTANT_S} s")

    ac = Aircraft(AircraftConfig())
    t = LoopTargets(roll_rad=math.radians(30.0), course_rad=None, altitude_m=40.0, airspeed_mps=15.0)
    pts, alt_err, speeds = [], 0.0, []
    for k in range(4000):
        s = ac.step(0.01, t)
        alt_err = max(alt_err, abs(s.altitude_m - 40.0))
        if k >= 1500:
            pts.append((s.north_m, s.east_m))
            speeds.append(s.groundspeed_mps)
    # Algebraic (Kasa) least-squares circle fit of the ground track.
    a = np.array([[2 * n, 2 * e, 1.0] for n, e in pts])
    b = np.array([n * n + e * e for n, e in pts])
    (cn, ce, c), *_ = np.linalg.lstsq(a, b, rcond=None)
    radius = math.sqrt(c + cn * cn + ce * ce)
    v = sum(speeds) / len(speeds)
    expected = v**2 / (9.81 * math.tan(math.radians(30.0)))
    print(
        f"30 deg bank turn: radius {radius:.2f} m vs V^2/(g tan phi) = {expected:.2f} m "
        f"({100 * (radius / expected - 1):+.2f} %), max altitude error {alt_err:.2f} m"
    )

    runs: tuple[tuple[AirframeKind, bool], ...] = (("6dof", False), ("6dof", True), ("kinematic", False))
    for kind, gusts in runs:
        wall, cpu = real_time_factor(kind, args.seconds, gusts)
        print(
            f"RTF {kind:9s} gusts={gusts!s:5s}: {wall:6.1f}x real time (wall), {cpu:6.1f}x per CPU second "
            "(2 aircraft + target + 2 cameras, 100 Hz)"
        )


if __name__ == "__main__":
    main()
