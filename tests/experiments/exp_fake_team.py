"""A stand-in emulator for the sweep tests: N aircraft (``--aircraft``) whose orbit radius depends on
``--seed``, so each (N, seed) has its own known metrics; the daemon is exp_fake_programs' stand-in.

    python exp_fake_team.py daemon run --config gcs.toml
    python exp_fake_team.py emulator ... --aircraft N --seed S --truth-log PATH --duration S

``--mode=M`` right after ``emulator`` (the test puts it in the argv prefix, so one cluster serves every
mode): ``ok``; ``fail_seed_3`` (seed 3 exits with status 2); ``kill_worker_once`` (the first
attempt of seed 2 SIGKILLs its parent, the process running the task, then hangs like an emulator
whose worker is gone; the next attempt runs normally).
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from exp_fake_programs import daemon
from exp_synthetic import Scene, moving_with, write_logs

MODE = "ok"


def orbit_radius_m(seed: int, j: int) -> float:
    return 50.0 + 10.0 * seed + 15.0 * j


def emulator(argv: list[str]) -> int:
    global MODE
    if argv and argv[0].startswith("--mode="):
        MODE = argv.pop(0).split("=", 1)[1]
    truth = Path(argv[argv.index("--truth-log") + 1])
    (truth.parent / "emulator.pid").write_text(str(os.getpid()))
    duration = float(argv[argv.index("--duration") + 1])
    seed = int(argv[argv.index("--seed") + 1])
    n = int(argv[argv.index("--aircraft") + 1])
    altitudes = [float(h) for h in argv[argv.index("--altitudes") + 1].split(",")]
    if MODE == "fail_seed_3" and seed == 3:
        print("fake emulator: seed 3 always fails", file=sys.stderr)
        return 2
    marker = truth.parent / "killed_worker_once"
    if MODE == "kill_worker_once" and seed == 2 and not marker.exists():
        marker.write_text(str(os.getppid()))
        (truth.parent / "orphan.pid").write_text(str(os.getpid()))
        os.kill(os.getppid(), signal.SIGKILL)
        time.sleep(60)  # orphaned: the retry must stop it (experiments.executors.stop_leftovers)
        return 0

    def target(t: float) -> tuple[float, float]:
        return (7.5 * t, 0.0)

    def uav(j: int):  # type: ignore[no-untyped-def]
        r, phase = orbit_radius_m(seed, j), 2.0 * math.pi * j / n
        return moving_with(target, lambda t: (r * math.cos(t / 5 + phase), r * math.sin(t / 5 + phase)))

    scene = Scene(
        target_en=target, uav_en=[uav(j) for j in range(n)], altitudes_m=altitudes[:n],
        estimate_offset_en=lambda t: (3.0, 4.0 + seed), fused_offset_en=lambda t: (0.0, 2.0),
        duration_s=duration, truth_rate_hz=2.0, solve_time_s=lambda k: 0.001 * (n + (k % 5)),
    )
    write_logs(scene, truth.parent)
    return 0


if __name__ == "__main__":
    which = sys.argv[1]
    sys.exit(daemon(sys.argv[2:]) if which == "daemon" else emulator(sys.argv[2:]))
