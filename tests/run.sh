#!/usr/bin/env bash
# The project's test command (README, CI): sets up .venv if needed, then runs the suite.
#   bash tests/run.sh            unit + in-process loop tests (no SocketCAN needed)
#   bash tests/run.sh -k estimator   any pytest arguments pass through
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "import tools.cli, pytest, pytest_timeout, hypothesis" 2>/dev/null; then
    echo "tests/run.sh: setting up .venv (pip install -e '.[dev]')"
    "$PY" -m venv .venv
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e '.[dev]'
fi
export MPLBACKEND=Agg
exec .venv/bin/python -m pytest -q "$@"
