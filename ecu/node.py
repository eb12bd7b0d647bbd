"""The ECU node: :class:`~hil_suspension.ecu.core.EcuCore` on a CAN bus (``hil ecu``, ``python -m hil_suspension.ecu``).

Two modes:

* ``lockstep``: event-driven; every frame with the ``SENS_REAR`` ID (valid or
  not, or the plant's remote-frame step marker when a fault removed it, see
  :mod:`plant.faults`) is answered with one cycle and one command at once (the
  plant waits for it), so results do not depend on machine speed and the
  supervision counts plant steps also when a step brings no fresh set;
* ``realtime``: a periodic loop at the DBC cycle time of the sensor frames, on the
  ECU's own monotonic clock, half a period after the plant's grid, using whatever arrived
  since the previous cycle; a sensor set not complete at the wake-up is waited for up to
  :data:`RX_WINDOW` of a period (a 60 s run over hil-local on this 2-core host: 98.4 % of the
  cycles with a fresh set, against 88.5 % without the window). The diagnostics are its
  lower-priority task: served in the cycle's slack after the command (:data:`DIAG_SLACK`).

The bus carries kernel filters for the ECU's frames only (``Contract.receive_ids``).

Records: per cycle the command time, the sensor counter used, the estimate, the force, the
fault flags and the mode, in arrays of ``capacity`` cycles allocated once and used as a ring
(nothing is allocated per cycle, memory stays bounded however long the node runs): past
``capacity`` cycles the oldest are overwritten, so the result file holds the *last*
``capacity`` cycles in order and its report's ``records`` says which (``first_cycle``,
``last_cycle``, ``dropped``).  Beside the ring a detection log keeps every change of the
fault flags or the mode (cycle, command time, flags, mode) for the whole run, small in
practice (a few entries per fault), so faults before the kept window are still matched
(:func:`hil_suspension.bench.report.fault_section`).  The timing recorders keep their
first ``capacity`` samples and count the rest (:class:`~runtime.timing.TimingRecorder`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil_suspension.dbc import Codec, Contract, FaultFlag
from hil_suspension.dbc.values import one_line
from hil_suspension.dbc.guard import guard_for
from hil_suspension.runtime import BusConfig, BusNode, MonotonicClock, PeriodicLoop, StopFlag, TimingRecorder
from hil_suspension.runtime.bus import add_bus_arguments
from hil_suspension.runtime.node import realtime_switch_interval, recent_p99_us
from hil_suspension.runtime.options import add_options, given_options, options_of
from hil_suspension.runtime.rt import RtConfig, add_rt_arguments

from .config import MODES, EcuConfig
from .core import EcuCore, stuck_counts
from .diag.ecu import EcuDiagnostics
from .estimator import Estimator, SensorNoise
from .law_types import LawError
from .laws import describe_law, is_firmware, make_law
from .steady import float_law

def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ECU node's flags: the bus, real time, and every :class:`EcuConfig` option."""
    add_bus_arguments(p)
    add_rt_arguments(p)
    add_options(p, EcuConfig)


#: flag destination -> EcuConfig field
FLAGS = {name: name for name, f in options_of(EcuConfig).items() if f.metadata["flag"]}


def config_from_args(args: argparse.Namespace) -> EcuConfig:
    return EcuConfig(**given_options(args, EcuConfig, FLAGS), rt=RtConfig.from_args(args))


#: real time: a sensor set not complete when the ECU wakes (half a period after the plant's grid) is
#: waited for up to this fraction of a period after the ECU's deadline, then the cycle runs without it
#: (predict only, counted towards SENSOR_TIMEOUT); the cycle still ends before the plant's next step
RX_WINDOW = 0.3

