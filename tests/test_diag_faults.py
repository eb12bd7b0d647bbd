"""Issue 17's must-show for every fault kind the plant injects: three lock-step runs into one folder
(three operation cycles on one fault memory) and a clear, read through udsoncan's client.

Cycle 1 with the fault, cycle 2 with it again, cycle 3 without; then ClearDiagnosticInformation.
The status bytes are the ones the fault memory documents (ISO 14229-1 D.2, ``ecu/diag/memory.py``,
confirm_cycles = 2 in ``dbc/diagnostics.toml``):

* after cycle 1: 0x26 -- testFailedThisOperationCycle, pendingDTC, testFailedSinceLastClear (the
  fault is over at the end of the run: testFailed clear);
* after cycle 2: 0x2E -- the same plus confirmedDTC (failed in 2 operation cycles while pending);
* after cycle 3: 0x28 -- confirmedDTC and testFailedSinceLastClear; pendingDTC cleared by a cycle
  that completed without failure, and confirmedDTC kept until aging (3 such cycles);
* after the clear: 0x50 -- testNotCompletedSinceLastClear, testNotCompletedThisOperationCycle.

Snapshot record 1 (first failure since the clear) and record 2 (latest failure) are checked against
the ECU's records of the detection cycle and against the plant's true velocities. Not injectable by
the plant: OUT_OF_RANGE (the plant's encoder saturates a reading at its signal's range: a 1000 m/s^2
bias arrives as a stuck, implausible sensor, C1009 and C100A), ESTIMATOR_DIVERGENCE (no value the wire
carries is NaN or infinite), OVERRUN (lock-step has no deadline to miss).
"""

from __future__ import annotations

import numpy as np
import pytest

from hil_suspension import Bench
from hil_suspension.dbc import Contract, FaultFlag
from hil_suspension.ecu.diag import client
from hil_suspension.ecu.diag.spec import DiagSpec

SPEC = DiagSpec.load()
CONTRACT = Contract.load()  # the diagnostic IDs for every tester: one DBC parse for the file


def open_memory(memory, power_up: bool = True) -> client.DiagClient:
    """:func:`~hil_suspension.ecu.diag.client.open_memory` on the contract parsed once."""
    return client.open_memory(memory, CONTRACT, SPEC, power_up=power_up)
FAULT_AT, FAULT_FOR, RUN_S, CLEAN_S = 0.2, 0.03, 0.3, 0.05
#: the estimator's own error is measured over these steps (settled, before the fault)
ERROR_WINDOW = slice(100, 200)
#: per kind: the fault's parameters, extra scenario keys, the flag it must raise and whether the
#: faulted readings reach the Kalman update before the flag (bias, noise: the NIS is the update's)
KINDS = {
    "drop": ({}, {}, FaultFlag.SENSOR_TIMEOUT, False),
    "delay": ({}, {}, FaultFlag.SENSOR_TIMEOUT, False),  # later than the filter's lag window: not fresh
    "repeat": ({}, {}, FaultFlag.REPEATED, False),
    "crc": ({}, {}, FaultFlag.WRONG_CRC, False),
    "counter": ({}, {}, FaultFlag.REPEATED, False),  # a frozen alive counter is E2E Profile 2's "repeated"
    # the plain contract: on the secured one the SecOC guard rejects the cut frame first (secoc_bad_length)
    "dlc": ({}, {"no_secoc": True}, FaultFlag.BAD_LENGTH, False),
    "silent": ({}, {}, FaultFlag.SENSOR_TIMEOUT, False),
    "stuck": ({"sensor": "wheel_rear"}, {}, FaultFlag.STUCK_SENSOR, False),
    "bias": ({"value": 2.0, "sensor": "body_front"}, {}, FaultFlag.IMPLAUSIBLE, True),
    "noise": ({"value": 2.0, "sensor": "body_front"}, {}, FaultFlag.IMPLAUSIBLE, True),
}
#: the corner each accelerometer feeds (estimated velocities: body f, body r, wheel f, wheel r)
FRONT, REAR = [0, 2], [1, 3]


def _run(out, kind: str | None, duration: float) -> tuple[dict, dict]:
    """One lock-step run (an operation cycle) into ``out``: the ECU's records and the plant's truth."""
    params, extra, _flag, _enters = KINDS[kind or "drop"]
    faults = [] if kind is None else [{"kind": kind, "start": FAULT_AT, "duration": FAULT_FOR, **params}]
    Bench(bus="inprocess", out=out, duration=duration, faults=faults, **extra).run()
    with np.load(out / "ecu.npz") as e, np.load(out / "plant.npz") as p:
        ecu = {k: e[k] for k in ("first_cycle", "flags", "mode", "estimate", "deflection")}
        return ecu, {"truth": p["truth"]}


