"""The plant node: :class:`~hil_suspension.plant.core.PlantCore` on a CAN bus (``hil plant``, ``python -m hil_suspension.plant``).

Per step ``k`` it samples the accelerometers, sends ``SENS_FRONT`` and
``SENS_REAR`` (alive counter ``k mod 16``), the truth and ride-height frames at
their own DBC cycle times, and advances the vehicle with the actuator command:

* ``lockstep``: it waits for the ``ACT_CMD`` that echoes this step's sensor
  counter before advancing, so the run is the same on any machine at any speed;
* ``realtime``: a periodic loop at the DBC cycle time; each step uses the
  latest valid command received.

The plant obeys the DBC as the ECU does for its inputs: a frame it receives is
used only when it is what the contract says, else it is counted in ``rejected``
by reason and changes nothing: ``fd_frame`` (CAN FD on an ID whose message is
classical CAN), ``remote`` (a remote frame on a contract ID), the codec's
reasons (``bad_length``: wrong DLC, ``unknown_id``, ``malformed``), the E2E
statuses (``wrong_crc``, ``repeated``, ``wrong_sequence``, ``sync``) and
``out_of_range`` (a command value outside its DBC ``[min|max]``).  The force is
the last valid command's; no valid command for ``--command-timeout`` cycles: the
actuator force goes to zero (passive), counted as ``command_timeouts``.  The
actuators are bounded by the DBC's ``FORCE_F`` / ``FORCE_R`` range whatever
``--force-limit`` says (:meth:`PlantConfig.actuator`).

``--fault KIND@START[+DURATION][:PARAMS]`` (repeatable, :mod:`plant.faults`)
changes the readings and sensor frames sent, never the physics or the truth.
In lock-step mode a step whose ``SENS_REAR`` a fault removed ends with a remote
``SENS_REAR`` frame (the step marker), and the plant takes the first ``ACT_CMD``
after its step's frames as the step's answer, valid or not: the ECU answers
each step exactly once, with or without fresh data.  Any frame on ``ACT_CMD``'s
11-bit ID is that answer (a remote, FD, short or out-of-range one too): a rejected
answer ends the step's wait, is counted, and the step runs on the last valid
command (zero after the timeout).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil_suspension.dbc import (Axle, Codec, CommandFrame, Contract, E2EReceiver, FrameError, HeightFrame, SensorFrame,
                                TruthFrame)
from hil_suspension.dbc.frames import StepEndFrame
from hil_suspension.dbc.guard import guard_for
from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import ConfigError
from hil_suspension.runtime import BusConfig, BusNode, MonotonicClock, PeriodicLoop, StopFlag, TimingRecorder
from hil_suspension.runtime.bus import add_bus_arguments
from hil_suspension.runtime.node import realtime_switch_interval, recent_p99_us
from hil_suspension.runtime.options import add_options, given_options, options_of
from hil_suspension.runtime.rt import RtConfig, add_rt_arguments

from .core import TRUTH, PlantCore
from .params import GRAVITY
from .config import MODES, PlantConfig, vehicle_params
from .faults import FaultSchedule, lockstep_marker
from .metrics import metrics_settle
from .road import make_road, wheel_delays
from .sensors import HeightSensors, SensorConfig

def add_arguments(p: argparse.ArgumentParser) -> None:
    """The plant node's flags: the bus, real time, and every :class:`PlantConfig` option."""
    add_bus_arguments(p)
    add_rt_arguments(p)
    add_options(p, PlantConfig)


def config_from_args(args: argparse.Namespace) -> PlantConfig:
    return PlantConfig(**given_options(args, PlantConfig, FLAGS), rt=RtConfig.from_args(args))


#: flag destination -> PlantConfig field
FLAGS = {name: name for name, f in options_of(PlantConfig).items() if f.metadata["flag"]}


class LockstepTimeout(HilError, TimeoutError):
    """In lock-step mode no command came back for a step within the time allowed."""


