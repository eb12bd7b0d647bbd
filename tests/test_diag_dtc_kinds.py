"""OVERRUN's DTC (C1008-00) through the diagnostics, at the level that needs no real timing.

The real-time ECU node calls :meth:`EcuCore.note_overrun` when its periodic loop overruns a
deadline or skips periods; lock-step has no deadline to miss, so this is shown on the core and its
diagnostics stepped by hand with injected time (no bus, no clock, no sleep), each operation cycle
a power-up on one fault memory file and a shutdown, read through udsoncan's client: the flag in
the next cycle only, no fallback, the exact status byte at each step of the maturation, the
snapshot at detection, and the clear. The other kinds are shown end to end in
``tests/test_diag_faults.py`` (ESTIMATOR_DIVERGENCE too, from a control law's non-finite demand).
"""

from __future__ import annotations

import pytest

from hil_suspension.dbc import Axle, Codec, Contract, EcuMode, FaultFlag, SensorFrame
from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.diag.client import DiagClient, LockstepConnection
from hil_suspension.ecu.diag.ecu import EcuDiagnostics
from hil_suspension.ecu.diag.memory import SAVE_EVERY, FaultMemory
from hil_suspension.ecu.diag.spec import DiagSpec
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law

SPEC = DiagSpec.load()
CONTRACT = Contract.load()
CODEC = Codec(CONTRACT)
DT = CONTRACT.cycle_time_s("SENS_FRONT")
PERIOD_NS = round(DT * 1e9)
OVERRUN = next(d.code for d in SPEC.dtcs if d.flag == FaultFlag.OVERRUN)


class PoweredEcu:
    """One operation cycle: an ECU powered up on the memory file, stepped by hand with a good sensor
    set each cycle, shut down by :meth:`close`."""

    def __init__(self, memory) -> None:
        self.law = make_law("skyhook")
        self.core = EcuCore(CODEC, self.law, Estimator(dt=DT))
        seeds = iter(range(1, 1 << 30))
        self.diag = EcuDiagnostics(CONTRACT, self.core, self.law, memory,
                                   random_bytes=lambda n: next(seeds).to_bytes(n, "big"))
        self.now = 0

    def cycle(self, overrun: int = 0) -> int:
        """One control cycle (``overrun``: the periods the node's loop missed before it); the status byte."""
        k = self.core.cycles
        self.core.on_frame(CODEC.encode(SensorFrame(Axle.FRONT, k & 0xF, 0.3, 1.0, k)))
        self.core.on_frame(CODEC.encode(SensorFrame(Axle.REAR, k & 0xF, -0.2, -1.5, k)))
        self.core.note_overrun(overrun)
        self.core.cycle()
        self.now += PERIOD_NS
        assert self.diag.cycle(self.now) == []  # no tester: nothing to send
        return self.diag.memory.status_of(OVERRUN)

    def client(self) -> DiagClient:
        return DiagClient(LockstepConnection.on_virtual_bus(self.diag))

    def close(self) -> int:
        self.diag.close()
        return self.diag.memory.status_of(OVERRUN)


def _at_detection(e: PoweredEcu) -> dict:
    """What the snapshot must hold: the ECU's state in the cycle just run."""
    est = e.core.estimator
    return {"mode": int(e.core.mode), "fault_flags": int(e.core.faults), "ecu_cycle": e.core.cycles,
            "estimated_velocities": tuple(float(v) for v in est.last_quantities[:4]),
            "estimated_deflections": tuple(float(v) for v in est.last_quantities[4:8])}


def _check(snap: dict, truth: dict) -> None:
    for name, value in truth.items():
        if isinstance(value, tuple):
            assert snap[name] == pytest.approx(value, rel=1e-6, abs=1e-30), name  # float32 on the wire
        else:
            assert snap[name] == value, name


