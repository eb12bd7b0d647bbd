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
the ECU's records of the detection cycle and against the plant's true velocities.

Besides the plant's fault kinds (``range`` included: a raw value beyond its signal's DBC range with a
valid CRC, OUT_OF_RANGE), ESTIMATOR_DIVERGENCE comes from a user control law whose demand is not
finite for 30 cycles (``tests/_nan_law.py``; the ECU gives zero force and the flag in those cycles,
without a fallback). OVERRUN needs a real-time loop that misses its deadline: it is shown at the
core's level with injected time in ``tests/test_diag_dtc_kinds.py``, with the same status bytes.

Also here, end to end: aging over clean operation cycles (``aging_cycles`` in
``dbc/diagnostics.toml``: 0x28 after each clean cycle but the last, then 0x00 with the snapshots
erased), and the ``dlc`` fault on both contracts (BAD_LENGTH and its DTC on the plain one; on the
secured one a SecOC rejection: counted, no flag, no DTC of its own, by design so that forged
frames cannot force fallbacks; the missing frames are a SENSOR_TIMEOUT).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil_suspension import Bench
from hil_suspension.dbc import Contract, EcuMode, FaultFlag
from hil_suspension.ecu.diag import client
from hil_suspension.ecu.diag.spec import DiagSpec

SPEC = DiagSpec.load()
CONTRACT = Contract.load()  # the diagnostic IDs for every tester: one DBC parse for the file


def open_memory(memory, power_up: bool = True) -> client.DiagClient:
    """:func:`~hil_suspension.ecu.diag.client.open_memory` on the contract parsed once."""
    return client.open_memory(memory, CONTRACT, SPEC, power_up=power_up)
FAULT_AT, FAULT_FOR, RUN_S, CLEAN_S = 0.2, 0.03, 0.3, 0.05
DT = CONTRACT.cycle_time_s("SENS_FRONT")
#: the estimator's own error is measured over these steps (settled, before the fault)
ERROR_WINDOW = slice(100, 200)
#: the user law of the "divergence" case: NaN demands over the fault's window (ECU cycle = plant step)
NAN_LAW = {"name": "_nan_law:NanWindow", "gains": {"start": round(FAULT_AT / DT), "cycles": round(FAULT_FOR / DT)}}
#: per case (a plant fault kind, or "divergence": no plant fault, a law): the fault's parameters (None:
#: no plant fault), extra scenario keys, the flag it must raise and whether the faulted readings reach
#: the Kalman update before the flag (bias, noise: the NIS is the update's)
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
    # a raw BODY_ACC_F beyond the DBC range, CRC valid: refused by the range check (the front set is
    # missing too: SENSOR_TIMEOUT from the 3rd cycle)
    "range": ({}, {}, FaultFlag.OUT_OF_RANGE, False),
    "divergence": (None, {"law": NAN_LAW}, FaultFlag.ESTIMATOR_DIVERGENCE, False),
}
#: the corner each accelerometer feeds (estimated velocities: body f, body r, wheel f, wheel r)
FRONT, REAR = [0, 2], [1, 3]


#: the former estimator (issue 14's "today"), no ride height: the snapshot bounds below are 4x its RMS
#: error before the fault; the ECU's default (the learnt velocity road model) is more accurate before a
#: fault and its wheel velocity drifts further in the cycles without data before SENSOR_TIMEOUT (front
#: wheel 0.038 m/s off at the detection against a bound of 0.021)
TODAY_ECU = {"ecu": {"road_model": "displacement", "road_adapt_every": 0, "model_psd": 1e-6, "fade": 0.0},
             "sensors": {"height": False}}


def _run(out, kind: str | None, duration: float, at: float = FAULT_AT, lasting: float = FAULT_FOR,
         **keys) -> tuple[dict, dict]:
    """One lock-step run (an operation cycle) into ``out`` (``kind`` None: a clean one, the secured
    contract and the default law): the ECU's records, and the plant's truth and report."""
    params, extra, _flag, _enters = KINDS[kind] if kind is not None else (None, {}, None, False)
    faults = [] if params is None else [{"kind": kind, "start": at, "duration": lasting, **params}]
    Bench(bus="inprocess", out=out, duration=duration, faults=faults, **{**TODAY_ECU, **extra, **keys}).run()
    with np.load(out / "ecu.npz") as e, np.load(out / "plant.npz") as p:
        ecu = {k: e[k] for k in ("first_cycle", "flags", "mode", "estimate", "deflection")}
        return ecu, {"truth": p["truth"], "report": json.loads((out / "report.json").read_text())}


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
    if kind == "divergence":  # the law's NaN: zero force and the flag in those cycles, never a fallback
        assert np.all(ecu1["mode"][100:] == EcuMode.ACTIVE)
        assert np.count_nonzero(ecu1["flags"] & flag) == NAN_LAW["gains"]["cycles"]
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