class PlantNode(BusNode):
    """The plant process: the vehicle, its sensors and the frames."""

    name = "plant"

    def __init__(self, config: PlantConfig, bus_config: BusConfig, bus: can.BusABC | None = None) -> None:
        self.config = config
        self.contract = Contract.load(config.dbc)
        super().__init__(bus_config, bus, self.contract.receive_ids("PLANT"), config.result, config.rt)
        self.codec = Codec(self.contract)
        #: the SecOC layer (None on a plain contract): signs what the plant sends, verifies the commands first
        self.guard = guard_for(self.contract, "PLANT", config.secoc_key)
        self._sign = self.guard.sign if self.guard is not None else (lambda msg: msg)
        dt = self.contract.cycle_time_s("SENS_FRONT")
        self.dt = dt
        # the sensor frames through the codec's hot path for them (the same frames as Codec.encode)
        sensor_encoders, encode = {a: self.codec.sensor_encoder(a) for a in Axle}, self.codec.encode

        def encode_frame(frame: Any) -> can.Message:
            return sensor_encoders[frame.axle](frame) if type(frame) is SensorFrame else encode(frame)

        self.faults = FaultSchedule(list(config.faults), dt, encode_frame, config.fault_seed, contract=self.contract,
                                    sensor_encoders=(sensor_encoders[Axle.FRONT], sensor_encoders[Axle.REAR]))
        self._rear_id = self.contract.frame_id("SENS_REAR")
        #: the 16 STEP_END markers by counter (secured contract), encoded once: most steps need none
        self._step_ends = ([self.codec.encode(StepEndFrame(c)) for c in range(16)] if self.guard is not None
                           and config.mode == "lockstep" else [])
        self._cmd_id = self.contract.frame_id("ACT_CMD")
        self._decode_command = self.codec.command_decoder()
        self._lockstep = config.mode == "lockstep"
        c = self.contract
        self._ids = frozenset(c.frame_id(name) for name in c.message_names)
        #: IDs whose DBC message is classical CAN: an FD frame on one of them is not the contract's
        self._classical_ids = frozenset(c.frame_id(name) for name in c.message_names if not c.message(name).is_fd)
        self.params = config.vehicle()
        self.road = make_road(config.road, speed=config.speed, seed=config.seed)
        n = int(round(config.duration / dt))
        if n < 1:  # hil run checks it against the contract before starting; a node started alone does here
            raise ConfigError(f"--duration: duration must be at least one control cycle, {dt:g} s (the DBC's "
                              f"SENS_FRONT cycle time), got {config.duration:g} s")
        zr = self.road.profiles(dt, n, wheel_delays(self.params.wheelbase, self.road.speed))
        bias = config.bias_mg * 1e-3 * GRAVITY
        sensors = SensorConfig(config.body_noise, config.wheel_noise, bias, bias, config.sensor_seed)
        self.core = PlantCore(self.params, zr, dt, config.actuator(self.contract), sensors)
        self.heights = HeightSensors(sensors)  # the ride-height sensor, with the datasheet's noise
        self.truth_every = max(1, round(self.contract.cycle_time_s("PLANT_TRUTH_F") / dt))
        at = {name: i for i, name in enumerate(TRUTH)}
        # TruthFrame field order: body_vel, wheel_vel, susp_defl, tire_defl, per axle
        self._truth_rows = [[at[f"{q}_{c}"] for q in ("body_vel", "wheel_vel", "susp_deflection", "tire_deflection")]
                            for c in ("front", "rear")]
        self._susp_rows = (at["susp_deflection_front"], at["susp_deflection_rear"])
        self.height_every = max(1, round(self.contract.cycle_time_s("SENS_HEIGHT") / dt))
        self._height = config.height  # whether the ride-height frame is sent (asked once a step)
        self._rx = E2EReceiver(sync_counter_init=1)
        self.send_time = np.zeros(n, dtype=np.int64)
        #: per step: whether a valid command arrived for it (read in that step's period); their
        #: number is the report's ``commands``
        self.command_fresh = np.zeros(n, dtype=bool)
        self.latency = TimingRecorder("plant_sensor_to_command", max(n, 1))
        self.lateness = TimingRecorder("plant_lateness", max(n, 1))
        self.compute = TimingRecorder("plant_compute", max(n, 1))
        # on socketcan: sensor send to the command's kernel receive time stamp, both CLOCK_REALTIME
        self.send_time_real = np.zeros(n, dtype=np.int64)
        self.kernel_latency = TimingRecorder("plant_sensor_to_command_kernel", max(n, 1))
        self._kernel_ts = bus_config.interface == "socketcan"
        self.command_timeouts = 0
        self.superseded = 0
        #: real-time steps advanced without being sent (missed periods; at the end only as many as remain)
        self.skipped_steps = 0
        self.rejected: dict[str, int] = {}
        self._u = np.zeros(2)
        self._since_command = 0
        self.loop: PeriodicLoop | None = None
        # the lock-step step under way (begin_step ... end_step): its times and its answer
        self._t0 = self._t_sent = 0
        self._answer: CommandFrame | None = None
        self._answer_stamp = 0.0
        #: lock-step: the process's CPU time (every thread) at the first step's start and the last
        #: step's end, ns (0: not reached): what the stepping cost this process, whatever the host's load
        self.process_cpu_ns = np.zeros(2, dtype=np.int64)

    # ------------------------------------------------------------------ frames
    def _send_step(self, bus: can.BusABC, k: int) -> None:
        core, sign, send, guard, faults = self.core, self._sign, bus.send, self.guard, self.faults
        frames = faults.step(k, core.sense())
        # a step with no fault to do sends its SENS_REAR as the codec encodes it (the DBC's length and
        # FD: signable): that ends the step, no marker needed (lockstep_marker would add none)
        if self._lockstep and not faults.plain:
            frames = (lockstep_marker(frames, self._rear_id) if guard is None
                      else lockstep_marker(frames, self._rear_id, self._step_ends[k & 0xF], guard.carries))
        # stamped before sending: a command answering this step (the ECU may run before this thread
        # resumes) is always later than its step's stamp, so commands match their steps by time
        self.send_time[k] = time.monotonic_ns()
        self.send_time_real[k] = time.time_ns()
        # most steps: neither the truth nor the ride height is due
        truth_due = k % self.truth_every == 0
        height_due = self._height and k % self.height_every == 0 and not faults.silent(k)
        if truth_due or height_due:
            enc, t = self.codec.encode, core.truth()
        if height_due:  # a reading of this step: before the frame that ends the step, so the ECU has it
            h0, h1 = self.heights.read((t[self._susp_rows[0]], t[self._susp_rows[1]])).tolist()  # in this cycle
            frames = [*frames[:-1], enc(HeightFrame((k // self.height_every) & 0xF, h0, h1)), *frames[-1:]]
        for msg in frames:
            send(sign(msg))  # signed last: after the faults the plant's software injects
        if truth_due:  # for the report only: after the step's readings
            for axle, rows in ((Axle.FRONT, self._truth_rows[0]), (Axle.REAR, self._truth_rows[1])):
                bus.send(sign(enc(TruthFrame(axle, *(float(t[i]) for i in rows)))))

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _forged(self, msg: can.Message) -> bool:
        """Whether ``msg`` fails SecOC (counted by reason): such a frame changes nothing at all."""
        reason = self.guard.verify(msg) if self.guard is not None else None
        if reason is not None:
            self._reject(reason)
        return reason is not None

    def _command(self, msg: can.Message, verified: bool = False) -> CommandFrame | None:
        """The valid command ``msg`` carries, or None (counted in :attr:`rejected` unless it is
        a valid frame that is not a command, the ECU's status). SecOC first, unless ``verified``."""
        if not verified and self._forged(msg):
            return None
        standard = not msg.is_extended_id and not msg.is_error_frame
        if standard and msg.is_fd and msg.arbitration_id in self._classical_ids:
            self._reject("fd_frame")
            return None
        if standard and msg.is_remote_frame and msg.arbitration_id in self._ids:
            self._reject("remote")
            return None
        fast = (self._decode_command(msg) if self._decode_command is not None and msg.arbitration_id == self._cmd_id
                else None)
        if fast is not None:  # ACT_CMD through the codec's hot path for it: what decode gives
            frame, crc_ok, in_range = fast
        else:
            try:
                decoded = self.codec.decode(msg)
            except FrameError as exc:
                self._reject(exc.reason or "malformed")
                return None
            frame, crc_ok, in_range = decoded.frame, decoded.crc_ok, decoded.in_range
            if not isinstance(frame, CommandFrame):
                return None  # ECU status: not used by the plant's physics
        # as the ECU: the E2E check first (a protected frame out of range still takes its counter)
        status = self._rx.check(frame.counter, crc_ok)
        if not status.usable:
            self._reject(status.name.lower())
            return None
        if not in_range:
            self._reject("out_of_range")
            return None
        return frame

    def _answered_step(self, k: int, counter: int, t_rx: int) -> int:
        """The step a command echoing ``counter`` answers: the latest step with that counter that
        was sent (skipped real-time periods send nothing) before the command was read at ``t_rx``
        (monotonic, the clock of ``send_time``)."""
        j = k - ((k - counter) & 0xF)
        while j >= 0 and (self.send_time[j] == 0 or self.send_time[j] > t_rx):
            j -= 16
        return j

    def _apply(self, cmd: CommandFrame | None, k: int, t_rx: int, rx_stamp: float = 0.0) -> None:
        if cmd is not None:
            self.command_fresh[k] = True
            self._since_command = 0
            self._u = (cmd.force_front, cmd.force_rear)  # a pair: PlantCore.advance needs no array of it
            # latency: the step whose counter the command echoes (the latest such step)
            # (in lock-step only an answer to this very step: after a fault the echo can be stale;
            # an echo of k's counter is k, sent before the command was read, so it needs no search)
            if self._lockstep:
                j = k if cmd.sensor_counter == k & 0xF else -1
            else:
                j = self._answered_step(k, cmd.sensor_counter, t_rx)
            if 0 <= j <= k:
                self.latency.record(t_rx - self.send_time[j])
                if self._kernel_ts and rx_stamp:
                    arrived = int(rx_stamp * 1e9)
                    if arrived >= self.send_time_real[j] > 0:  # an answer older than 16 steps aliases: left out
                        self.kernel_latency.record(arrived - self.send_time_real[j])
        else:
            self._since_command += 1
            if self._since_command >= self.config.command_timeout:
                if self._since_command == self.config.command_timeout:
                    self.command_timeouts += 1
                self._u = np.zeros(2)

    # ------------------------------------------------------------------ loops
    def _serve(self, bus: can.BusABC, stop: StopFlag) -> None:
        if self.config.mode == "lockstep":
            self._run_lockstep(bus, stop)
        else:
            with realtime_switch_interval():
                self._run_realtime(bus, stop)

    def _run_lockstep(self, bus: can.BusABC, stop: StopFlag) -> None:
        while not self.core.done and not stop.is_set():
            k = self.begin_step(bus)
            deadline = time.monotonic() + self.config.lockstep_timeout
            while True:
                msg = bus.recv(timeout=0.05)
                if msg is not None:
                    if self.take_frame(msg):
                        break
                elif stop.is_set():
                    return
                elif time.monotonic() > deadline:
                    raise LockstepTimeout(f"lockstep: no command for step {k} within "
                                          f"{self.config.lockstep_timeout:g} s; is the ECU running on the same bus?")
            self.end_step()

    # a lock-step step in three calls, so one thread can also step the plant with other nodes
    # (runtime.coop): begin_step, take_frame for each frame received until it says the step's
    # answer came, end_step
    @property
    def done(self) -> bool:
        """Whether every step of the run has been advanced."""
        return self.core.done

    def begin_step(self, bus: can.BusABC) -> int:
        """Send step ``k``'s frames (lock-step); return ``k``."""
        k = self.core.k
        self._t0 = time.monotonic_ns()
        if k == 0:
            self.process_cpu_ns[0] = time.process_time_ns()
        self._send_step(bus, k)
        self._t_sent = time.monotonic_ns()
        self._answer, self._answer_stamp = None, 0.0
        return k

    def take_frame(self, msg: can.Message) -> bool:
        """Take one frame received during the step; True when it is the step's answer (any frame on
        ``ACT_CMD``'s 11-bit ID that passes SecOC; its command kept when usable)."""
        if msg.arbitration_id == self._cmd_id and not msg.is_extended_id:
            if self._forged(msg):
                return False  # not the ECU's: never this step's answer
            self._answer = self._command(msg, verified=True)  # None when not usable
            self._answer_stamp = msg.timestamp
            return True
        self._command(msg)
        return False

    def end_step(self) -> None:
        """Apply the step's answer and advance the vehicle by one step."""
        t_rx = time.monotonic_ns()
        self._apply(self._answer, self.core.k, t_rx, self._answer_stamp)
        self.core.advance(self._u)
        self.compute.record(self._t_sent - self._t0 + time.monotonic_ns() - t_rx)  # the step's work, not the wait
        if self.core.done:
            self.process_cpu_ns[1] = time.process_time_ns()
        self.tick_status()

    def _run_realtime(self, bus: can.BusABC, stop: StopFlag) -> None:
        core = self.core
        self.loop = loop = PeriodicLoop(int(round(self.dt * 1e9)), MonotonicClock(), lateness_recorder=self.lateness)
        loop.start_in_phase(0)  # the ECU runs half a period later (ecu.node)
        while not core.done and not stop.is_set():
            tick = loop.wait()
            k = core.k
            self._send_step(bus, k)
            latest = None
            t_rx, stamp = 0, 0.0
            while (msg := bus.recv(timeout=0.0)) is not None:
                cmd = self._command(msg)
                if cmd is not None:
                    if latest is not None:
                        self.superseded += 1  # two commands in one period: the newer one is applied
                    latest, t_rx, stamp = cmd, time.monotonic_ns(), msg.timestamp
            self._apply(latest, k, t_rx, stamp)
            # the missed periods are steps too: the vehicle keeps moving
            for i in range(1 + tick.skipped):
                if core.done:
                    break
                self.skipped_steps += i > 0
                core.advance(self._u)
            loop.mark_done()
            self.compute.record(time.monotonic_ns() - tick.wake_ns)
            self.tick_status()

    # ------------------------------------------------------------------ results
    def status(self) -> dict[str, Any]:
        """The step reached, simulated time, the true states now, the lateness p99 of the latest
        steps (real-time mode) and the frames rejected (:meth:`BusNode.write_status`)."""
        k, n = self.core.k, self.core.n_steps
        t = self.core.truth()
        return {"step": k, "steps": n, "sim_time_s": k * self.dt, "duration_s": n * self.dt,
                "truth": dict(zip(TRUTH, map(float, t))),
                "lateness_p99_us": recent_p99_us(self.lateness), "rejected": sum(self.rejected.values()),
                "command_timeouts": self.command_timeouts}

    @property
    def metrics_settle_s(self) -> float:
        """The start left out of :meth:`report`'s metrics: the settle time asked for
        (:meth:`PlantConfig.settle_s`), or 0 when the steps run are not longer than it."""
        return metrics_settle(self.config.settle_s(), self.core.k, self.dt)

    def report(self) -> dict[str, Any]:
        """The run's figures; ``metrics`` is empty when no step ran (the metrics need a signal).
        They are over ``t >= metrics_settle_s``; ``settle_s`` is the settle time asked for."""
        return {
            "steps": self.core.k, "dt": self.dt, "mode": self.config.mode,
            "vehicle": self.config.variant, "road": self.road.label, "road_spec": self.config.road,
            "seed": self.config.seed, "commands": int(self.command_fresh.sum()), "command_timeouts": self.command_timeouts,
            "superseded": self.superseded,
            "rejected": dict(sorted(self.rejected.items())), "saturated": dict(self.codec.saturated),
            "secoc_resyncs": self.guard.resyncs if self.guard is not None else None,
            "force_range": self.core.actuator.range(),
            "faults": self.faults.describe(), "fault_seed": self.config.fault_seed,
            "metrics": self.core.metrics(self.metrics_settle_s) if self.core.k else {},
            "metrics_settle_s": self.metrics_settle_s, "settle_s": self.config.settle_s(),
            "timing": {r.name: r.summary() for r in (self.latency, self.kernel_latency, self.lateness, self.compute)
                       if r.count},
            "loop": ({"missed": self.loop.missed, "overruns": self.loop.overruns, "skipped_steps": self.skipped_steps}
                     if self.loop else None),
            "rt": self.rt_report,
        }

    def write_result(self, path: str | Path) -> None:
        k = self.core.k
        out = self.core.outputs()
        np.savez(path, report=json.dumps(self.report()), send_time_ns=self.send_time[:k],
                 truth=np.vstack([out[n] for n in ("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear")]),
                 **{f"out_{name}": v for name, v in out.items()}, force=self.core.forces[:, :k],
                 command_fresh=self.command_fresh[:k], process_cpu_ns=self.process_cpu_ns)