def _read(memory, code: str) -> tuple[dict[str, int], dict[int, dict]]:
    """The status byte of every DTC of the ECU and the snapshots of ``code``, as the last run left them."""
    with open_memory(memory, power_up=False) as cl:
        return cl.supported_dtcs(), cl.snapshots(code)


def _check_snapshot(snap: dict, ecu: dict, plant: dict, flag: FaultFlag, enters: bool, latest: bool) -> None:
    """A snapshot record against the ECU's records of its detection cycle (the flag's first rise in
    the run, or its ``latest``: testFailed rising again overwrites that record) and the plant's truth."""
    up = ecu["flags"] & int(flag) != 0
    rises = np.flatnonzero(up & ~np.r_[False, up[:-1]])
    first = int(rises[-1] if latest else rises[0])  # the detection cycle (record index)
    assert snap["ecu_cycle"] == int(ecu["first_cycle"]) + first + 1  # ECU cycles counted from 1
    assert snap["mode"] == int(ecu["mode"][first]) and snap["fault_flags"] == int(ecu["flags"][first])
    assert snap["fault_flags"] & int(flag)
    est = np.array(snap["estimated_velocities"])
    assert est == pytest.approx(ecu["estimate"][first], rel=1e-6, abs=1e-9)  # float32 on the wire
    assert np.array(snap["estimated_deflections"]) == pytest.approx(ecu["deflection"][first], rel=1e-6, abs=1e-9)
    # lock-step: ECU record i answers plant step first_cycle + i
    step = int(ecu["first_cycle"]) + first
    truth = plant["truth"][:, step]
    n = len(ecu["estimate"])
    nominal = ecu["estimate"][ERROR_WINDOW] - plant["truth"][:, : n].T[ERROR_WINDOW]
    bound = 4 * np.sqrt(np.mean(nominal ** 2, axis=0))  # 4 x the estimator's RMS error before the fault
    # a bias or noise on body_front reached the front corner's update before the NIS flagged it:
    # there the snapshot holds the estimator's faulted view; the rear corner must still be true
    channels = REAR if enters else FRONT + REAR
    assert np.all(np.abs(est - truth)[channels] <= bound[channels]), (est - truth, bound)


@pytest.mark.parametrize("kind", list(KINDS))
def test_fault_kind_matures_to_a_confirmed_dtc_then_clears(kind, tmp_path):
    _params, _extra, flag, enters = KINDS[kind]
    code = next(d.code for d in SPEC.dtcs if d.flag == flag)  # the contract's DTC of that flag
    out = tmp_path / "run"
    memory = out / "ecu.dtc.json"

    ecu1, plant1 = _run(out, kind, RUN_S)  # operation cycle 1: injected, detected
    status, snaps1 = _read(memory, code)
    failed = {c for c, s in status.items() if s}  # the others were tested and passed: 0x00
    assert code in failed and {status[c] for c in failed} == {0x26}, status  # TFTOC, pendingDTC, TFSLC
    assert set(snaps1) == {SPEC.snapshot_record, SPEC.latest_record}
    _check_snapshot(snaps1[SPEC.snapshot_record], ecu1, plant1, flag, enters, latest=False)
    _check_snapshot(snaps1[SPEC.latest_record], ecu1, plant1, flag, enters, latest=True)

    ecu2, plant2 = _run(out, kind, RUN_S)  # operation cycle 2: failed again while pending
    status2, snaps2 = _read(memory, code)
    assert status2 == {c: 0x2E if c in failed else 0 for c in status}  # ... plus confirmedDTC
    assert snaps2[SPEC.snapshot_record] == snaps1[SPEC.snapshot_record]  # the first failure since the clear
    _check_snapshot(snaps2[SPEC.latest_record], ecu2, plant2, flag, enters, latest=True)  # cycle 2's latest

    _run(out, None, CLEAN_S)  # operation cycle 3: every test completed, none failed
    # pendingDTC cleared, confirmedDTC kept (it ages out after 3 such cycles)
    assert _read(memory, code)[0] == {c: 0x28 if c in failed else 0 for c in status}

    with open_memory(memory) as cl:  # the workshop: powered up, ClearDiagnosticInformation (all)
        cl.clear()
        assert cl.dtc_status(code).get_byte_as_int() == 0x50
        assert cl.count_dtcs(0x2F) == 0 and cl.snapshots(code) == {}
    with open_memory(memory, power_up=False) as cl:  # and so it persisted
        assert set(cl.supported_dtcs().values()) == {0x50}
