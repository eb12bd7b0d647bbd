"""The tester side: udsoncan's own client, configured from ``diagnostics.toml``, over ISO-TP on a CAN bus.

:class:`DiagClient` wraps :class:`udsoncan.client.Client` with the ECU's DIDs, DTCs and security
algorithm, and gives plain Python values back (``read_dtcs()`` -> ``{'C1001-00': 0x2F}``).
Two connections:

* :func:`bus_connection` -- can-isotp's threaded stack on any python-can bus (``socketcan``,
  ``virtual``, a real adapter): ``hil diag`` against a running ECU;
* :class:`LockstepConnection` -- the same ISO-TP protocol (:class:`ClockedTransport`), stepped in
  the caller's thread together with an in-process :class:`EcuDiagnostics` over a python-can bus
  pair: each wait for a frame runs the ECU's diagnostics one cycle (1 ms of its time) at a time.
  Deterministic, no thread, no sleep: what the tests and ``hil diag --memory`` use.
"""

from __future__ import annotations

import logging
import uuid
from pathlib import Path
from typing import Any

import can
import isotp
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import BaseConnection, PythonIsoTpConnection

from hil_suspension.dbc import Codec, Contract
from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law

from .ecu import EcuDiagnostics
from .server import EXTENDED, compute_key
from .spec import DiagError, DiagSpec, DidSpec, dtc_name
from .transport import ClockedTransport, isotp_params

__all__ = ["DiagClient", "LockstepConnection", "bus_connection", "did_codecs", "open_memory"]

#: udsoncan's client logs every negative response: to this logger, silent unless logging is configured
LOGGER = "hil_suspension.ecu.diag.client"
logging.getLogger(LOGGER).addHandler(logging.NullHandler())


class _Ascii(udsoncan.DidCodec):
    """A variable-length ASCII DID (the rest of the response)."""

    def encode(self, *value: Any) -> bytes:
        return str(value[0]).encode("ascii")

    def decode(self, data: bytes) -> Any:
        return bytes(data).decode("ascii", errors="replace")

    def __len__(self) -> int:
        raise udsoncan.DidCodec.ReadAllRemainingData


def did_codecs(spec: DiagSpec) -> dict[int, udsoncan.DidCodec]:
    """udsoncan codecs of every DID of ``spec``."""
    return {i: _Ascii() if d.format == "ascii" else udsoncan.DidCodec(d.format) for i, d in spec.dids.items()}


def bus_connection(bus: can.BusABC, spec: DiagSpec, contract: Contract) -> PythonIsoTpConnection:
    """A udsoncan connection over can-isotp's threaded stack on ``bus`` (physical requests)."""
    phys, _func, resp = spec.ids(contract)
    address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=phys, rxid=resp)
    return PythonIsoTpConnection(isotp.CanStack(bus, address=address, params=isotp_params(spec.transport)))


