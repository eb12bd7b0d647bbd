"""UDS interop on socketcan vcan0 (the VM): an ECU process answers two independent testers,
udsoncan's own client on can-isotp's stack, and can-utils' isotpsend/isotprecv on the kernel's
ISO-TP (CAN_ISOTP, ``modprobe can-isotp``).

The ECU runs alone in real time on the plain contract with 20 ms control frames (no plant: it never had
a sensor set, so its control loop runs in its start-up mode), and keeps cycling while the testers talk
to it. At the contract's 1 kHz the emulated VM falls behind (a cycle there took about 25 ms).
"""

from __future__ import annotations

from vcan_support import CHANNEL, node, slow_dbc  # noqa: I001

import shutil
import subprocess

import can
import pytest

from hil_suspension.dbc import Contract, EcuMode
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.ecu.diag.client import DiagClient, bus_connection
from hil_suspension.ecu.diag.spec import DiagSpec

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(600)]


@pytest.fixture(scope="module")
def ecu(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ecu")
    proc = node("hil_suspension.ecu.__main__", ["-i", "socketcan", "-c", CHANNEL, "--mode", "realtime",
                                                "--dbc", str(slow_dbc(packaged_dbc(PLAIN_DBC), tmp / "slow.dbc")),  # no SecOC key
                                                "--result", str(tmp / "ecu.npz")], tmp, "ecu")
    yield proc
    proc.stop()


def test_udsoncan_client_reads_dids_and_dtcs_from_the_ecu_process(ecu):
    spec, contract = DiagSpec.load(), Contract.load()
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        with DiagClient(bus_connection(bus, spec, contract), spec, timeout=10.0) as cl:
            assert cl.read("software_version").startswith("hil-suspension ")
            assert cl.read("mode") in {int(m) for m in EcuMode}
            first = cl.read("ecu_cycle")
            assert len(cl.supported_dtcs()) == len(spec.dtcs)  # a multi-frame answer
            assert cl.read("ecu_cycle") > first  # the control loop runs on while the tester talks


def _isotp_module() -> str | None:
    """Why the kernel's ISO-TP cannot be used here, or None when it can."""
    if shutil.which("isotpsend") is None or shutil.which("isotprecv") is None:
        return "can-utils' isotpsend/isotprecv are not installed"
    probe = subprocess.run(["modprobe", "can-isotp"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"modprobe can-isotp failed: {probe.stderr.strip()}"
    return None


def test_isotpsend_on_the_kernels_isotp_reads_a_did(ecu):
    why = _isotp_module()
    if why is not None:
        pytest.skip(why)
    spec, contract = DiagSpec.load(), Contract.load()
    phys, _func, resp = spec.ids(contract)
    ids = ["-s", f"{phys:X}", "-d", f"{resp:X}", "-p", "CC:CC"]
    recv = subprocess.Popen(["isotprecv", *ids, CHANNEL], stdout=subprocess.PIPE, text=True)
    try:
        # ReadDataByIdentifier F195 (the software version: a multi-frame answer, flow control from isotprecv)
        subprocess.run(["isotpsend", *ids, CHANNEL], input="22 F1 95\n", text=True, check=True, timeout=60)
        line = recv.stdout.readline().split()
    finally:
        recv.kill()
        recv.wait()
    answer = bytes(int(b, 16) for b in line)
    assert answer[:3] == b"\x62\xf1\x95", line
    assert answer[3:].decode("ascii").startswith("hil-suspension ")
