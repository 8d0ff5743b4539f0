#!/usr/bin/env bash
# Set up .venv (Python 3.11) if needed, install the project with its dev tools, then lint,
# type-check and run the whole test suite (slow hardware-in-the-loop tests included).
# Any failure fails the script, and so does pytest's "no tests collected" (exit 5) when neither
# part of the suite (parallel, serial) collected anything.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e ".[dev,cluster,train]"
# The dashboard's browser test needs Chromium (Debian package; ~20 s). Installed only where that
# needs no prompt (root with apt, as on CI); elsewhere the test skips and says why.
if [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "== chromium (for tests/dashboard/test_browser.py)"
    if ! { DEBIAN_FRONTEND=noninteractive apt-get update -qq \
           && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } >/dev/null; then
        echo "chromium could not be installed: the browser test will skip"
    fi
fi
echo "== ruff"
.venv/bin/ruff check .
echo "== import contracts"
.venv/bin/lint-imports --no-cache
echo "== mypy"
.venv/bin/mypy
echo "== pytest"
# Two workers (pytest-xdist): the sims are single-threaded and much of the suite waits, so two
# processes halve the wall time on the 2-core CI machine; every test picks its own free ports
# and DDS domain. The wall-clock tests against other processes (marked `serial` in
# tests/conftest.py) then run alone: beside another worker's sims they would miss deadlines.
set +e
.venv/bin/python -m pytest -n "${SHS_TEST_WORKERS:-2}" -m "not serial" "$@"
parallel=$?
echo "== pytest (serial: wall-clock tests)"
.venv/bin/python -m pytest -m serial "$@"
serial=$?
set -e
# Exit 5 (nothing collected) is a failure only when neither part collected anything.
if [ "$parallel" -eq 5 ] && [ "$serial" -eq 5 ]; then exit 5; fi
for rc in "$parallel" "$serial"; do
    if [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ]; then exit "$rc"; fi
done
