"""The ``autopilot-sim`` program: flags to config, clear errors, a real subprocess run, orderly stop
on SIGINT / SIGTERM with the truth log flushed."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavpeer import free_udp_port

from autopilot_sim.cli import build_parser, config_from_args, main
from autopilot_sim.errors import InvalidConfigError
from autopilot_sim.modes import Profile

CMD = [sys.executable, "-m", "autopilot_sim.cli"]


def parse(*argv: str):  # type: ignore[no-untyped-def]
    return config_from_args(build_parser().parse_args(list(argv)))


def test_defaults_follow_the_interfaces_document() -> None:
    cfg = parse()
    assert cfg.n_aircraft == 2
    assert cfg.network.aircraft_port(1) == 14581
    assert cfg.network.aircraft_port(2) == 14582
    assert cfg.network.target_port == 14590
    assert cfg.network.gcs == ("127.0.0.1", 14550)
    assert cfg.target.sysid == 50
    assert cfg.camera_rate_hz == 5.0
    assert cfg.profile is Profile.ARDUPILOT
    assert (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m) == (35.7185, -120.7623, 250.0)
    assert cfg.real_time_factor == 1.0
    assert not cfg.lockstep
    assert cfg.lockstep_timeout_s == 2.0


def test_flags_map_to_config(tmp_path: Path) -> None:
    log = tmp_path / "drive.csv"
    log.write_text("t,north,east\n0,0,0\n1,1,1\n2,2,2\n")
    cfg = parse(
        "--aircraft",
        "3",
        "--wind",
        "0,6,0",
        "--gusts",
        "--target",
        "replay",
        "--target-log",
        str(log),
        "--origin",
        "10,20,30",
        "--gcs",
        "127.0.0.1:15000",
        "--aircraft-port",
        "0",
        "--target-port",
        "0",
        "--seed",
        "9",
        "--airframe",
        "kinematic",
        "--duration",
        "60",
        "--truth-log",
        str(tmp_path / "t.jsonl"),
        "--rtf",
        "max",
        "--lockstep",
        "--lockstep-timeout",
        "5",
        "--profile",
        "px4",
        "--signing-passphrase",
        "secret",
        "--camera-rate",
        "2",
        "--altitudes",
        "40,45,50",
    )
    assert cfg.n_aircraft == 3
    assert cfg.wind.steady_ned_mps == (0.0, 6.0, 0.0)
    assert cfg.wind.gusts
    assert cfg.target.behaviour == "replay"
    assert cfg.target.log_path == log
    assert cfg.network.gcs == ("127.0.0.1", 15000)
    assert cfg.network.aircraft_port(1) == 0
    assert cfg.seed == 9
    assert cfg.airframe == "kinematic"
    assert cfg.duration_s == 60.0
    assert cfg.real_time_factor is None
    assert cfg.lockstep
    assert cfg.lockstep_timeout_s == 5.0
    assert cfg.profile is Profile.PX4
    assert cfg.signing_passphrase == "secret"
    assert cfg.camera_rate_hz == 2.0
    assert cfg.altitudes_m == (40.0, 45.0, 50.0)
    w = parse("--wind-speed", "6", "--wind-from-deg", "270").wind.steady_ned_mps  # from the West
    assert w[0] == pytest.approx(0.0, abs=1e-9)
    assert w[1] == pytest.approx(6.0)
    v = parse("--target-velocity", "3,4").target
    assert v.speed_mps == pytest.approx(5.0)
    assert v.heading_deg == pytest.approx(math.degrees(math.atan2(4, 3)))


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--aircraft", "0"], "n_aircraft"),
        (["--wind", "1,2,3,4"], "--wind"),
        (["--wind", "a,b"], "non-numeric"),
        (["--target", "replay"], "--target-log"),
        (["--target", "replay", "--target-log", "/no/such/file.csv"], "does not exist"),
        (["--gcs", "localhost"], "host:port"),
        (["--origin", "95,0,0"], "latitude"),
        (["--rtf", "-3"], "real-time factor"),
        (["--target-speed", "30"], "target speed"),
        (["--target-sysid", "2"], "collides"),
        (["--physics-rate", "50"], "physics rate"),
        (["--airframe", "jet"], "invalid choice"),
        (["--wind", "0,1", "--wind-speed", "3"], "either"),
        (["--profile", "px4", "--initial-mode", "guided"], "GUIDED"),
    ],
)
def test_bad_flags_exit_2_with_a_clear_message(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert needle in capsys.readouterr().err


def test_config_errors_are_invalid_config_errors() -> None:
    with pytest.raises(InvalidConfigError):
        parse("--loiter-radius", "5")


def _read_truth(path: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_subprocess_run_to_duration_writes_the_truth_log(tmp_path: Path) -> None:
    truth = tmp_path / "truth.jsonl"
    proc = subprocess.run(
        [
            *CMD,
            "--duration",
            "20",
            "--rtf",
            "max",
            "--airframe",
            "kinematic",
            "--aircraft-port",
            "0",
            "--target-port",
            "0",
            "--gcs",
            f"127.0.0.1:{free_udp_port()}",
            "--truth-log",
            str(truth),
            "--target",
            "casual",
            "--log-level",
            "WARNING",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert "aircraft ports" in proc.stdout
    rec = _read_truth(truth)
    assert rec[0]["kind"] == "meta"
    assert rec[0]["target_behaviour"] == "casual"
    assert max(float(r["t_s"]) for r in rec[1:]) == pytest.approx(20.0)  # type: ignore[arg-type]
    # Navigation noise is on by default: aircraft records carry the reported pose next to the truth.
    assert rec[0]["nav_noise"] == "paper"
    aircraft = [r for r in rec if r["kind"] == "aircraft"]
    assert aircraft
    for r in aircraft:
        for axis in ("north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "yaw_rad"):
            assert isinstance(r[f"nav_{axis}"], float)
            assert isinstance(r[axis], float)
    assert any(r["nav_north_m"] != r["north_m"] for r in aircraft)


def test_bind_failure_exits_1(tmp_path: Path) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        busy = s.getsockname()[1]
        proc = subprocess.run(
            [
                *CMD,
                "--duration",
                "1",
                "--aircraft-port",
                str(busy - 1),
                "--aircraft",
                "1",
                "--target-port",
                "0",
                "--log-level",
                "WARNING",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 1
    assert "cannot bind" in proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_in_order_and_flushes_the_truth_log(tmp_path: Path, sig: signal.Signals) -> None:
    truth = tmp_path / "truth.jsonl"
    proc = subprocess.Popen(
        [
            *CMD,
            "--rtf",
            "2",
            "--airframe",
            "kinematic",
            "--aircraft-port",
            "0",
            "--target-port",
            "0",
            "--gcs",
            f"127.0.0.1:{free_udp_port()}",
            "--truth-log",
            str(truth),
            "--log-level",
            "WARNING",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert "aircraft ports" in proc.stdout.readline()
        time.sleep(1.5)
        proc.send_signal(sig)
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0
    rec = _read_truth(truth)  # every line complete JSON
    t_last = max(float(r["t_s"]) for r in rec[1:])  # type: ignore[arg-type]
    assert 1.5 <= t_last <= 6.0
