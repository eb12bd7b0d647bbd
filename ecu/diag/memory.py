"""The fault memory: one DTC per supervision fault flag, ISO 14229-1 status bits, maturation and aging.

Every control cycle runs every test once (:meth:`FaultMemory.report`): a DTC's test *fails* in
a cycle whose fault flags (:attr:`EcuCore.faults <hil_suspension.ecu.core.EcuCore.faults>`) hold
its flag, and *passes* otherwise. The status byte (ISO 14229-1 D.2) follows:

===  ====================================  ===================================================
bit  name                                  set / cleared
===  ====================================  ===================================================
0    testFailed                            the latest result failed / it passed
1    testFailedThisOperationCycle          a failure in this cycle / a new operation cycle
2    pendingDTC                            a failure / the end of a cycle that completed
                                           without failure
3    confirmedDTC                          failed in ``confirm_cycles`` operation cycles in a
                                           row (counted while pending) / aged out
4    testNotCompletedSinceLastClear        at a clear / the first result
5    testFailedSinceLastClear              a failure / a clear, or aged out
6    testNotCompletedThisOperationCycle    at the start of a cycle / the first result in it
===  ====================================  ===================================================

Aging: a confirmed DTC whose test passed without failure in ``aging_cycles`` operation cycles
in a row loses confirmedDTC and testFailedSinceLastClear, and its snapshots are erased.
bit 7 (warningIndicatorRequested) is not supported (the status availability mask is 0x7F).

An operation cycle is one run of the ECU or the time between two ECUResets: :meth:`start_cycle`
and :meth:`end_cycle` are called by the diagnostics at those points, never by the memory itself.
The memory persists in a JSON file, so maturation and aging carry across runs on the same file.
It is written atomically at the start and end of each operation cycle and at a clear, at once; the
status changes within a cycle are written at most every :data:`SAVE_EVERY` control cycles, and
not by the report that finds them due: :meth:`FaultMemory.report` only sets
:attr:`FaultMemory.save_pending`, and the diagnostics, when they are served in the real-time control
cycle's slack (:mod:`hil_suspension.ecu.diag.ecu`), make the text and hand it to a writer thread
(:meth:`FaultMemory.write_pending`, :class:`~hil_suspension.dbc.background.LatestWriter`): the file
system's time is the thread's (a rename took up to 30 ms now and then on this host), and the real-time
loops run with a short GIL switch interval (:data:`hil_suspension.runtime.node.REALTIME_SWITCH_S`), so
the thread's Python steps hold the loop for at most that long. A real-time run whose flags toggled
wrote about one file every third 1 ms cycle, each 0.5-1 ms of the loop's time, when every change was
written in the loop. A crash loses at most the last ``SAVE_EVERY`` cycles' changes (and the cycles the
write waited for slack).

Snapshots (freeze frames): at a DTC's first failure since the last clear, record
``snapshot_record`` holds the snapshot DIDs' bytes at that cycle; at every new failure (testFailed
rising) record ``latest_record`` is overwritten.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


from hil_suspension.dbc.background import LatestWriter
from hil_suspension.runtime.node import write_text_atomically

from .spec import DiagError, DiagSpec, DtcSpec

__all__ = ["FaultMemory", "DtcRecord", "STATUS_BITS", "status_names", "TF", "TFTOC", "PDTC", "CDTC", "TNCSLC", "TFSLC", "TNCTOC", "AVAILABILITY"]

TF, TFTOC, PDTC, CDTC, TNCSLC, TFSLC, TNCTOC = (1 << i for i in range(7))
#: the status bits this ECU supports
AVAILABILITY = 0x7F
#: status of a DTC never tested since the last clear (ISO 14229-1 D.2: bits 4 and 6)
CLEARED = TNCSLC | TNCTOC
#: ISO 14229-1 names of the status bits, bit 0 first
STATUS_BITS = ("testFailed", "testFailedThisOperationCycle", "pendingDTC", "confirmedDTC",
               "testNotCompletedSinceLastClear", "testFailedSinceLastClear", "testNotCompletedThisOperationCycle",
               "warningIndicatorRequested")


def status_names(status: int) -> list[str]:
    """The names of the bits set in a DTC status byte."""
    return [name for i, name in enumerate(STATUS_BITS) if status >> i & 1]


@dataclass(slots=True)
class DtcRecord:
    """One DTC's state: status byte, maturation counters, snapshots (record number -> DID -> bytes)."""

    spec: DtcSpec
    status: int = CLEARED
    failed_cycles: int = 0  # operation cycles with a failure while pending, for confirmation
    passed_cycles: int = 0  # operation cycles in a row without failure since confirmed, for aging
    snapshots: dict[int, dict[int, bytes]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"status": self.status, "failed_cycles": self.failed_cycles, "passed_cycles": self.passed_cycles,
                "snapshots": {str(r): {f"{d:04X}": v.hex() for d, v in s.items()} for r, s in self.snapshots.items()}}

    def load(self, d: dict[str, Any]) -> None:
        self.status = int(d["status"]) & AVAILABILITY
        self.failed_cycles, self.passed_cycles = int(d["failed_cycles"]), int(d["passed_cycles"])
        self.snapshots = {int(r): {int(k, 16): bytes.fromhex(v) for k, v in s.items()} for r, s in d["snapshots"].items()}


