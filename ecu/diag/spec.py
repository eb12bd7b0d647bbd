"""The diagnostics contract: ``dbc/diagnostics.toml`` read into typed, checked objects.

The file beside the DBC says which data identifiers the ECU has (what each reports, its
encoding, whether a tester may write it), which DTC each supervision fault flag sets, the
maturation and aging thresholds, the security access parameters and the ISO-TP and session
timing. The CAN IDs are the DBC's (:meth:`DiagSpec.ids`). A wrong file is one
:class:`DiagError` line naming the key.
"""

from __future__ import annotations

import re
import struct
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from hil_suspension.dbc import Contract, FaultFlag
from hil_suspension.dbc.errors import HilError

__all__ = ["DiagError", "DidSpec", "DtcSpec", "DiagSpec", "SOURCES", "PACKAGED_DIAG", "dtc_number", "dtc_name"]

PACKAGED_DIAG = "diagnostics.toml"

#: what a data identifier can report (the ECU's view, :mod:`hil_suspension.ecu.diag.data`)
SOURCES = ("software_version", "calibration_version", "mode", "fault_flags", "estimated_velocities",
           "estimated_deflections", "estimated_biases", "law_name", "gains", "ecu_cycle", "operation_cycle")

_LETTERS = "PCBU"
_CODE = re.compile(r"^([PCBU])([0-3][0-9A-F]{3})-([0-9A-F]{2})$")


class DiagError(HilError):
    """The diagnostics file or a diagnostic request from the command line is wrong."""


def dtc_number(code: str) -> int:
    """The 24-bit DTC of an SAE J2012 code with failure type (``'C1001-00'`` -> ``0x500100``)."""
    m = _CODE.match(code.strip().upper())
    if m is None:
        raise DiagError(f"DTC code {code!r} is not of the form C1001-00 (letter P/C/B/U, 4 hex digits, "
                        f"the first 0-3, '-', the failure type byte)")
    return (_LETTERS.index(m.group(1)) << 22) | (int(m.group(2), 16) << 8) | int(m.group(3), 16)


def dtc_name(number: int) -> str:
    """The SAE J2012 code of a 24-bit DTC (``0x500100`` -> ``'C1001-00'``)."""
    return f"{_LETTERS[(number >> 22) & 3]}{(number >> 8) & 0x3FFF:04X}-{number & 0xFF:02X}"


@dataclass(frozen=True, slots=True)
class DidSpec:
    """One data identifier: its number, name, what it reports, its encoding, writable or not."""

    id: int
    name: str
    source: str
    format: str  # "ascii" or a struct format
    write: bool = False

    def encode(self, value: Any) -> bytes:
        if self.format == "ascii":
            return str(value).encode("ascii")
        values = value if isinstance(value, (tuple, list)) else (value,)
        return struct.pack(self.format, *values)

    def decode(self, data: bytes) -> Any:
        if self.format == "ascii":
            return data.decode("ascii", errors="replace")
        values = struct.unpack(self.format, data)
        return values[0] if len(values) == 1 else tuple(values)

    @property
    def size(self) -> int | None:
        """Bytes of the value, None for variable-length ASCII."""
        return None if self.format == "ascii" else struct.calcsize(self.format)


@dataclass(frozen=True, slots=True)
class DtcSpec:
    """One DTC: its 24-bit number and the supervision fault flag whose raising is its test failing."""

    number: int
    flag: FaultFlag

    @property
    def code(self) -> str:
        return dtc_name(self.number)


