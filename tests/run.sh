#!/usr/bin/env bash
# The project's test command (README, CI).
#   bash tests/run.sh           unit suite and vcan suite at the same time (the vcan suite natively where
#                               vcan can be created, otherwise inside `hil vm`, installing what that needs);
#                               the vcan suite's output follows the unit suite's; fails if either fails
#   bash tests/run.sh --unit    unit suite only        bash tests/run.sh --vcan    vcan suite only
# Further arguments go to pytest. HIL_TEST_WORKERS sets the unit suite's pytest-xdist workers (0: one
# process), each test file on one worker (--dist loadfile: a file's module fixtures are built once, its
# tests keep their order). Default: auto (one per CPU) for --unit; 0 beside the vcan suite, whose VM keeps
# a core busy (measured slower with workers there on the 2-core host: see the README).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
what=all
case "${1:-}" in
    --unit) what=unit; shift ;;
    --vcan) what=vcan; shift ;;
esac

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "import hil_suspension.cli, pytest, pytest_timeout, xdist, hypothesis, pylint" 2>/dev/null; then
    echo "tests/run.sh: setting up .venv (pip install -e '.[dev]')"
    "$PY" -m venv .venv
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e '.[dev]'
fi
export MPLBACKEND=Agg

# the C firmware example is built and run by the unit suite (tests/test_firmware.py)
if ! command -v cc >/dev/null || ! command -v make >/dev/null; then
    echo "tests/run.sh: installing gcc and make (apt-get) for the C firmware example"
    if [ "$(id -u)" != 0 ]; then echo "tests/run.sh: need root for apt-get install gcc make" >&2; exit 1; fi
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends gcc make libc6-dev >/dev/null
fi

unit_suite() {  # unit_suite DEFAULT_WORKERS PYTEST_ARGS...
    local workers=${HIL_TEST_WORKERS:-$1}
    shift
    $unit_nice .venv/bin/python -m pytest -q -n "$workers" --dist loadfile "$@"
}
unit_nice=""
if [ "$what" = unit ]; then
    unit_suite auto "$@"
    exit 0
fi

vcan_native() {
    .venv/bin/python - <<'PY'
import sys
from hil_suspension.runtime import socketcan_available
sys.exit(0 if socketcan_available("vcan0")[0] else 1)
PY
}

# what the vcan suite needs comes from the one list in hil_suspension/bench/vm.py (PREREQUISITES), so this script and
# `hil vm --check` cannot disagree: scope vcan is can-utils, scope vm everything the VM path needs
install_prerequisites() {
    local scope=$1 out apt=() pip=()
    out=$(.venv/bin/hil vm --missing apt --scope "$scope")
    [ -z "$out" ] || mapfile -t apt <<<"$out"
    if [ ${#apt[@]} -gt 0 ]; then
        echo "tests/run.sh: installing ${apt[*]} (apt-get) for the vcan suite"
        if [ "$(id -u)" != 0 ]; then echo "tests/run.sh: need root for apt-get install ${apt[*]}" >&2; exit 1; fi
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${apt[@]}" >/dev/null
    fi
    out=$(.venv/bin/hil vm --missing pip --scope "$scope")
    [ -z "$out" ] || mapfile -t pip <<<"$out"
    if [ ${#pip[@]} -gt 0 ]; then
        echo "tests/run.sh: installing ${pip[*]} (pip) for the vcan suite"
        .venv/bin/python -m pip install --quiet "${pip[@]}"
    fi
    # anything still missing (say, a kernel without vcan.ko): one line each with its install line, exit 2
    .venv/bin/hil vm --check --scope "$scope" >/dev/null
}

vcan_suite() {
    local start status=0
    # (no vcan test uses hypothesis: its pytest plugin alone took 0.5 s of imports on the host, 15-30 s in the VM)
    start=$(date +%s)
    if [ "$where" = native ]; then
        HIL_VCAN_SUITE=1 .venv/bin/python -m pytest -q -m vcan -p no:cacheprovider -p no:hypothesispytest tests/test_vcan*.py "$@" || status=$?
    else
        # stdout and stderr through a pipe: the VM's console handling truncates a log file they point to
        .venv/bin/hil vm -- env HIL_VCAN_SUITE=1 .venv/bin/python -m pytest -q -m vcan -p no:cacheprovider -p no:hypothesispytest tests/test_vcan*.py "$@" </dev/null 2>&1 | cat || status=$?
    fi
    echo "tests/run.sh: vcan suite ($where) took $(( $(date +%s) - start )) s, exit status $status"
    return "$status"
}

# hil vcan up first: it also sets the CAN FD MTU (72) the secured contract's frames need
if .venv/bin/hil vcan up vcan0 >/dev/null 2>&1 || vcan_native; then
    where=native
    install_prerequisites vcan
    echo "tests/run.sh: vcan suite natively on vcan0"
else
    where=vm
    install_prerequisites vm
    echo "tests/run.sh: no SocketCAN on this kernel; vcan suite inside 'hil vm' (qemu, software emulation)"
    # byte-compile our own packages once here: the slow guest would otherwise compile them at every Python
    # start (PYTHONDONTWRITEBYTECODE keeps it from caching them; site-packages were compiled by pip)
    .venv/bin/python -m compileall -q hil_suspension dbc plant ecu runtime tools tests
fi
if [ "$what" = vcan ]; then
    vcan_suite "$@"
    exit 0
fi

# both suites at once: the VM is mostly one busy qemu thread, and the vcan tests wait for progress, never
# for a fixed time, so a busy host only slows them. The vcan suite writes to its own file (printed after
# the unit suite's output, so neither interleaves with the other); the exit status is the first failure's.
vcan_log=$(mktemp "${TMPDIR:-/tmp}/hil-vcan-suite.XXXXXX")
trap 'rm -f "$vcan_log"' EXIT
vcan_suite "$@" >"$vcan_log" 2>&1 &
vcan_pid=$!
echo "tests/run.sh: vcan suite started in the background ($where); unit suite now"
unit_status=0
# beside the VM the unit suite yields the CPU to qemu (nice 10): the VM's suite is the longer one, and the
# unit suite's one process fits into what the guest leaves (fresh clone, this 2-core host: the VM 606 s
# beside a unit suite at the same priority, 498 s alone)
[ "$where" = vm ] && unit_nice="nice -n 10"
unit_suite 0 "$@" || unit_status=$?
echo "tests/run.sh: unit suite exit status $unit_status; waiting for the vcan suite"
vcan_status=0
wait "$vcan_pid" || vcan_status=$?
echo "tests/run.sh: ---- vcan suite output ----"
cat "$vcan_log"
[ "$unit_status" != 0 ] && exit "$unit_status"
exit "$vcan_status"
