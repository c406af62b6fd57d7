#!/usr/bin/env bash
# The first thing to run: installs the project into .venv (scripts/install.sh), then starts the
# bundled emulator (two fixed-wing aircraft with cameras and a ground vehicle) and the ground-control
# daemon as separate processes talking MAVLink over loopback UDP. They track the target for 5
# simulated minutes after a 30 s warm-up, in lockstep, faster than real time, with a progress bar;
# the demo ends with the paper's numbers beside ours for that case and the paths of its figures.
# No broker or other service is needed.
#
#   bash scripts/demo.sh                 # defaults (6-DOF airframe, min-max planner)
#   bash scripts/demo.sh --planner standoff --out demo-standoff
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
. .venv/bin/activate
exec experiments demo "$@"