def test_overrun_matures_to_a_confirmed_dtc_with_the_exact_status_bytes_then_clears(tmp_path):
    memory = tmp_path / "ecu.dtc.json"
    assert SPEC.confirm_cycles == 2  # the bytes below are written out for it

    e = PoweredEcu(memory)  # operation cycle 1: one overrun before the 10th cycle
    assert e.diag.memory.status_of(OVERRUN) == 0x50  # never tested since the (first) clear
    assert [e.cycle() for _ in range(9)][-1] == 0x00  # tested, passed
    assert e.cycle(overrun=1) == 0x27  # TF | TFTOC | pendingDTC | TFSLC
    assert e.core.faults == FaultFlag.OVERRUN and e.core.mode is EcuMode.ACTIVE  # no fallback
    assert e.core.detected["overrun"] == 1 and e.core.fallbacks == 0
    first = _at_detection(e)
    assert first["mode"] == int(EcuMode.ACTIVE) and first["fault_flags"] == int(FaultFlag.OVERRUN)
    assert e.cycle() == 0x26 and e.core.faults == FaultFlag.NONE  # the next cycle only: testFailed clear
    assert [e.cycle() for _ in range(5)] == [0x26] * 5
    with e.client() as cl:
        snaps = cl.snapshots(OVERRUN)
    assert set(snaps) == {SPEC.snapshot_record, SPEC.latest_record}
    _check(snaps[SPEC.snapshot_record], first)
    assert snaps[SPEC.latest_record] == snaps[SPEC.snapshot_record]
    assert e.close() == 0x26

    e = PoweredEcu(memory)  # operation cycle 2: three periods skipped before the 5th cycle
    assert e.diag.memory.status_of(OVERRUN) == 0x64  # carried over: pendingDTC, TFSLC; not completed
    assert [e.cycle() for _ in range(4)] == [0x24] * 4
    assert e.cycle(overrun=3) == 0x2F  # failed in a second operation cycle while pending: confirmed
    latest = _at_detection(e)
    assert e.cycle() == 0x2E
    with e.client() as cl:
        assert cl.read_dtcs(0x08) == {OVERRUN: 0x2E}  # the only confirmed DTC: good data every cycle
        snaps = cl.snapshots(OVERRUN)
    _check(snaps[SPEC.snapshot_record], first)  # the first failure since the clear
    _check(snaps[SPEC.latest_record], latest)
    assert latest["ecu_cycle"] == 5
    assert e.close() == 0x2E

    e = PoweredEcu(memory)  # operation cycle 3: no overrun (a count of 0 periods is none)
    assert [e.cycle(overrun=0) for _ in range(5)] == [0x2C] * 5  # pendingDTC until the cycle ends
    assert not e.core.detected
    assert e.close() == 0x28  # a cycle passed: pendingDTC clear, confirmedDTC kept until aging

    e = PoweredEcu(memory)  # the workshop: ClearDiagnosticInformation (all groups), before any cycle
    assert e.diag.server.handle(bytes((0x14, 0xFF, 0xFF, 0xFF)), False, e.now) == b"\x54"
    assert e.diag.memory.status_of(OVERRUN) == 0x50  # testNotCompleted since the clear, this cycle
    assert e.diag.memory.records[SPEC.dtc_of(OVERRUN).number].snapshots == {}
    assert e.cycle() == 0x00  # tested, passed
    with e.client() as cl:  # and udsoncan's client reads it so
        assert cl.read_dtcs(0x2F) == {} and cl.snapshots(OVERRUN) == {}


# -------------------------------------------------------- maturation and aging, rule by rule
# what dbc/diagnostics.toml's [maturation] documents, on the fault memory alone (one DTC, its flag)


def _memory_cycles(pattern: str, flag: FaultFlag = FaultFlag.OVERRUN) -> list[int]:
    """Operation cycles on one fault memory: ``F`` a cycle with a failure (then passes), ``P`` one that
    ran the test without a failure, ``-`` one in which the test never ran; the status after each."""
    memory, out = FaultMemory(SPEC), []
    for c in pattern:
        memory.start_cycle()
        if c != "-":
            for flags in ((int(flag), 0) if c == "F" else (0,)):
                memory.report(flags)
        memory.end_cycle()
        out.append(memory.status_of(OVERRUN))
    return out