def test_a_confirmed_dtc_ages_out_over_clean_lockstep_runs(tmp_path):
    """``confirm_cycles`` faulted runs confirm C1002 (WRONG_CRC; and C1001, the sets are missing too);
    then ``aging_cycles`` clean runs into the same memory file: pendingDTC cleared by the first,
    confirmedDTC kept (0x28) until the last, which ages the DTCs out: confirmedDTC and
    testFailedSinceLastClear clear (0x00, as a DTC that never failed) and the snapshots erased.
    Both numbers are read from ``dbc/diagnostics.toml``."""
    code = next(d.code for d in SPEC.dtcs if d.flag == FaultFlag.WRONG_CRC)
    out = tmp_path / "run"
    memory = out / "ecu.dtc.json"
    assert SPEC.confirm_cycles >= 1 and SPEC.aging_cycles >= 1
    for i in range(1, SPEC.confirm_cycles + 1):  # short runs: the crc fault at 50 ms for 10 ms
        _run(out, "crc", 0.1, at=0.05, lasting=0.01)
        status, snaps = _read(memory, code)
        failed = {c for c, s in status.items() if s}
        assert code in failed and {status[c] for c in failed} == {0x2E if i == SPEC.confirm_cycles else 0x26}, \
            (i, status)
        assert set(snaps) == {SPEC.snapshot_record, SPEC.latest_record}
    for i in range(1, SPEC.aging_cycles + 1):
        _run(out, None, CLEAN_S)
        status, snaps = _read(memory, code)
        if i < SPEC.aging_cycles:
            assert status == {c: 0x28 if c in failed else 0 for c in status}, (i, status)  # confirmed, TFSLC
            assert set(snaps) == {SPEC.snapshot_record, SPEC.latest_record}
        else:
            assert set(status.values()) == {0} and snaps == {}, (i, status)  # aged out
    with open_memory(memory, power_up=False) as cl:
        assert cl.count_dtcs(0x2F) == 0 and cl.read_dtcs(0x08) == {}
    saved = json.loads(memory.read_text())
    assert saved["operation_cycle"] == SPEC.confirm_cycles + SPEC.aging_cycles
    for c in failed:
        entry = saved["dtcs"][f"{SPEC.dtc_of(c).number:06X}"]
        assert (entry["status"], entry["failed_cycles"], entry["passed_cycles"], entry["snapshots"]) == (0, 0, 0, {})


@pytest.mark.parametrize("secured", [False, True], ids=["plain", "secured"])
def test_a_dlc_fault_is_bad_length_on_plain_and_a_counted_secoc_rejection_on_secured(secured, tmp_path):
    """By design: on the secured contract a frame of the wrong length cannot be authentic, so SecOC
    refuses it before the codec sees it (counted as secoc_bad_length) and it raises no flag and no
    DTC of its own: a forged frame must not be able to force a fallback. The ECU sees a missing
    frame (SENSOR_TIMEOUT, C1001). On the plain contract the codec refuses it: BAD_LENGTH, C1005."""
    bad_length = next(d.code for d in SPEC.dtcs if d.flag == FaultFlag.BAD_LENGTH)
    timeout = next(d.code for d in SPEC.dtcs if d.flag == FaultFlag.SENSOR_TIMEOUT)
    out = tmp_path / "run"
    ecu, plant = _run(out, "dlc", 0.1, at=0.05, lasting=0.01, no_secoc=not secured)
    rejected = plant["report"]["ecu"]["rejected"]
    status, _snaps = _read(out / "ecu.dtc.json", bad_length)
    frames = round(0.01 / DT) * 2  # both axles cut to 4 bytes for 10 steps
    if secured:
        assert rejected.get("secoc_bad_length") == frames and "bad_length" not in rejected, rejected
        assert not np.any(ecu["flags"] & FaultFlag.BAD_LENGTH)
        assert status[bad_length] == 0x00 and status[timeout] == 0x26, status  # tested, passed; timed out
    else:
        assert rejected.get("bad_length") == frames and not any(r.startswith("secoc") for r in rejected), rejected
        assert np.count_nonzero(ecu["flags"] & FaultFlag.BAD_LENGTH) == round(0.01 / DT)
        assert status[bad_length] == 0x26 and status[timeout] == 0x26, status
