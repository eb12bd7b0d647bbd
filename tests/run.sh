#!/usr/bin/env bash
# The project's test command (README, CI).
#   bash tests/run.sh           unit suite, then the vcan suite (natively where vcan can be created,
#                               otherwise inside `hil vm`, installing what that needs)
#   bash tests/run.sh --unit    unit suite only        bash tests/run.sh --vcan    vcan suite only
# Further arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
what=all
case "${1:-}" in
    --unit) what=unit; shift ;;
    --vcan) what=vcan; shift ;;
esac

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "import tools.cli, pytest, pytest_timeout, hypothesis" 2>/dev/null; then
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

if [ "$what" != vcan ]; then
    .venv/bin/python -m pytest -q "$@"
fi
[ "$what" = unit ] && exit 0

vcan_native() {
    .venv/bin/python - <<'PY'
import sys
from runtime import socketcan_available
sys.exit(0 if socketcan_available("vcan0")[0] else 1)
PY
}

need_tools() {
    local missing=()
    command -v candump >/dev/null || missing+=(can-utils)
    if [ "${1:-}" = vm ]; then
        command -v qemu-system-x86_64 >/dev/null || missing+=(qemu-system-x86)
        ls /lib/modules/*/kernel/drivers/net/can/vcan.ko* >/dev/null 2>&1 && ls /boot/vmlinuz-* >/dev/null 2>&1 \
            || missing+=(linux-image-amd64)
    fi
    if [ ${#missing[@]} -gt 0 ]; then
        echo "tests/run.sh: installing ${missing[*]} (apt-get) for the vcan suite"
        if [ "$(id -u)" != 0 ]; then echo "tests/run.sh: need root for apt-get install ${missing[*]}" >&2; exit 1; fi
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
    fi
    if [ "${1:-}" = vm ] && [ ! -x .venv/bin/vng ]; then
        echo "tests/run.sh: installing virtme-ng (pip) for the vcan VM"
        .venv/bin/python -m pip install --quiet virtme-ng
    fi
}

if vcan_native || .venv/bin/hil vcan up vcan0 >/dev/null 2>&1; then
    need_tools
    echo "tests/run.sh: vcan suite natively on vcan0"
    .venv/bin/python -m pytest -q -m vcan -p no:cacheprovider "$@"
else
    need_tools vm
    echo "tests/run.sh: no SocketCAN on this kernel; vcan suite inside 'hil vm' (qemu, software emulation)"
    start=$(date +%s)
    # stdout and stderr through a pipe: the VM's console handling truncates a log file they point to
    .venv/bin/hil vm -- .venv/bin/python -m pytest -q -m vcan -p no:cacheprovider "$@" </dev/null 2>&1 | cat
    echo "tests/run.sh: vcan suite in the VM took $(( $(date +%s) - start )) s"
fi