@dataclass(frozen=True, slots=True)
class DiagSpec:
    """Everything :file:`diagnostics.toml` says, checked."""

    source: str
    calibration_version: str
    transport: dict[str, int | str]
    timing: dict[str, int]
    security: dict[str, Any]
    confirm_cycles: int
    aging_cycles: int
    self_test: int
    self_test_cycles: int
    snapshot_record: int
    latest_record: int
    snapshot_dids: tuple[int, ...]
    dids: dict[int, DidSpec]
    dtcs: tuple[DtcSpec, ...]

    @classmethod
    def load(cls, path: str | Path | None = None) -> DiagSpec:
        """The packaged :file:`diagnostics.toml` (``None``) or the file at ``path``."""
        if path is None:
            ref = resources.files("hil_suspension.dbc").joinpath(PACKAGED_DIAG)
            text, source = ref.read_text(encoding="utf-8"), f"packaged {PACKAGED_DIAG}"
        else:
            try:
                text, source = Path(path).read_text(encoding="utf-8"), str(path)
            except OSError as exc:
                raise DiagError(f"cannot read diagnostics file {path}: {exc.strerror}") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise DiagError(f"malformed diagnostics file {source}: {exc}") from None
        try:
            return cls._parse(data, source)
        except (KeyError, TypeError, ValueError, struct.error) as exc:
            raise DiagError(f"diagnostics file {source}: {type(exc).__name__}: {exc}") from None

    @classmethod
    def _parse(cls, d: dict[str, Any], source: str) -> DiagSpec:
        dids: dict[int, DidSpec] = {}
        for t in d["did"]:
            did = DidSpec(int(t["id"]), str(t["name"]), str(t["source"]), str(t["format"]), bool(t.get("write", False)))
            if did.source not in SOURCES:
                raise DiagError(f"diagnostics file {source}: DID 0x{did.id:04X} source {did.source!r} is not one "
                                f"of {', '.join(SOURCES)}")
            if did.format != "ascii":
                struct.calcsize(did.format)
            if not 0 <= did.id <= 0xFFFF or did.id in dids:
                raise DiagError(f"diagnostics file {source}: DID 0x{did.id:04X} out of range or repeated")
            dids[did.id] = did
        dtcs = []
        for t in d["dtc"]:
            name = str(t["flag"])
            if name not in FaultFlag.__members__ or name == "NONE":
                raise DiagError(f"diagnostics file {source}: DTC {t['code']} flag {name!r} is not a fault flag "
                                f"({', '.join(f.name for f in FaultFlag if f)})")
            dtcs.append(DtcSpec(dtc_number(str(t["code"])), FaultFlag[name]))
        if len({x.number for x in dtcs}) != len(dtcs) or len({x.flag for x in dtcs}) != len(dtcs):
            raise DiagError(f"diagnostics file {source}: a DTC number or a fault flag is listed twice")
        snap = d["snapshot"]
        missing = [f"0x{i:04X}" for i in snap["dids"] if int(i) not in dids or dids[int(i)].size is None]
        if missing:
            raise DiagError(f"diagnostics file {source}: snapshot DIDs {', '.join(missing)} are not fixed-size DIDs")
        mat = d["maturation"]
        spec = cls(source, str(d["calibration_version"]), dict(d["transport"]),
                   {k: int(v) for k, v in d["timing"].items()}, dict(d["security"]), int(mat["confirm_cycles"]),
                   int(mat["aging_cycles"]), int(d["routine"]["self_test"]),
                   int(d["routine"]["self_test_cycles"]), int(snap["record"]),
                   int(snap["latest_record"]), tuple(int(i) for i in snap["dids"]), dids, tuple(dtcs))
        if spec.confirm_cycles < 1 or spec.aging_cycles < 1:
            raise DiagError(f"diagnostics file {source}: confirm_cycles and aging_cycles must be >= 1")
        return spec

    def ids(self, contract: Contract) -> tuple[int, int, int]:
        """The (physical request, functional request, response) CAN IDs, from the DBC."""
        t = self.transport
        return (contract.frame_id(str(t["request_physical"])), contract.frame_id(str(t["request_functional"])),
                contract.frame_id(str(t["response"])))

    def did_named(self, name: str) -> DidSpec:
        """The DID called ``name`` (or given as a number, ``0xFD05``)."""
        for did in self.dids.values():
            if did.name == name:
                return did
        try:
            return self.dids[int(name, 0)]
        except (ValueError, KeyError):
            raise DiagError(f"unknown DID {name!r}; choose from {', '.join(sorted(x.name for x in self.dids.values()))}") from None

    def dtc_of(self, code: str) -> DtcSpec:
        number = dtc_number(code)
        for dtc in self.dtcs:
            if dtc.number == number:
                return dtc
        raise DiagError(f"unknown DTC {code}; choose from {', '.join(x.code for x in self.dtcs)}")
