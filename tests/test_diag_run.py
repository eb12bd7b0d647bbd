"""A fault injected in a lock-step run (library API), then read through UDS: the DTC's status after
the run and its snapshot against the ECU's own records of the detection cycle."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil_suspension import Bench
from hil_suspension.dbc import EcuMode, FaultFlag
from hil_suspension.ecu.diag.client import open_memory
from hil_suspension.ecu.diag.summary import diag_line


def test_silent_fault_in_a_lockstep_run_is_a_pending_dtc_with_its_snapshot(tmp_path):
    out, memory = tmp_path / "run", tmp_path / "fleet" / "ecu-1.json"
    memory.parent.mkdir()
    run = Bench(bus="inprocess", out=out, duration=0.5, ecu={"dtc_memory": str(memory)},
                faults=[{"kind": "silent", "start": 0.3, "duration": 0.05}]).run().to_dict()
    assert memory.is_file() and not (out / "ecu.dtc.json").exists()  # the fault memory where it was asked
    # the run report: the memory at the ECU's shutdown (the silent sets also break the counter sequence: C1003)
    assert run["diag"]["memory_file"] == str(memory) and run["diag"]["operation_cycle"] == 1
    assert {c: (d["status"], d["state"]) for c, d in run["diag"]["dtcs"].items()} == {
        "C1001-00": (0x26, "pending"), "C1003-00": (0x26, "pending")}
    assert run["diag"]["dtcs"]["C1001-00"]["bits"] == ["testFailedThisOperationCycle", "pendingDTC",
                                                       "testFailedSinceLastClear"]
    assert diag_line(run["diag"]) == "diagnostics: 2 DTCs pending (C1001 0x26, C1003 0x26)"
    with open_memory(memory, power_up=False) as cl:  # as the run left it: this cycle's bits kept, nothing written
        assert cl.dtc_status("C1001-00").get_byte_as_int() == 0x26 and cl.count_dtcs(0x02) == 2
    assert json.loads(memory.read_text())["operation_cycle"] == 1
    ecu = np.load(out / "ecu.npz")
    first = int(np.flatnonzero(ecu["flags"] & int(FaultFlag.SENSOR_TIMEOUT))[0])  # the detection cycle
    report = json.loads(str(ecu["report"]))
    assert report["diag"]["dtcs"]["C1001-00"] == 0x26  # after the run: TFTOC, pending, TFSLC; recovered
    with open_memory(memory) as cl:
        # powered up again: a new operation cycle, pending still set, TFTOC clear, not completed yet
        assert cl.read_dtcs(0x04)["C1001-00"] == 0x64
        snap = cl.snapshots("C1001-00")[1]
    assert snap["ecu_cycle"] == ecu["first_cycle"] + first + 1  # cycles counted from 1
    assert snap["mode"] == int(EcuMode.PASSIVE_FALLBACK) == ecu["mode"][first]
    assert snap["fault_flags"] == ecu["flags"][first]
    assert snap["estimated_velocities"] == pytest.approx(tuple(ecu["estimate"][first]), rel=1e-6)
    assert snap["estimated_deflections"] == pytest.approx(tuple(ecu["deflection"][first]), rel=1e-6)
