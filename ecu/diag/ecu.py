"""The ECU's diagnostics as the node runs them: frames in, one call per control cycle, frames out.

:class:`EcuDiagnostics` holds the UDS server, the fault memory and the two ISO-TP links (physical
requests, and functional ones, which must be single frames: ISO 15765-2 has no flow control
towards a functional group, so a functional first frame is dropped). The node hands it the frames
of the diagnostic request IDs (:meth:`EcuDiagnostics.wants`, :meth:`EcuDiagnostics.on_frame`)
and calls :meth:`EcuDiagnostics.cycle` once per control cycle, after the cycle's supervision,
with the ECU's time; it returns the frames to send. Per cycle, in order: the fault memory takes the
cycle's fault flags (every DTC's test result), staged gain writes take effect for the next cycle,
the session timer runs, ISO-TP receives, complete requests are answered, ISO-TP sends; an answered
ECUReset is carried out once its response is out.

The operation cycle starts when the diagnostics are made (the ECU's power-up) and ends at
:meth:`EcuDiagnostics.close` (its shutdown), and at each ECUReset.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from hil_suspension.dbc import Contract
from hil_suspension.ecu.core import EcuCore

from .data import EcuView
from .memory import FaultMemory
from .server import UdsServer
from .spec import DiagSpec
from .transport import ClockedTransport, isotp_params

__all__ = ["EcuDiagnostics", "memory_path_for", "MAX_DEFER_NS"]

#: how long the diagnostics may wait for slack (``cycle(serve=False)``) before they are served anyway,
#: ns: 20 ms, well within the answer's P2 of 50 ms. A time, not a count of cycles: cycles that overrun
#: (a slow host, an emulated VM where one takes 25 ms) must not stretch it (20 cycles were 0.5-12 s there,
#: past the tester's 1 s consecutive-frame time-out)
MAX_DEFER_NS = 20_000_000


def memory_path_for(result: str | Path | None) -> Path | None:
    """The fault memory file of an ECU whose result file is ``result``: ``ecu.dtc.json`` beside it."""
    return None if result is None else Path(result).with_name("ecu.dtc.json")


class EcuDiagnostics:
    """UDS over ISO-TP for one ECU (see the module docstring).

    Parameters
    ----------
    contract
        The DBC (the diagnostic CAN IDs).
    core, law
        The ECU's logic and its control law (read; gains written at cycle boundaries).
    memory_path
        The fault memory file (``None``: in memory only).
    spec
        The diagnostics contract (the packaged ``diagnostics.toml`` by default).
    now_ns
        The ECU's time at power-up, on the clock later given to :meth:`cycle`.
    run_tests
        Whether each cycle reports the supervision's results to the fault memory (False: an ECU
        without sensor data whose memory is only read, :func:`~hil_suspension.ecu.diag.client.open_memory`).
    power_up
        Whether making it starts an operation cycle (False: the memory as the last one left it, its
        testFailedThisOperationCycle bits kept, until an ECUReset starts one; nothing is written).
    """

    def __init__(self, contract: Contract, core: EcuCore, law: Any, memory_path: str | Path | None = None,
                 spec: DiagSpec | None = None, now_ns: int = 0,
                 random_bytes: Callable[[int], bytes] = os.urandom, run_tests: bool = True,
                 power_up: bool = True) -> None:
        self.spec = spec = spec or DiagSpec.load()
        self.phys_id, self.func_id, self.resp_id = spec.ids(contract)
        self._now = now_ns
        self.view = view = EcuView(spec, core, law, lambda: self.memory.operation_cycle)
        self.memory = FaultMemory(spec, memory_path, view.snapshot)
        self.server = UdsServer(spec, view, self.memory, random_bytes, now_ns)
        params = isotp_params(spec.transport)
        self.physical = ClockedTransport(self._clock, self.phys_id, self.resp_id, params)
        self.functional = ClockedTransport(self._clock, self.func_id, self.resp_id, params)
        self._core = core
        self._run_tests = run_tests
        #: the ECU's time (ns) when :meth:`cycle` is not given one
        self.clock: Callable[[], int] = lambda: self._now
        if power_up:
            self.memory.start_cycle()
        self.dropped_functional = 0
        #: cycles whose serving was deferred while ISO-TP had work (``cycle(serve=False)``)
        self.deferred = 0
        self._waiting_since: int | None = None  # when something began to wait for slack (ns)
        # both links idle and no frame since: a cycle skips their checks (links change only in
        # on_frame and in cycle)
        self._quiet = True

    @classmethod
    def for_node(cls, node: Any) -> EcuDiagnostics:
        """The diagnostics of an :class:`~hil_suspension.ecu.node.EcuNode`: its contract, core and law, the
        fault memory (its ``dtc_memory``, else beside its result file), and its clock: in lock-step the simulated time (control
        cycles times the DBC cycle), in real time the monotonic clock."""
        core = node.core
        if node.config.mode == "lockstep":
            period_ns = int(round(node.period_s * 1e9))
            clock: Callable[[], int] = lambda: core.cycles * period_ns
        else:
            clock = time.monotonic_ns
        memory = node.config.dtc_memory or memory_path_for(node.config.result)
        diag = cls(node.contract, core, node.law, memory, now_ns=clock())
        diag.clock = clock
        return diag

    def _clock(self) -> int:
        return self._now

    def wants(self, msg: can.Message) -> bool:
        """Whether ``msg`` is a diagnostic request for this ECU (and not for the control loop)."""
        return not msg.is_extended_id and msg.arbitration_id in (self.phys_id, self.func_id)

    def on_frame(self, msg: can.Message) -> None:
        """Take one diagnostic request frame (remote and CAN FD frames are not ISO-TP here: dropped)."""
        if msg.is_remote_frame or msg.is_fd or not msg.data:
            return
        self._quiet = False
        if msg.arbitration_id == self.phys_id:
            self.physical.feed(msg)
        elif msg.data[0] >> 4 == 0:  # functional: single frames only
            self.functional.feed(msg)
        else:
            self.dropped_functional += 1

    def cycle(self, now_ns: int | None = None, serve: bool = True) -> list[can.Message]:
        """One control cycle's diagnostics at ``now_ns`` (default: :attr:`clock`); the frames to send.

        ``serve``: whether this cycle has slack for ISO-TP, the requests and the fault memory's
        file. False does only the cycle's bookkeeping (the tests' results, staged gains, session
        timer): the frames received and the memory's pending write wait for a later cycle, as a
        lower-priority task waits for the control task's slack (the real-time node,
        :data:`~hil_suspension.ecu.node.DIAG_SLACK`), at most :data:`MAX_DEFER_NS` on the clock
        (then they are served anyway); :attr:`deferred` counts the cycles something waited."""
        self._now = now_ns = self.clock() if now_ns is None else now_ns
        server = self.server
        if server.reset_pending is not None and not self.physical.sending():
            server.reset(now_ns)  # an answered ECUReset, carried out once its response is out
        if self._run_tests:
            self.memory.report(int(self._core.faults))
        server.cycle()
        server.tick(now_ns)
        memory = self.memory
        if not self._quiet and self.physical.idle() and self.functional.idle():
            self._quiet = True  # nothing on ISO-TP: later cycles skip the links' checks
        if memory.save_pending or not self._quiet:  # something to serve
            if not serve:
                if self._waiting_since is None:
                    self._waiting_since = now_ns
                if now_ns - self._waiting_since < MAX_DEFER_NS:
                    self.deferred += 1
                    return []
            self._waiting_since = None
            memory.write_pending()  # the fault memory's file, written with the requests' slack
        if self._quiet:
            return []
        for link, functional in ((self.physical, False), (self.functional, True)):
            link.process(do_tx=False)
            while link.available():
                request = link.recv()
                if request is None:
                    break
                response = server.handle(bytes(request), functional, now_ns)
                if response is not None:
                    self.physical.send(response)
        self.physical.process(do_rx=False)
        return self.physical.take_outbox() + self.functional.take_outbox()

    def close(self) -> None:
        """The ECU's shutdown: the operation cycle ends (pending cleared where the tests passed, aging)."""
        self.memory.end_cycle()
        self.memory.close()

    def report(self) -> dict[str, Any]:
        """For the run report: the DTCs that are not in their cleared state, requests, gain writes."""
        dtcs = {r.spec.code: r.status for r in self.memory.records.values() if r.status & ~0x50}
        return {**self.server.describe(), "operation_cycle": self.memory.operation_cycle, "dtcs": dtcs,
                "memory_file": None if self.memory.path is None else str(self.memory.path),
                "isotp_errors": {**self.physical.errors, **self.functional.errors},
                "dropped_functional": self.dropped_functional, "deferred_cycles": self.deferred}