#: control cycles between two writes of the changes within an operation cycle (0.1 s at 1 kHz)
SAVE_EVERY = 100


class FaultMemory:
    """The ECU's DTCs, fed once per control cycle with the supervision's fault flags.

    Parameters
    ----------
    spec
        The diagnostics contract (DTC list, thresholds, snapshot DIDs).
    path
        The JSON file the memory persists in (None: kept in memory only).
    snapshot
        Called at a failure: the snapshot DIDs' bytes at that cycle (DID -> bytes).
    """

    def __init__(self, spec: DiagSpec, path: str | Path | None = None,
                 snapshot: Callable[[], dict[int, bytes]] = dict) -> None:
        self.spec = spec
        self.path = Path(path) if path is not None else None
        self._snapshot = snapshot
        self.records = {d.number: DtcRecord(d) for d in spec.dtcs}
        self._by_flag = [(int(d.flag), self.records[d.number]) for d in spec.dtcs]
        self.operation_cycle = 0
        self.in_cycle = False
        self._dirty = False
        self._last_flags = -1  # report() with the same flags again changes nothing: skipped
        #: changes waiting to be written (:meth:`write_pending`)
        self.save_pending = False
        path = self.path
        self._writer = LatestWriter(lambda text: write_text_atomically(path, text), "dtc-memory")
        self._reports = 0   # report() calls (control cycles) in this operation cycle
        self._saved_at = 0  # the report() count at the latest write
        if self.path is not None and self.path.exists():
            self._load()

    def _load(self) -> None:
        assert self.path is not None
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            self.operation_cycle = int(data["operation_cycle"])
            for key, rec in data["dtcs"].items():
                if int(key, 16) in self.records:
                    self.records[int(key, 16)].load(rec)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise DiagError(f"fault memory {self.path} is unreadable ({type(exc).__name__}: {exc}); "
                            f"move it away to start with an empty memory") from None

    def _text(self) -> str:
        data = {"operation_cycle": self.operation_cycle, "in_cycle": self.in_cycle,
                "dtcs": {f"{n:06X}": r.to_json() for n, r in self.records.items()}}
        return json.dumps(data) + "\n"  # no indent: json's C encoder, a fraction of the pure one's time

    def save(self) -> None:
        """Write the memory atomically (a temporary file renamed over the old one), now: after any
        write the background writer still had to do."""
        self._dirty = False
        self._saved_at = self._reports
        self.save_pending = False
        if self.path is not None:
            self._writer.flush()
            write_text_atomically(self.path, self._text())

    def flush(self) -> None:
        """Wait until the background writer has written what it was handed (its error raised here)."""
        self._writer.flush()

    def close(self) -> None:
        """Write what is pending and end the background writer (the memory stays usable)."""
        self.write_pending()
        self._writer.close()

    def save_later(self) -> None:
        """Mark the memory's state for the next :meth:`write_pending` (the control cycle's path)."""
        self._dirty = False
        self._saved_at = self._reports
        self.save_pending = self.path is not None

    def write_pending(self) -> bool:
        """Hand the memory's text to the background writer if :meth:`save_later` marked it (the file
        system's time, a rename now and then tens of milliseconds, is the writer thread's); whether it did."""
        if not self.save_pending:
            return False
        self.save_pending = False
        self._writer.put(self._text())
        return True

    # ------------------------------------------------------------------ operation cycles
    def start_cycle(self) -> None:
        """A new operation cycle: testFailedThisOperationCycle cleared, not completed this cycle."""
        self.operation_cycle += 1
        self.in_cycle = True
        self._last_flags = -1
        for rec in self.records.values():
            rec.status = (rec.status & ~TFTOC) | TNCTOC
        self.save()

    def end_cycle(self) -> None:
        """The end of an operation cycle: pending cleared where the test completed and passed;
        the confirmation counter reset there, the aging counter advanced."""
        if not self.in_cycle:
            return
        self.in_cycle = False
        for rec in self.records.values():
            if rec.status & TNCTOC:
                continue  # not tested this cycle: nothing matures, nothing ages
            if rec.status & TFTOC:
                rec.passed_cycles = 0
                continue
            rec.status &= ~PDTC
            rec.failed_cycles = 0
            if rec.status & CDTC:
                rec.passed_cycles += 1
                if rec.passed_cycles >= self.spec.aging_cycles:
                    rec.status &= ~(CDTC | TFSLC)
                    rec.passed_cycles = 0
                    rec.snapshots.clear()
        self.save()

    # ------------------------------------------------------------------ tests
    def report(self, flags: int) -> None:
        """The result of every DTC's test in this control cycle: failed where ``flags`` holds its flag."""
        if not self.in_cycle:
            return
        self._reports += 1
        if flags == self._last_flags:
            if self._dirty and self._reports - self._saved_at >= SAVE_EVERY:
                self.save_later()
            return
        self._last_flags = flags
        for bit, rec in self._by_flag:
            old = rec.status
            if flags & bit:
                self._failed(rec, old)
            elif old & (TF | TNCTOC | TNCSLC):
                rec.status = old & ~(TF | TNCTOC | TNCSLC)
            if rec.status != old:
                self._dirty = True
        if self._dirty and self._reports - self._saved_at >= SAVE_EVERY:
            self.save_later()

    def _failed(self, rec: DtcRecord, old: int) -> None:
        if old & TF:
            return  # still failing: nothing new
        first_in_cycle = not old & TFTOC
        snap = self._snapshot()
        if self.spec.snapshot_record not in rec.snapshots:
            rec.snapshots[self.spec.snapshot_record] = snap
        rec.snapshots[self.spec.latest_record] = snap
        status = (old | TF | TFTOC | PDTC | TFSLC) & ~(TNCTOC | TNCSLC)
        if first_in_cycle:
            rec.failed_cycles += 1
            rec.passed_cycles = 0
            if rec.failed_cycles >= self.spec.confirm_cycles:
                status |= CDTC
        rec.status = status

    # ------------------------------------------------------------------ tester
    def clear(self, group: int) -> bool:
        """ClearDiagnosticInformation of ``group`` (0xFFFFFF: all DTCs, else one DTC number);
        False when the group names no DTC of this ECU."""
        if group == 0xFFFFFF:
            chosen: Iterable[DtcRecord] = self.records.values()
        elif group in self.records:
            chosen = (self.records[group],)
        else:
            return False
        for rec in chosen:
            rec.status = CLEARED
            rec.failed_cycles = rec.passed_cycles = 0
            rec.snapshots.clear()
        self._last_flags = -1
        self.save()
        return True

    def matching(self, mask: int) -> list[DtcRecord]:
        """The DTCs whose status has any bit of ``mask`` (ISO 14229-1: status & mask != 0)."""
        return [r for r in self.records.values() if r.status & mask & AVAILABILITY]

    def status_of(self, code: str) -> int:
        """The status byte of the DTC ``code`` (``'C1001-00'``)."""
        return self.records[self.spec.dtc_of(code).number].status
