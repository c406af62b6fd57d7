#!/usr/bin/env bash
# Creates .venv with Python 3.11+ and installs the project (editable). "dev" adds test tools and,
# as root with apt available, Debian's mosquitto broker for the MQTT tests and Debian's chromium for the
# browser tests of the operator's view (Playwright drives /usr/bin/chromium; it never downloads a
# browser of its own). A C compiler is installed
# the same way when there is none: the planner compiles its solver functions with it (without one it
# still works, on CasADi's interpreted functions, several times slower).
set -euo pipefail
cd "$(dirname "$0")/.."
can_apt() { [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; }
apt_updated=0
apt_install() {
    if [ "$apt_updated" = 0 ]; then apt-get update -qq && apt_updated=1; fi
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}
if ! command -v gcc >/dev/null 2>&1 && ! command -v cc >/dev/null 2>&1 && can_apt; then
    apt_install gcc libc6-dev \
        || echo "note: no C compiler could be installed; the planner runs interpreted (slower)"
fi
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
if [ "${1:-}" = "dev" ]; then
    python -m pip install --quiet -e '.[dev]'
    if ! command -v mosquitto >/dev/null 2>&1 && can_apt; then
        apt_install mosquitto \
            || echo "note: mosquitto could not be installed; MQTT tests use the embedded amqtt broker"
    fi
    if [ ! -x /usr/bin/chromium ] && can_apt; then
        apt_install chromium \
            || echo "note: chromium could not be installed; the browser tests of the view are skipped"
    fi
else
    python -m pip install --quiet -e .
fi