class LockstepConnection(BaseConnection):
    """udsoncan connection to an in-process ECU's diagnostics, stepped in this thread.

    The tester's ISO-TP link and the ECU's run on one injected clock; each step advances it by
    ``step_ns`` (the ECU's cycle), moves the frames over the two python-can buses (a pair on one
    ``virtual`` channel) and runs one cycle of the ECU's diagnostics. ``wait_frame`` steps until a
    response is complete or ``max_steps`` passed (then ``None``: udsoncan's time-out).
    """

    def __init__(self, diag: EcuDiagnostics, tester_bus: can.BusABC, ecu_bus: can.BusABC,
                 step_ns: int = 1_000_000, max_steps: int = 20_000, functional: bool = False) -> None:
        super().__init__("lockstep")
        self.diag, self.tester_bus, self.ecu_bus = diag, tester_bus, ecu_bus
        self.step_ns, self.max_steps = step_ns, max_steps
        self.now_ns = diag._now
        txid = diag.func_id if functional else diag.phys_id
        self.link = ClockedTransport(lambda: self.now_ns, diag.resp_id, txid, isotp_params(diag.spec.transport))
        self._open = False
        self._owned: tuple[can.BusABC, ...] = ()

    @classmethod
    def on_virtual_bus(cls, diag: EcuDiagnostics, **options: Any) -> LockstepConnection:
        """A connection over a python-can ``virtual`` bus pair of its own (shut down at :meth:`close`)."""
        channel = f"hil-diag-{uuid.uuid4().hex}"
        tester, ecu = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
        conn = cls(diag, tester, ecu, **options)
        conn._owned = (tester, ecu)
        return conn

    def step(self) -> None:
        """One ECU cycle: tester frames onto the bus, the ECU takes its frames and answers, the tester takes them."""
        self.now_ns += self.step_ns
        self.link.process(do_rx=False)
        for frame in self.link.take_outbox():
            self.tester_bus.send(frame)
        while (msg := self.ecu_bus.recv(0.0)) is not None:
            if self.diag.wants(msg):
                self.diag.on_frame(msg)
        for frame in self.diag.cycle(self.now_ns):
            self.ecu_bus.send(frame)
        while (msg := self.tester_bus.recv(0.0)) is not None:
            if msg.arbitration_id == self.diag.resp_id:
                self.link.feed(msg)
        self.link.process()

    def open(self) -> LockstepConnection:
        self._open = True
        return self

    def close(self) -> None:
        self._open = False
        for bus in self._owned:
            bus.shutdown()
        self._owned = ()

    def is_open(self) -> bool:
        return self._open

    def empty_rxqueue(self) -> None:
        while self.link.available():
            self.link.recv()

    def specific_send(self, payload: bytes, timeout: float | None = None) -> None:
        self.link.send(payload)

    def specific_wait_frame(self, timeout: float | None = None) -> bytes | None:
        for _ in range(self.max_steps):
            if self.link.available():
                break
            self.step()
        data = self.link.recv()
        return None if data is None else bytes(data)


