#!/usr/bin/env bash
# Creates .venv with Python 3.11+ and installs the project (editable). "dev" adds test tools and,
# as root with apt available, Debian's mosquitto broker for the MQTT tests.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
if [ "${1:-}" = "dev" ]; then
    python -m pip install --quiet -e '.[dev]'
    if ! command -v mosquitto >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto >/dev/null) \
            || echo "note: mosquitto could not be installed; MQTT tests use the embedded amqtt broker"
    fi
else
    python -m pip install --quiet -e .
fi
