"""Configuration dataclasses, and the flags, scenario keys and files generated from them.

A node's configuration is a dataclass whose fields are declared with :func:`option`: the
default lives there and nowhere else, the class's ``__post_init__`` checks each value once, and
the same field metadata builds the command-line flags (:func:`add_options`), converts a
scenario file's values (:func:`convert`) and writes/reads the one file a node process is given
(:func:`to_dict` / :func:`from_dict`). So a flag, a TOML key and a Python argument cannot
disagree: they all end in the same constructor.

Kinds of field (``kind=``): ``float``, ``int``, ``str``, ``bool`` (a switch), ``path``,
``pairs`` (repeatable ``NAME=VALUE`` -> ``dict[str, float]``, a TOML table), ``list`` (repeatable
text -> ``tuple[str, ...]``, a TOML array) and ``cpus`` (``0,2-3`` -> ``frozenset[int]``). A
``float``/``int``/``str`` field whose default is ``None`` is optional.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from hil_suspension.dbc.values import ConfigError, parse_pairs

__all__ = ["option", "options_of", "add_options", "given_options", "convert", "to_dict", "from_dict"]

KINDS = ("float", "int", "str", "bool", "path", "pairs", "list", "config")


def option(default: Any = dataclasses.MISSING, *, flag: str | None, help: str, kind: str = "float",
           unit: str = "", choices: Iterable[str] | None = None, metavar: str | None = None,
           factory: Callable[[], Any] | None = None) -> Any:
    """A dataclass field with what its flag and key need (``flag=None``: no flag of its own).

    ``kind='config'`` takes the nested configuration class as ``factory``."""
    if kind not in KINDS:
        raise ValueError(f"unknown option kind {kind!r}")
    meta = {"flag": flag, "help": help, "kind": kind, "unit": unit,
            "choices": tuple(choices) if choices is not None else None, "metavar": metavar,
            "cls": factory if kind == "config" else None}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def options_of(cls: type) -> dict[str, dataclasses.Field]:
    """The fields of ``cls`` declared with :func:`option`, by name."""
    return {f.name: f for f in dataclasses.fields(cls) if "kind" in f.metadata}


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None


def _shown(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (dict, tuple, frozenset, list)) and not value:
        return "none"
    return str(value)


def _number_text(kind: str, text: str, name: str) -> float | int:
    try:
        return int(text) if kind == "int" else float(text)
    except (TypeError, ValueError):
        what = "a whole number" if kind == "int" else "a number"
        raise ConfigError(f"{name} must be {what}, got {text!r}") from None


def _pairs(items: Iterable[str] | Mapping[str, Any], name: str) -> dict[str, float]:
    if isinstance(items, Mapping):
        raw = dict(items)
    else:
        raw = {}
        for item in items:  # a later NAME=VALUE of the same name wins, as on a command line
            raw.update(parse_pairs([item], name))
    out: dict[str, float] = {}
    for key, value in raw.items():
        if isinstance(value, bool):
            raise ConfigError(f"{name} {key} must be a number, got {value!r}")
        out[key] = float(value) if isinstance(value, (int, float)) else _number_text("float", value, f"{name} {key}")
    return out


def convert(f: dataclasses.Field, value: Any, where: str | None = None) -> Any:
    """``value`` (flag text, a TOML value or a Python object) as field ``f`` holds it; the range
    checks are the dataclass's own (``__post_init__``)."""
    kind, name = f.metadata["kind"], where or f.name
    if value is None:
        return None
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if kind == "pairs":
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, (Mapping, list, tuple)):
            raise ConfigError(f"{name} must be a table of NAME = number, got {value!r}")
        return _pairs(value, name)
    if kind == "list":
        items = [value] if isinstance(value, (str, Mapping)) else value
        if not isinstance(items, (list, tuple)):
            raise ConfigError(f"{name} must be a list, got {value!r}")
        return tuple(items)  # each item is checked by the dataclass
    if kind == "config":
        return value
    if kind == "path":
        if not isinstance(value, (str, Path)):
            raise ConfigError(f"{name} must be a path, got {value!r}")
        return str(value)
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        choices = f.metadata["choices"]
        if choices is not None and value not in choices:
            raise ConfigError(f"{name} must be one of {list(choices)}, got {value!r}")
        return value
    if isinstance(value, bool):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if isinstance(value, str):
        return _number_text(kind, value, name)
    if kind == "int":
        if isinstance(value, float) and (not math.isfinite(value) or value != int(value)):
            raise ConfigError(f"{name} must be a whole number, got {value!r}")
        if not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a whole number, got {value!r}")
        return int(value)
    if not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    return float(value)


