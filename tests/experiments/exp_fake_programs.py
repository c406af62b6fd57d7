"""Stand-ins for ``gcs run`` and ``autopilot-sim`` to test the orchestration (not the physics).

    python exp_fake_programs.py daemon run --config gcs.toml
    python exp_fake_programs.py emulator ... --truth-log PATH ... --duration S

The fake daemon binds the address from its config (port 0: the kernel picks), reports it in its
``daemon started`` line on stderr as ``gcs run`` does, and waits for SIGINT; the fake emulator writes a
synthetic truth log and run log (a scene with known metrics) and exits. FAKE_MODE selects a failure:
``emulator_hangs``, ``daemon_crashes``, ``daemon_never_binds``, ``emulator_fails``.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import sys
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from exp_synthetic import Scene, moving_with, write_logs

MODE = os.environ.get("FAKE_MODE", "ok")


def daemon(argv: list[str]) -> int:
    config = tomllib.loads(Path(argv[argv.index("--config") + 1]).read_text())
    host, _, port = config["link"]["listen"][0].rpartition(":")
    if MODE == "daemon_crashes":
        print("fake daemon: planner exploded", file=sys.stderr)
        return 3
    if MODE == "daemon_never_binds":
        time.sleep(60)
        return 0
    stop = False

    def on_sigint(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, on_sigint)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, int(port)))
        bound = s.getsockname()[1]
        started = f"INFO gcs.daemon: daemon started {{'listen': ['{host}:{bound}']}}"
        print(started, file=sys.stderr, flush=True)
        Path(argv[argv.index("--config") + 1]).with_name("daemon_port").write_text(str(bound))
        print("INFO gcs.daemon: planner ready", file=sys.stderr, flush=True)
        s.settimeout(0.05)
        for _ in range(20 * 120):  # bounded: at most two minutes
            if stop:
                break
            with contextlib.suppress(TimeoutError):
                s.recvfrom(2048)
    Path(argv[argv.index("--config") + 1]).with_name("daemon_stopped_cleanly").write_text("yes")
    return 0


def emulator(argv: list[str]) -> int:
    truth = Path(argv[argv.index("--truth-log") + 1])
    duration = float(argv[argv.index("--duration") + 1])
    (truth.parent / "emulator.pid").write_text(str(os.getpid()))
    if MODE == "emulator_hangs":
        time.sleep(120)
        return 0
    if MODE == "emulator_fails":
        print("fake emulator: bad flag", file=sys.stderr)
        return 2

    def target(t: float) -> tuple[float, float]:
        return (7.5 * t, 0.0)

    scene = Scene(
        target_en=target,
        uav_en=[moving_with(target, lambda t: (30.0, 0.0)),
                moving_with(target, lambda t: (80.0 * math.cos(t / 5), 80.0 * math.sin(t / 5)))],
        estimate_offset_en=lambda t: (3.0, 4.0),
        fused_offset_en=lambda t: (0.0, 2.0),
        duration_s=duration,
        truth_rate_hz=2.0,
        wind_en_mps=(3.0, 0.0),
        wind_estimate_en=lambda t: (3.0 * (1 - math.exp(-t / 10)), 0.0),
    )
    write_logs(scene, truth.parent)
    return 0


if __name__ == "__main__":
    which = sys.argv[1]
    sys.exit(daemon(sys.argv[2:]) if which == "daemon" else emulator(sys.argv[2:]))