@pytest.mark.parametrize(("pattern", "expected"), [
    ("FF", [0x26, 0x2E]),  # confirmed in the confirm_cycles-th cycle with a failure
    ("FPF", [0x26, 0x20, 0x26]),  # a passed cycle between: pending again, not confirmed
    ("F-F", [0x26, 0x64, 0x2E]),  # a cycle without the test changes no count (TNCTOC left set at its end)
    ("FFPPP", [0x26, 0x2E, 0x28, 0x28, 0x00]),  # aged out after aging_cycles passed cycles
    ("FFP-PP", [0x26, 0x2E, 0x28, 0x68, 0x28, 0x00]),  # the untested cycle does not count towards aging
    ("FFPPFPPP", [0x26, 0x2E, 0x28, 0x28, 0x2E, 0x28, 0x28, 0x00]),  # a failure restarts the aging count
])
def test_maturation_and_aging_as_the_diagnostics_toml_documents(pattern, expected):
    assert (SPEC.confirm_cycles, SPEC.aging_cycles) == (2, 3)  # the patterns are written for these
    assert _memory_cycles(pattern) == expected


def test_status_changes_are_written_when_served_cycle_ends_at_once(tmp_path):
    """A control cycle's change marks the memory for a write (at most every SAVE_EVERY cycles), handed
    to the writer thread by write_pending (the diagnostics' slack); the start and end of an operation cycle and a clear are
    on disk when they return; a write that failed is raised."""
    import json

    path = tmp_path / "ecu.dtc.json"
    memory = FaultMemory(SPEC, path)
    memory.start_cycle()
    assert json.loads(path.read_text())["in_cycle"] is True  # at once
    timeout = int(FaultFlag.SENSOR_TIMEOUT)
    number = f"{SPEC.dtc_of('C1001-00').number:06X}"
    on_disk = lambda: json.loads(path.read_text())["dtcs"][number]["status"]  # noqa: E731
    before = on_disk()
    for flags in (timeout, 0, timeout, 0):  # four changes in four cycles: none due yet
        memory.report(flags)
    assert not memory.save_pending and not memory.write_pending()
    for _ in range(SAVE_EVERY - 5):
        memory.report(0)
    assert not memory.save_pending
    memory.report(0)  # SAVE_EVERY cycles after the cycle's start: due, not yet written
    assert memory.save_pending and on_disk() == before
    assert memory.write_pending() and not memory.save_pending
    memory.flush()  # the writer thread's file
    assert json.loads(path.read_text())["dtcs"] == json.loads(memory._text())["dtcs"]
    assert on_disk() == 0x26
    for _ in range(3 * SAVE_EVERY):  # nothing changed since: nothing more due
        memory.report(0)
    assert not memory.save_pending
    memory.report(timeout)
    for _ in range(SAVE_EVERY):
        memory.report(timeout)
    assert memory.save_pending
    memory.close()  # the node's shutdown writes what is pending
    assert not memory.save_pending and on_disk() == json.loads(memory._text())["dtcs"][number]["status"]
    memory.end_cycle()
    # read back: failing at the cycle's end (testFailed), pending, failed this cycle and since the clear
    assert FaultMemory(SPEC, path).status_of("C1001-00") == 0x27
    path.parent.joinpath("gone").mkdir()
    broken = FaultMemory(SPEC, tmp_path / "gone" / "ecu.dtc.json")
    broken.start_cycle()
    (tmp_path / "gone" / "ecu.dtc.json").unlink()
    (tmp_path / "gone").rmdir()
    broken.report(timeout)
    with pytest.raises(OSError):
        broken.end_cycle()
