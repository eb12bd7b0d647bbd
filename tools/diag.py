"""``hil diag``: talk UDS (ISO 14229-1 over ISO-TP) to the suspension ECU.

A running ECU on a bus (``-i/-c``, socketcan vcan0 by default), or, with ``--memory FILE``, an ECU
powered up in this process on a run's fault memory (``out/run/ecu.dtc.json``): the workshop view
of a finished run. The DIDs, DTCs and security parameters are the packaged ``diagnostics.toml``.

  hil diag dtcs [--mask 0x2F] [--snapshots]   DTCs with their status bits (and freeze frames)
  hil diag read NAME [NAME...]                data identifiers (by name or number: mode, 0xFD02)
  hil diag write NAME VALUE                   extended session, SecurityAccess, then write
  hil diag clear [CODE]                       ClearDiagnosticInformation (all, or one DTC)
  hil diag reset                              ECUReset (a new operation cycle)
  hil diag self-test                          RoutineControl: the ECU's self-test and its result

A negative response is one ``error:`` line with its code (exit status 2).
"""

from __future__ import annotations

import argparse
import json
import logging
from typing import Any

import udsoncan

from hil_suspension.dbc import Contract
from hil_suspension.ecu.diag.client import LOGGER, DiagClient, bus_connection, open_memory
from hil_suspension.ecu.diag.memory import status_names
from hil_suspension.ecu.diag.spec import DiagError, DiagSpec
from hil_suspension.runtime import BusConfig
from hil_suspension.runtime.bus import add_bus_arguments, open_bus


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("diag", help="UDS diagnostics of the ECU: DTCs, snapshots, DIDs, clear",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--memory", metavar="FILE", help="an ECU powered up on this fault memory file, in this process")
    p.add_argument("--dbc", metavar="FILE", help="the contract (default: the packaged secured DBC)")
    p.add_argument("--timeout", type=float, default=2.0, metavar="S", help="response time-out (default 2 s)")
    p.add_argument("--json", action="store_true", help="print JSON")
    dsub = p.add_subparsers(dest="diag_command", metavar="ACTION")
    dsub.required = True
    d = dsub.add_parser("dtcs", help="DTCs with status (reportDTCByStatusMask)")
    d.add_argument("--mask", type=lambda s: int(s, 0), default=0x2F, help="status mask (default 0x2F: any failure bit)")
    d.add_argument("--snapshots", action="store_true", help="each DTC's snapshot records too")
    r = dsub.add_parser("read", help="read data identifiers")
    r.add_argument("names", nargs="+", metavar="NAME")
    w = dsub.add_parser("write", help="write a data identifier (gains: 'c_sky=3000;c_grd=4000')")
    w.add_argument("name", metavar="NAME")
    w.add_argument("value", metavar="VALUE")
    c = dsub.add_parser("clear", help="clear all DTCs or one")
    c.add_argument("code", nargs="?", metavar="CODE")
    dsub.add_parser("reset", help="ECUReset (hard)")
    dsub.add_parser("self-test", help="run the self-test routine")
    p.set_defaults(func=main)


def _client(args: argparse.Namespace) -> tuple[DiagClient, Any]:
    contract = Contract.load(args.dbc)
    if args.memory:
        return open_memory(args.memory, contract), None
    spec = DiagSpec.load()
    bus = open_bus(BusConfig.from_args(args))
    return DiagClient(bus_connection(bus, spec, contract), spec, timeout=args.timeout), bus


def run_action(client: DiagClient, args: argparse.Namespace) -> Any:
    """The action's result as plain data."""
    cmd = args.diag_command
    if cmd == "dtcs":
        dtcs = client.read_dtcs(args.mask)
        out: dict[str, Any] = {code: {"status": status, "bits": status_names(status)} for code, status in dtcs.items()}
        if args.snapshots:
            for code in out:
                out[code]["snapshots"] = client.snapshots(code)
        return out
    if cmd == "read":
        return {name: client.read(name) for name in args.names}
    if cmd == "write":
        client.unlock()
        client.write(args.name, args.value)
        return {args.name: "written (takes effect at the next control cycle)"}
    if cmd == "clear":
        client.clear(args.code)
        return {"cleared": args.code or "all"}
    if cmd == "reset":
        client.reset()
        return {"reset": "hard"}
    return client.self_test()


def main(args: argparse.Namespace) -> int:
    # udsoncan logs each negative response and time-out; this command reports them in its error line
    logging.getLogger(LOGGER).setLevel(logging.CRITICAL)
    client, bus = _client(args)
    try:
        with client:
            result = run_action(client, args)
    except udsoncan.exceptions.NegativeResponseException as exc:
        code = exc.response.code
        raise DiagError(f"the ECU answered NRC 0x{code:02X} ({udsoncan.Response.Code.get_name(code)})") from None
    except udsoncan.exceptions.TimeoutException:
        raise DiagError(f"no answer from the ECU within {args.timeout:g} s") from None
    finally:
        if bus is not None:
            bus.shutdown()
    if args.json:
        print(json.dumps(result, indent=1, default=list))
        return 0
    for key, value in result.items():
        if isinstance(value, dict) and "status" in value:
            print(f"{key}  0x{value['status']:02X}  {', '.join(value['bits'])}")
            for record, dids in value.get("snapshots", {}).items():
                print(f"  snapshot {record}: " + ", ".join(f"{k}={v}" for k, v in dids.items()))
        else:
            print(f"{key}: {value}")
    return 0
