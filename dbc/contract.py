"""What a DBC says, checked: :class:`Contract` (IDs, DLCs, cycle times, senders and receivers, E2E
DataIDs, SecOC layouts), and where the packaged DBCs are. The typed codec on top of it is
:mod:`.codec`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import cantools

from .bindings import REQUIRED_SIGNALS as _REQUIRED_SIGNALS
from .bindings import limits as _limits
from .e2e import COUNTER_MODULO
from .errors import DbcError
from .frames import EcuMode
from .trailer import SecOcLayout, secoc_layout
from .values import one_line as _one_line

__all__ = ["Contract", "PACKAGED_DBC", "PLAIN_DBC", "packaged_dbc", "read_dbc"]

PACKAGED_DBC = "suspension.dbc"

#: the same contract without SecOC (classical CAN, E2E only): what ``--no-secoc`` runs
PLAIN_DBC = "suspension-plain.dbc"
"""File name of the packaged contract inside the ``dbc`` package."""

_P02 = "P02"
_STD_MASK = 0x7FF

# The binding of the typed frames to the DBC: message name -> signals the codec reads and writes.
# Everything else about them (ID, DLC, bits, scaling, range, E2E) comes from the DBC.
_PROTECTED = ("SENS_FRONT", "SENS_REAR", "SENS_HEIGHT", "ACT_CMD", "ECU_STATUS")
_REQUIRED_ATTRIBUTES = ("GenMsgCycleTime", "GenMsgSendType", "E2EProfile", "E2EDataIDList", "HilTestFrame")



#: problems of a DBC named one by one in its error line; the rest are counted
_PROBLEMS_SHOWN = 6


def _listed(problems: list[str], shown: int = _PROBLEMS_SHOWN) -> str:
    """``'a'``, or ``'3 problems: a; b; c'``, or the first ``shown`` and ``'and N more'``."""
    if len(problems) == 1:
        return problems[0]
    more = len(problems) - shown
    text = "; ".join(problems[:shown]) + (f"; and {more} more" if more > 0 else "")
    return f"{len(problems)} problems: {text}"


def packaged_dbc(name: str = PACKAGED_DBC) -> Path:
    """The path of a DBC shipped with the package (:data:`PACKAGED_DBC`, :data:`PLAIN_DBC`)."""
    return Path(str(resources.files(__package__).joinpath(name)))


def read_dbc(path: Path, source: str | None = None) -> cantools.database.can.Database:
    """Any DBC file through cantools (strict), or one :class:`DbcError` line saying what is wrong."""
    source = source or str(path)
    if not path.is_file():
        raise DbcError(f"cannot read DBC {source}: no such file")
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises many types for bad syntax or layout
        raise DbcError(f"malformed DBC {source}: {_one_line(exc)}") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise DbcError(f"malformed DBC {source}: not a CAN database")
    return db


@functools.lru_cache(maxsize=16)
def _contract_of(cls: type[Contract], path: str, size: int, mtime_ns: int, source: str) -> Contract:
    """:meth:`Contract._load_path`'s cache (a file's version is in the key, so an edited DBC is read again)."""
    return cls(read_dbc(Path(path), source), source)


class Contract:
    """What ``suspension.dbc`` says: IDs, DLCs, cycle times, receivers, E2E DataIDs.

    Use :meth:`load`. Every lookup by message name raises :class:`DbcError`
    naming the valid choices when the name is unknown. A loaded contract is shared by everything
    in the process that loads the same file: it is read-only.

    Parameters
    ----------
    database
        A strictly loaded cantools database.
    source
        Where it came from (for error messages).
    """

    def __init__(self, database: cantools.database.can.Database, source: str) -> None:
        self.database = database
        self.source = source
        self._messages = {m.name: m for m in database.messages}
        self._attrs: dict[str, dict[str, Any]] = {
            name: {a: self._attribute(m, a) for a in _REQUIRED_ATTRIBUTES if a in self._definitions}
            for name, m in self._messages.items()
        }
        self._validate()
        self._data_ids: dict[str, tuple[int, ...] | None] = {
            name: self._parse_data_ids(name) for name in self._messages
        }
        self._check_distinct_data_ids()
        self._check_ranges()
        self._secoc: dict[str, SecOcLayout | None] = {
            name: secoc_layout(self.source, m, lambda a, m=m: self._attribute(m, a) if a in self._definitions else None)
            for name, m in self._messages.items()}
        ids = [v.data_id for v in self._secoc.values() if v is not None]
        if len(ids) != len(set(ids)):
            raise DbcError(f"DBC {self.source}: two secured messages share a SecOCDataID")

    def _check_ranges(self) -> None:
        """Every signal's ``[min|max]`` is a range (min <= max; 0|0 is cantools' "unset")."""
        for name, msg in self._messages.items():
            for s in msg.signals:
                if s.minimum is not None and s.maximum is not None and s.minimum > s.maximum:
                    raise DbcError(f"{self.source}: signal {s.name} of {name} has the empty range "
                                   f"[{s.minimum:g}|{s.maximum:g}] (minimum above maximum)")

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | Path | None = None) -> Contract:
        """Load the packaged DBC (``path=None``) or the DBC at ``path``, strictly.

        Raises
        ------
        DbcError
            One line naming the file and what is wrong with it.
        """
        if path is None:
            ref = resources.files(__package__).joinpath(PACKAGED_DBC)
            with resources.as_file(ref) as p:
                return cls._load_path(Path(p), f"packaged {PACKAGED_DBC}")
        return cls._load_path(Path(path), str(path))

    @classmethod
    def load_plain(cls) -> Contract:
        """The packaged contract without SecOC (:data:`PLAIN_DBC`)."""
        return cls._load_path(packaged_dbc(PLAIN_DBC), f"packaged {PLAIN_DBC}")

    @classmethod
    def _load_path(cls, path: Path, source: str) -> Contract:
        """The contract of the file at ``path``: parsed and checked once per process and file version
        (its resolved path, size and modification time), then shared, read-only, by every holder; a
        run builds several codecs and guards from one DBC, and parsing it is most of their start-up."""
        try:
            st = path.stat()
        except OSError:
            return cls(read_dbc(path, source), source)  # read_dbc says what is wrong, in one line
        return _contract_of(cls, str(path.resolve()), st.st_size, st.st_mtime_ns, source)

    # --------------------------------------------------------------- validation
    @property
    def _definitions(self) -> Mapping[str, Any]:
        dbc = self.database.dbc
        return {} if dbc is None else dbc.attribute_definitions

    def _attribute(self, msg: Any, name: str) -> Any:
        definition = self._definitions[name]
        attrs = msg.dbc.attributes if msg.dbc is not None else {}
        value = attrs[name].value if name in attrs else definition.default_value
        if definition.type_name == "ENUM" and isinstance(value, int):
            try:
                value = definition.choices[value]
            except IndexError:
                raise DbcError(
                    f"DBC {self.source}: {msg.name} attribute {name} = {value} is not an index of {definition.choices}"
                ) from None
        return value

    def _validate(self) -> None:
        """Every requirement of the codec checked, and all that fail named in one line."""
        problems = self._problems()
        if problems:
            raise DbcError(f"DBC {self.source}: {_listed(problems)}")

    def _problems(self) -> list[str]:
        """What this DBC lacks or has wrong for the codec, each in a few words, in file order
        of the requirements: attribute definitions, messages, signals, cycle times, E2E."""
        problems = [f'lacks attribute definition BA_DEF_ BO_ "{a}"' for a in _REQUIRED_ATTRIBUTES
                    if a not in self._definitions]
        attrs_ok = not problems  # without a definition the attributes below cannot be read
        for name, signals in _REQUIRED_SIGNALS.items():
            msg = self._messages.get(name)
            if msg is None:
                problems.append(f"lacks message {name}")
                continue
            if msg.is_extended_frame:
                problems.append(f"{name} must use an 11-bit ID, got 0x{msg.frame_id:08X}")
            have = {s.name for s in msg.signals}
            missing = [s for s in signals if s not in have]
            if missing:
                problems.append(f"message {name} lacks signal(s) {', '.join(missing)}")
            cycle = self._attrs[name]["GenMsgCycleTime"] if attrs_ok else 1
            if not isinstance(cycle, int) or cycle <= 0:
                problems.append(f"{name} needs GenMsgCycleTime > 0 ms, got {cycle!r}")
        if not attrs_ok:
            return problems
        for name in self._messages:
            profile = self._attrs[name]["E2EProfile"]
            if profile not in ("", _P02):
                problems.append(f"{name} E2EProfile must be '' or '{_P02}', got {profile!r}")
        for name in _PROTECTED:
            if name not in self._messages:
                continue
            if self._attrs[name]["E2EProfile"] != _P02:
                problems.append(f'{name} must have E2EProfile "{_P02}"')
            have = {s.name: s for s in self._messages[name].signals}
            for sig, start, length in ((f"{name}_CRC", 0, 8), (f"{name}_CNT", 8, 4)):
                s = have.get(sig)
                if s is not None and (s.start, s.length, s.byte_order, s.is_signed) != (
                        start, length, "little_endian", False):
                    problems.append(f"E2E Profile 2 needs {sig} at {start}|{length}@1+, "
                                    f"got {s.start}|{s.length} {s.byte_order} signed={s.is_signed}")
        status = self._messages.get("ECU_STATUS")
        mode = {s.name: s for s in status.signals}.get("ECU_MODE") if status is not None else None
        if mode is not None:
            choices = {int(k): str(v) for k, v in (mode.choices or {}).items()}
            expected = {m.value: m.name for m in EcuMode}
            if choices != expected:
                problems.append(f"VAL_ table of ECU_MODE must be {expected}, got {choices}")
        return problems

    def _parse_data_ids(self, name: str) -> tuple[int, ...] | None:
        if self._attrs[name]["E2EProfile"] != _P02:
            return None
        text = self._attrs[name]["E2EDataIDList"]
        try:
            ids = tuple(int(x.strip(), 0) for x in str(text).split(","))
        except ValueError:
            ids = ()
        if len(ids) != COUNTER_MODULO or not all(0 <= x <= 0xFF for x in ids):
            raise DbcError(f"DBC {self.source}: {name} E2EDataIDList must be 16 comma-separated bytes; got {text!r}")
        return ids

    def _check_distinct_data_ids(self) -> None:
        seen: dict[tuple[int, ...], str] = {}
        for name, ids in self._data_ids.items():
            if ids is None:
                continue
            if ids in seen:
                raise DbcError(f"DBC {self.source}: {name} and {seen[ids]} share the same E2EDataIDList")
            seen[ids] = name

    # ------------------------------------------------------------------ lookups
    def message(self, name: str) -> Any:
        """The cantools :class:`~cantools.database.can.Message` called ``name``."""
        try:
            return self._messages[name]
        except KeyError:
            raise DbcError(f"unknown message {name!r}; choose from {sorted(self._messages)}") from None

    @property
    def message_names(self) -> tuple[str, ...]:
        """All message names, in DBC order."""
        return tuple(self._messages)

    @property
    def nodes(self) -> tuple[str, ...]:
        """All node names (``BU_``)."""
        return tuple(n.name for n in self.database.nodes)

    def frame_id(self, name: str) -> int:
        """11-bit CAN ID of message ``name``."""
        return int(self.message(name).frame_id)

    def dlc(self, name: str) -> int:
        """Data length of message ``name``, bytes."""
        return int(self.message(name).length)

    def cycle_time_s(self, name: str) -> float:
        """Nominal period of message ``name`` from ``GenMsgCycleTime``, s."""
        self.message(name)
        return self._attrs[name]["GenMsgCycleTime"] / 1000.0

    def send_type(self, name: str) -> str:
        """``GenMsgSendType``: ``'Cyclic'`` or ``'OnEvent'``."""
        self.message(name)
        return str(self._attrs[name]["GenMsgSendType"])

    def sender(self, name: str) -> str:
        """The node that sends message ``name``."""
        senders = self.message(name).senders
        return senders[0] if senders else ""

    def receivers(self, name: str) -> frozenset[str]:
        """The nodes that receive message ``name``."""
        return frozenset(self.message(name).receivers)

    def is_protected(self, name: str) -> bool:
        """True when message ``name`` carries E2E Profile 2 (``E2EProfile "P02"``)."""
        self.message(name)
        return self._data_ids[name] is not None

    def data_id_list(self, name: str) -> tuple[int, ...] | None:
        """The 16 Profile 2 DataIDs of message ``name`` (index = counter), None when unprotected."""
        self.message(name)
        return self._data_ids[name]

    def is_test_frame(self, name: str) -> bool:
        """True for bench-only truth frames (``HilTestFrame "Yes"``); the ECU never reads them."""
        self.message(name)
        return self._attrs[name]["HilTestFrame"] == "Yes"

    def _signal(self, signal: str) -> Any:
        for msg in self._messages.values():
            for s in msg.signals:
                if s.name == signal:
                    return s
        names = sorted(s.name for m in self._messages.values() for s in m.signals)
        raise DbcError(f"unknown signal {signal!r}; choose from {names}")

    def secoc(self, name: str) -> SecOcLayout | None:
        """The SecOC layout of message ``name`` (``SecOCDataID``, ``SecOCFreshnessBits``,
        ``SecOCMacBits``), or ``None`` when it is not secured."""
        return self._secoc[name]

    @property
    def secured(self) -> bool:
        """Whether any message of the contract is SecOC-authenticated (a key is needed)."""
        return any(v is not None for v in self._secoc.values())

    def is_fd(self, name: str) -> bool:
        """Whether message ``name`` is a CAN FD frame (``VFrameFormat`` ``StandardCAN_FD``)."""
        return bool(self.message(name).is_fd)

    def bitrates(self) -> tuple[int | None, int | None]:
        """The network's nominal and CAN FD data-phase bit rates (``Baudrate``, ``BaudRateCANFD``),
        ``None`` where the DBC gives none."""
        attrs = self.database.dbc.attributes if self.database.dbc is not None else {}
        def rate(name: str) -> int | None:
            a = attrs.get(name)
            return int(a.value) if a is not None else None
        return rate("Baudrate"), rate("BaudRateCANFD")

    def signal_range(self, signal: str) -> tuple[float, float]:
        """DBC ``[min|max]`` of ``signal`` in physical units."""
        lo, hi = _limits(self._signal(signal))
        return lo, hi

    def signal_resolution(self, signal: str) -> float:
        """The physical value of one bit of ``signal`` (its DBC scale factor)."""
        return abs(float(self._signal(signal).scale))

    def receive_ids(self, node: str) -> list[dict[str, Any]]:
        """python-can filters for the IDs ``node`` receives (``can.BusABC(can_filters=...)``)."""
        if node not in self.nodes:
            raise DbcError(f"unknown node {node!r}; choose from {sorted(self.nodes)}")
        ids = sorted(m.frame_id for m in self._messages.values() if node in m.receivers)
        return [{"can_id": i, "can_mask": _STD_MASK, "extended": False} for i in ids]