class DiagClient:
    """udsoncan's client for this ECU: DTCs, snapshots, DIDs, clear, security, reset, self-test.

    Parameters
    ----------
    connection
        A udsoncan connection (:func:`bus_connection`, :class:`LockstepConnection`).
    spec
        The diagnostics contract (the packaged one by default).
    timeout
        udsoncan's request time-out, seconds.
    """

    def __init__(self, connection: BaseConnection, spec: DiagSpec | None = None, timeout: float = 2.0) -> None:
        self.spec = spec = spec or DiagSpec.load()
        config = dict(udsoncan.configs.default_client_config)
        config.update(data_identifiers=did_codecs(spec), dtc_snapshot_did_size=2, request_timeout=timeout,
                      p2_timeout=timeout, use_server_timing=False, standard_version=2013,
                      security_algo=self._key, security_algo_params=str(spec.security["secret"]))
        self.client = Client(connection, config=config)
        self.client.logger = logging.getLogger(LOGGER)

    def _key(self, level: int, seed: bytes, params: Any) -> bytes:
        return compute_key(str(params), bytes(seed), int(self.spec.security["key_bytes"]))

    def __enter__(self) -> DiagClient:
        self.client.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.client.close()

    def read_dtcs(self, mask: int = 0xFF) -> dict[str, int]:
        """``{code: status byte}`` of the DTCs whose status has a bit of ``mask``."""
        resp = self.client.get_dtc_by_status_mask(mask)
        return {dtc_name(d.id): d.status.get_byte_as_int() for d in resp.service_data.dtcs}

    def supported_dtcs(self) -> dict[str, int]:
        """``{code: status byte}`` of every DTC of the ECU."""
        resp = self.client.get_supported_dtc()
        return {dtc_name(d.id): d.status.get_byte_as_int() for d in resp.service_data.dtcs}

    def dtc_status(self, code: str) -> udsoncan.Dtc.Status:
        """The status of the DTC ``code`` as udsoncan decodes it (``.pending``, ``.confirmed``,
        ``.test_failed_this_operation_cycle``, ...; ``.get_byte_as_int()`` for the byte), read
        with reportSupportedDTC (a DTC whose status is 0 is not in any status-mask report)."""
        number = self.spec.dtc_of(code).number
        resp = self.client.get_supported_dtc()
        for d in resp.service_data.dtcs:
            if d.id == number:
                return d.status
        raise DiagError(f"the ECU did not report DTC {code} among its supported DTCs")

    def count_dtcs(self, mask: int = 0xFF) -> int:
        return int(self.client.get_number_of_dtc_by_status_mask(mask).service_data.dtc_count)

    def snapshots(self, code: str) -> dict[int, dict[str, Any]]:
        """The DTC's snapshot records: record number -> DID name -> value."""
        dtc = self.spec.dtc_of(code)
        resp = self.client.get_dtc_snapshot_by_dtc_number(dtc.number, record_number=0xFF)
        out: dict[int, dict[str, Any]] = {}
        for d in resp.service_data.dtcs:
            for snap in d.snapshots:
                data = snap.data[0] if isinstance(snap.data, tuple) and len(snap.data) == 1 else snap.data
                out.setdefault(snap.record_number, {})[self.spec.dids[snap.did].name] = data
        return out

    def _did(self, name: str) -> DidSpec:
        return self.spec.did_named(name)

    def read(self, name: str) -> Any:
        """The value of the DID ``name`` (or number)."""
        did = self._did(name)
        value = self.client.read_data_by_identifier(did.id).service_data.values[did.id]
        return value[0] if isinstance(value, tuple) and len(value) == 1 else value

    def write(self, name: str, value: Any) -> None:
        """Write the DID ``name`` (in the extended session, unlocked: :meth:`unlock`)."""
        did = self._did(name)
        if not did.write:
            raise DiagError(f"DID {did.name} (0x{did.id:04X}) is not writable")
        self.client.write_data_by_identifier(did.id, value)

    def unlock(self) -> None:
        """The extended session, then SecurityAccess (seed, key)."""
        self.client.change_session(EXTENDED)
        self.client.unlock_security_access(int(self.spec.security["level"]))

    def clear(self, code: str | None = None) -> None:
        """ClearDiagnosticInformation of one DTC, or of all."""
        self.client.clear_dtc(0xFFFFFF if code is None else self.spec.dtc_of(code).number)

    def reset(self, hard: bool = True) -> None:
        """ECUReset: the operation cycle ends and a new one starts."""
        self.client.ecu_reset(1 if hard else 3)

    def self_test(self) -> dict[str, Any]:
        """Run the self-test routine and wait for its result (``passed``, ``flags``, ``cycles``)."""
        rid = self.spec.self_test
        self.client.change_session(EXTENDED)
        self.client.start_routine(rid)
        while True:
            try:
                resp = self.client.get_routine_result(rid)
                break
            except udsoncan.exceptions.NegativeResponseException as exc:
                if exc.response.code != udsoncan.Response.Code.BusyRepeatRequest:
                    raise
        record = resp.service_data.routine_status_record
        return {"passed": record[0] == 0, "flags": int.from_bytes(record[1:3], "big"),
                "cycles": int.from_bytes(record[3:5], "big")}


def open_memory(path: str | Path, contract: Contract | None = None, spec: DiagSpec | None = None,
                power_up: bool = True) -> DiagClient:
    """A client to an ECU powered up on the fault memory file ``path`` (a run's ``ecu.dtc.json``),
    in this process: the workshop view of a finished run. Powering up starts an operation cycle
    (testFailedThisOperationCycle cleared, as on a car); the ECU gets no sensor data, so it runs
    no cycle (its tests stay not completed in this cycle) unless the caller steps it.

    ``power_up=False``: the memory exactly as the run's ECU left it at its shutdown (the status
    bytes of the run's own operation cycle, testFailedThisOperationCycle included), and the file
    is not written unless the tester clears or resets; what a test of the run asserts on."""
    if not Path(path).is_file():
        raise DiagError(f"no fault memory file {path}")
    contract = contract or Contract.load()
    law = make_law("passive")
    core = EcuCore(Codec(contract), law, Estimator(dt=contract.cycle_time_s("SENS_FRONT")))
    diag = EcuDiagnostics(contract, core, law, path, spec, run_tests=False, power_up=power_up)
    return DiagClient(LockstepConnection.on_virtual_bus(diag), diag.spec)