#: real time: the diagnostics (ISO-TP and the UDS requests, up to a few hundred microseconds each
#: on this project's 2-core host) are a lower-priority task in the control cycle's slack: served
#: after the cycle's command and status are out, and only while at least this fraction of a period
#: is left before the loop's next deadline; else they wait for a later cycle, at most
#: :data:`~hil_suspension.ecu.diag.ecu.MAX_DEFER_NS` (20 ms; then served anyway: the answer is due within P2, 50 ms)
DIAG_SLACK = 0.7

#: the fault flags' bits and names, for the status
_FLAG_NAMES = tuple((int(f), f.name) for f in FaultFlag if f)


class CheckedLaw:
    """A control law whose every answer is checked: two finite-or-not numbers (the front and rear
    force demands, N). A law that raises, or returns another number of values, stops the ECU
    with a :class:`~ecu.law_types.LawError` naming the law, the cycle and the cause (a shape
    error deep inside the estimator would name none of them). Other attributes are the law's."""

    __slots__ = ("law", "name", "calls")

    def __init__(self, law: Any, name: str) -> None:
        self.law = law
        self.name = name
        self.calls = 0

    def __call__(self, corner: Any) -> np.ndarray:
        c = self.calls
        self.calls = c + 1
        try:
            u = np.asarray(self.law(corner), dtype=float)
        except Exception as exc:
            raise self._failed(c, exc) from exc
        if u.shape != (2,):
            got = f"{u.size} values" if u.ndim <= 1 else f"an array of shape {u.shape}"
            raise LawError(f"control law {self.name!r} returned {got}, expected 2 (front and rear force, N)")
        return u

    def float_law(self) -> Any:
        """The law's float form (:meth:`~ecu.laws.ControlLaw.float_law`), counted and checked as a call; or None."""
        inner = float_law(self.law)
        if inner is None:
            return None

        def forces(b0: float, b1: float, w0: float, w1: float, r0: float, r1: float) -> tuple[float, float]:
            c = self.calls  # the six floats by name: no tuple packed and unpacked per cycle
            self.calls = c + 1
            try:
                return inner(b0, b1, w0, w1, r0, r1)
            except Exception as exc:
                raise self._failed(c, exc) from exc

        return forces

    def _failed(self, cycle: int, exc: Exception) -> LawError:
        return LawError(f"control law {self.name!r} failed at cycle {cycle}: {type(exc).__name__}: "
                        f"{one_line(exc)}")

    def __getattr__(self, name: str) -> Any:
        return getattr(self.law, name)