def _flag_number(kind: str) -> Any:
    """A flag's number, read as argparse reads one (its error is the parser's one line)."""
    def read(text: str) -> float | int:
        try:
            return int(text) if kind == "int" else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {kind} value: {text!r}") from None
    return read


def add_options(parser: argparse.ArgumentParser | Any, cls: type, *, names: Iterable[str] | None = None,
                flags: Mapping[str, str] | None = None, dests: Mapping[str, str] | None = None,
                base: Any = None, typed_numbers: bool = False) -> dict[str, str]:
    """Add a flag for each option of ``cls`` (or of ``names``), returning ``{dest: field}``.

    The flags return only what is given (``argparse.SUPPRESS``), so :func:`given_options` can
    layer them over a scenario; the default shown is the dataclass's (or ``base``'s).
    ``flags``/``dests`` rename a field's flag and destination (``--ecu-body-noise``).
    ``typed_numbers``: a number flag's text is read by the parser itself (``invalid float value``)."""
    opts = options_of(cls)
    out: dict[str, str] = {}
    for name in names if names is not None else opts:
        f = opts[name]
        flag = (flags or {}).get(name, f.metadata["flag"])
        if flag is None:
            continue
        dest = (dests or {}).get(name, name)
        kind, meta = f.metadata["kind"], f.metadata
        default = getattr(base, name) if base is not None else _default(f)
        unit = f", {meta['unit']}" if meta["unit"] else ""
        help_text = meta["help"] + unit
        if kind != "bool" and "(default" not in help_text:
            help_text += f" (default {_shown(default)})"
        elif kind == "bool" and default is True and "(default" not in help_text:
            help_text += " (default on)"
        kw: dict[str, Any] = {"dest": dest, "default": argparse.SUPPRESS, "help": help_text}
        if kind == "bool":  # on by default: --flag / --no-flag; off by default: --flag alone
            kw["action"] = argparse.BooleanOptionalAction if default is True else "store_true"
        elif kind in ("pairs", "list"):
            kw.update(action="append", metavar=meta["metavar"] or "NAME=VALUE")
        else:
            kw["metavar"] = meta["metavar"]
            if meta["choices"] is not None:
                kw["choices"] = meta["choices"]
            elif typed_numbers and kind in ("float", "int"):
                kw["type"] = _flag_number(kind)
        flag_names = flag.split("/") if "/" in flag else [flag]
        parser.add_argument(*flag_names, **kw)
        out[dest] = name
    return out


def given_options(ns: argparse.Namespace | Mapping[str, Any], cls: type,
                  dests: Mapping[str, str]) -> dict[str, Any]:
    """The fields of ``cls`` given on a command line (``dests`` from :func:`add_options`), converted."""
    values = vars(ns) if isinstance(ns, argparse.Namespace) else dict(ns)
    opts = options_of(cls)
    out: dict[str, Any] = {}
    for dest, name in dests.items():
        if dest in values:
            f = opts[name]
            flag = f.metadata["flag"] or dest
            out[name] = convert(f, values[dest], where=flag.split("/")[-1])
    return out


def to_dict(config: Any) -> dict[str, Any]:
    """A configuration dataclass as JSON-able data (nested configurations included)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if hasattr(value, "to_mapping"):
            value = value.to_mapping()
        elif dataclasses.is_dataclass(value):
            value = to_dict(value)
        elif isinstance(value, frozenset):
            value = sorted(value)
        elif isinstance(value, tuple):
            value = [v.to_mapping() if hasattr(v, "to_mapping") else v for v in value]
        elif isinstance(value, Path):
            value = str(value)
        out[f.name] = value
    return out


def from_dict(cls: type, data: Mapping[str, Any]) -> Any:
    """The inverse of :func:`to_dict` (checked as any construction is); a nested configuration
    is read by its class's ``from_mapping`` if it has one, else by this function."""
    if hasattr(cls, "from_mapping") and not options_of(cls):
        return cls.from_mapping(data)
    opts = options_of(cls)
    types = {f.name: f.type for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in types:
            raise ConfigError(f"{cls.__name__} has no field {key!r}")
        f = opts.get(key)
        if f is not None and f.metadata["kind"] == "config":
            kwargs[key] = from_dict(f.metadata["cls"], value)
        elif f is not None:
            kwargs[key] = convert(f, value)
        else:
            kwargs[key] = value
    return cls(**kwargs)