class EcuNode(BusNode):
    """The ECU process: bus in, bus out, records in a preallocated ring and a detection log."""

    name = "ECU"

    def __init__(self, config: EcuConfig, bus_config: BusConfig, bus: can.BusABC | None = None) -> None:
        self.config = config
        self.contract = Contract.load(config.dbc)
        super().__init__(bus_config, bus, self.contract.receive_ids("ECU"), config.result, config.rt)
        self.codec = Codec(self.contract)
        #: the SecOC layer (None on a plain contract): verifies every frame first, signs what the ECU sends
        self.guard = guard_for(self.contract, "ECU", config.secoc_key)
        self._sign = self.guard.sign if self.guard is not None else (lambda msg: msg)
        self.period_s = self.contract.cycle_time_s("SENS_FRONT")
        self.status_every = max(1, round(self.contract.cycle_time_s("ECU_STATUS") / self.period_s))
        gains = dict(config.gains)
        if is_firmware(config.law):
            gains.setdefault("dt", self.period_s)  # the firmware's dt is this DBC's cycle time
        #: the control law (as made; the core calls it through :class:`CheckedLaw`)
        self.law = law = make_law(config.law, **gains)
        noise = SensorNoise(body_density=config.body_density, wheel_density=config.wheel_density,
                            body_lsb=self.contract.signal_resolution("BODY_ACC_F"),
                            wheel_lsb=self.contract.signal_resolution("WHEEL_ACC_F"))
        stuck = stuck_counts(noise, self.period_s) if config.stuck_count is None else config.stuck_count or None
        self.core = EcuCore(self.codec, CheckedLaw(law, config.law), Estimator(dt=self.period_s, noise=noise, **config.estimator_options()),
                            config.timeout_cycles, config.recover_cycles, stuck_count=stuck,
                            nis_limit=config.nis_limit, nis_cycles=config.nis_cycles)
        #: UDS over ISO-TP (:mod:`hil_suspension.ecu.diag`): gets the diagnostic request frames, runs once per cycle
        self.diag = EcuDiagnostics.for_node(self)
        self._rear_id = self.contract.frame_id("SENS_REAR")
        self._step_end_id = self.contract.frame_id("STEP_END") if "STEP_END" in self.contract.message_names else -1
        self._capacity = n = config.capacity
        # monotonic ns when the command was ready, just before it was sent: in lock-step the plant
        # cannot have sent the next step yet, so matching cycles to steps by time is exact
        self.rec_time = np.zeros(n, dtype=np.int64)
        self.rec_counter = np.zeros(n, dtype=np.int8)  # sensor counter used (-1: none)
        # the estimator's 8 quantities per cycle in one row (one store a cycle), seen as two arrays
        self._rec_q = np.zeros((n, 8))
        self.rec_est = self._rec_q[:, :4]  # body_vel f/r, wheel_vel f/r
        self.rec_defl = self._rec_q[:, 4:]  # tire_deflection f/r, susp_deflection f/r (m), for the NEES
        self.rec_force = np.zeros((n, 2))
        self.rec_flags = np.zeros(n, dtype=np.uint16)  # fault flags after the cycle
        self.rec_mode = np.zeros(n, dtype=np.uint8)
        self.n = 0  # cycles recorded; cycle c is at index c % capacity
        #: (cycle, command time ns, fault flags, mode) at the first cycle and at every change of either
        self.changes: list[tuple[int, int, int, int]] = []
        self._flags_mode = (-1, -1)  # flags and mode of the previous cycle
        self.compute = TimingRecorder("ecu_compute", n)
        self.rx_to_tx = TimingRecorder("ecu_rx_to_tx", n)
        self.lateness = TimingRecorder("ecu_lateness", n)
        # kernel receive time stamp (CLOCK_REALTIME on socketcan) to send, on the same clock
        self.kernel_rx_to_tx = TimingRecorder("ecu_kernel_rx_to_tx", n)
        self._kernel_ts = bus_config.interface == "socketcan"
        self.loop: PeriodicLoop | None = None

    def _record(self, res: Any, t_ready: int) -> None:
        c = self.n
        i = c % self._capacity
        self.rec_time[i] = t_ready
        self.rec_counter[i] = -1 if res.sensor_counter is None else res.sensor_counter
        core = self.core
        # body_vel f/r, wheel_vel f/r, tire_defl f/r, susp_defl f/r: rec_est and rec_defl at once
        self._rec_q[i] = core.estimator.quantity_list()
        command, force = res.command, self.rec_force
        force[i, 0] = command.force_front
        force[i, 1] = command.force_rear
        state = int(core.faults), int(res.mode)
        self.rec_flags[i], self.rec_mode[i] = state
        if state != self._flags_mode:
            self.changes.append((c, t_ready, *state))
            self._flags_mode = state
        self.n = c + 1

    def records_kept(self) -> dict[str, int]:
        """What the records hold: ``cycles`` run, ``kept`` (the last ones, from ``first_cycle`` to
        ``last_cycle``), ``dropped`` (the earlier ones, overwritten), the ring's ``capacity`` and the
        detection log's ``changes``."""
        n, cap = self.n, self.config.capacity
        kept = min(n, cap)
        return {"cycles": n, "kept": kept, "first_cycle": n - kept, "last_cycle": n - 1, "dropped": n - kept,
                "capacity": cap, "changes": len(self.changes)}

    def _run_cycle(self, bus: can.BusABC, t_rx: int, rx_stamp: float = 0.0, diag_until: int | None = None) -> None:
        """One cycle: the core, its command, the status when due, the diagnostics. ``diag_until``
        (real time): the monotonic time after which the diagnostics are not served in this cycle
        (:data:`DIAG_SLACK`); ``None``: always served (lock-step: the simulated time decides)."""
        t0 = time.monotonic_ns()
        res = self.core.cycle()
        msg = self._sign(self.codec.encode(res.command))
        t1 = time.monotonic_ns()
        bus.send(msg)
        t_tx = time.monotonic_ns()
        self.compute.record(t1 - t0)
        if res.updated:
            self.rx_to_tx.record(t_tx - t_rx)
            if self._kernel_ts and rx_stamp:
                self.kernel_rx_to_tx.record(time.time_ns() - int(rx_stamp * 1e9))
        self._record(res, t1)
        if self.core.cycles % self.status_every == 0:
            bus.send(self._sign(self.codec.encode(self.core.status_frame())))
        for frame in self.diag.cycle(serve=diag_until is None or time.monotonic_ns() <= diag_until):
            bus.send(frame)
        self.tick_status()

    def _forged(self, msg: can.Message) -> bool:
        """Whether ``msg`` fails SecOC (counted by reason, nothing else changes)."""
        reason = self.guard.verify(msg) if self.guard is not None else None
        if reason is not None:
            self.core.rejected[reason] += 1
        return reason is not None

    def _serve(self, bus: can.BusABC, stop: StopFlag) -> None:
        """Answer sensor sets until ``stop`` is set."""
        if self.config.mode == "lockstep":
            self._serve_lockstep(bus, stop)
        else:
            with realtime_switch_interval():
                self._serve_realtime(bus, stop)

    def _serve_lockstep(self, bus: can.BusABC, stop: StopFlag) -> None:
        while not stop.is_set():
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                self.take_lockstep_frame(bus, msg)

    def take_lockstep_frame(self, bus: can.BusABC, msg: can.Message) -> None:
        """One frame received in lock-step: SecOC first, then the core; a frame that ends a step is
        answered at once with a cycle and its command on ``bus``. The threaded loop calls it for
        every frame it receives, a cooperative scheduler (:mod:`runtime.coop`) likewise."""
        if self._forged(msg):
            return  # a forged frame neither feeds the ECU nor ends a step
        fid = msg.arbitration_id
        if msg.is_extended_id or (fid != self._rear_id and fid != self._step_end_id):
            if self.diag.wants(msg):
                self.diag.on_frame(msg)
            else:
                self.core.on_frame(msg)
            return
        # (the diagnostics' requests are other DBC messages: their IDs are neither of these)
        # SENS_REAR (valid or not, as E2E judges it) ends a step; so does the end-of-step marker
        # (STEP_END on a secured contract, a remote SENS_REAR on the plain one), with no fresh data
        if fid == self._rear_id and not msg.is_remote_frame:
            self.core.on_frame(msg)
        self._run_cycle(bus, time.monotonic_ns(), msg.timestamp)

    def _serve_realtime(self, bus: can.BusABC, stop: StopFlag) -> None:
        self.loop = loop = PeriodicLoop(int(round(self.period_s * 1e9)), MonotonicClock(),
                                        lateness_recorder=self.lateness)
        # half a period after the plant's grid (runtime.loop.PeriodicLoop.start_in_phase): its sensor
        # set is on the bus when the ECU wakes, whichever node started first
        loop.start_in_phase(loop.period_ns // 2)
        window = int(loop.period_ns * RX_WINDOW)
        slack = int(loop.period_ns * DIAG_SLACK)
        while not stop.is_set():
            tick = loop.wait()
            if tick.skipped:  # the filter and the step count go on through the periods slept through
                self.core.skip(tick.skipped)
            t_rx, stamp = time.monotonic_ns(), 0.0
            complete = False
            until = tick.deadline_ns + window  # a set not complete at the wake-up is waited for until then
            while True:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    wait_s = (until - time.monotonic_ns()) / 1e9
                    if complete or wait_s <= 0 or (msg := bus.recv(timeout=wait_s)) is None:
                        break
                if self._forged(msg):
                    continue
                if self.diag.wants(msg):
                    self.diag.on_frame(msg)
                    continue
                complete = self.core.on_frame(msg) or complete
                t_rx, stamp = time.monotonic_ns(), msg.timestamp
            # over a quarter period past the deadline (a late wake-up, a long drain), the plant's next set
            # may be in: one "timelier" than the reference is that, not a shorter delay (EcuCore._lateness)
            self.core.woke_late = time.monotonic_ns() - tick.deadline_ns > loop.period_ns // 4
            self._run_cycle(bus, t_rx, stamp, loop.next_deadline_ns - slack)
            loop.mark_done()
            late = loop.overruns + loop.missed
            self.core.note_overrun(late - self.core.overruns)
            self.core.overruns = late

    def status(self) -> dict[str, Any]:
        """The latest cycle: mode, fault flags, forces (N), estimated states (m/s), the lateness p99
        of the latest cycles (real-time mode) and the frames rejected (:meth:`BusNode.write_status`)."""
        c = self.n - 1
        out: dict[str, Any] = {"cycle": c, "rejected": sum(self.core.rejected.values()),
                               "lateness_p99_us": recent_p99_us(self.lateness)}
        if c < 0:
            return out
        i = c % self._capacity
        est, flags = self.rec_est[i], int(self.rec_flags[i])
        out.update(mode=self.core.mode.name, faults=[name for bit, name in _FLAG_NAMES if flags & bit],
                   force_N=[float(self.rec_force[i, 0]), float(self.rec_force[i, 1])],
                   estimate=dict(zip(("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear"),
                                     map(float, est))))
        return out

    def report(self) -> dict[str, Any]:
        rep = self.core.report()
        rep.update(
            law=describe_law(self.law), run_mode=self.config.mode,
            timing={r.name: r.summary() for r in (self.compute, self.rx_to_tx, self.kernel_rx_to_tx, self.lateness)
                    if r.count},
            loop={"missed": self.loop.missed, "overruns": self.loop.overruns} if self.loop else None,
            saturated=dict(self.codec.saturated),
            rt=self.rt_report,
            records=self.records_kept(),
            diag=self.diag.report(),
            secoc_resyncs=self.guard.resyncs if self.guard is not None else None,
        )
        return rep

    def write_result(self, path: str | Path) -> None:
        """The report and the kept records in cycle order (``first_cycle`` ...), and the detection log
        (``changes_cycle``, ``changes_time_ns``, ``changes_flags``, ``changes_mode``)."""
        self.diag.close()  # the operation cycle ends with the node
        n, cap = self.n, self.config.capacity
        start = n % cap if n > cap else 0

        def ordered(a: np.ndarray) -> np.ndarray:
            return np.concatenate([a[start:], a[:start]]) if start else a[:n]

        log = np.array(self.changes, dtype=np.int64).reshape(-1, 4)
        # a real-time loop's wake-up lateness, one sample per cycle run, beside time_ns (when none was overwritten)
        lateness = {"lateness_ns": self.lateness.samples()} if len(self.lateness) and n <= cap else {}
        np.savez(path, report=json.dumps(self.report()), first_cycle=n - min(n, cap), **lateness,
                 time_ns=ordered(self.rec_time), counter=ordered(self.rec_counter), estimate=ordered(self.rec_est),
                 deflection=ordered(self.rec_defl),
                 force=ordered(self.rec_force), flags=ordered(self.rec_flags), mode=ordered(self.rec_mode),
                 changes_cycle=log[:, 0], changes_time_ns=log[:, 1], changes_flags=log[:, 2].astype(np.uint16),
                 changes_mode=log[:, 3].astype(np.uint8))
