"""Message codecs compiled from cantools' own signal objects: the ECU's 1 kHz path without cantools' generic codec.

cantools decodes a frame by two ``bitstruct`` passes, a dict merge and a conversion method call per
signal; that is most of the time of a decode on the ECU's hot path. :func:`compile_message` turns one
cantools :class:`~cantools.database.can.Message` into two small Python functions specialised for its
layout, read from the signal objects themselves (byte order, start bit, length, sign, scale, offset):

* a byte-aligned little-endian field of 8, 16, 32 or 64 bits is one field of a precompiled
  :class:`struct.Struct`; a field inside one byte is that byte shifted and masked; any other field is
  shifted and masked out of the payload read as one integer (little- or big-endian, as the signal);
* scaling is cantools' own formula (``raw * scale + offset``; encoding ``round((value - offset) /
  scale)``, ties to even, as :class:`cantools.database.conversion.LinearConversion` does, and
  ``LinearIntegerConversion``'s exact quotient where the scale divides), with the same
  ``scale``/``offset`` objects, so the results are the same floats and ints.

What the compiled functions do not cover returns :data:`UNSUPPORTED` reasons at compile time
(multiplexed messages, IEEE float signals, containers), and the caller
keeps cantools for that message. At run time the encoder gives up (returns ``None``) on a value that
is not a plain ``int``/``float`` or a raw value that does not fit its bits, so the caller lets cantools
encode that frame and raise what it raises. :func:`self_test` compares both directions with cantools
on a few frames (cheap enough for every start-up); the tests do it on tens of thousands.

The generated source is kept in :attr:`CompiledMessage.source` for inspection.
"""

from __future__ import annotations

import dataclasses
import logging
import random
import struct
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cantools.database.conversion import BaseConversion, IdentityConversion, LinearConversion, LinearIntegerConversion

__all__ = ["CompiledMessage", "Fragment", "compile_checked", "compile_message", "frozen_constructor", "self_test",
           "splice", "unsupported_reason"]

_log = logging.getLogger(__name__)
#: (DBC source, message) pairs whose fallback to cantools has been logged (once per process)
_FALLBACK_LOGGED: set[tuple[str, str]] = set()

#: struct codes of byte-aligned little-endian fields, by length in bits: (unsigned, signed)
_STRUCT_CODES = {8: ("B", "b"), 16: ("H", "h"), 32: ("I", "i"), 64: ("Q", "q")}
#: value types the compiled encoder takes as they are (anything else: cantools decides)
_PLAIN = frozenset({int, float})


def _plain_conversion(signal: Any) -> BaseConversion:
    """The numeric conversion cantools applies with ``decode_choices=False`` and to numbers when
    encoding: the signal's own one without its value table (what ``NamedSignalConversion`` wraps)."""
    conv = signal.conversion
    return BaseConversion.factory(scale=conv.scale, offset=conv.offset, choices=None, is_float=conv.is_float)


def unsupported_reason(message: Any) -> str | None:
    """Why ``message`` cannot be compiled (cantools keeps it), or ``None`` when it can."""
    if getattr(message, "is_container", False):
        return "a container message"
    if message.is_multiplexed():
        return "multiplexed"
    for s in message.signals:
        if s.conversion.is_float:
            return f"signal {s.name} is an IEEE float"
        if not isinstance(_plain_conversion(s), (IdentityConversion, LinearConversion, LinearIntegerConversion)):
            return f"signal {s.name} has a conversion of kind {type(s.conversion).__name__}"
        if s.byte_order not in ("little_endian", "big_endian"):
            return f"signal {s.name} has byte order {s.byte_order!r}"
    return None


@dataclass(frozen=True)
class Fragment:
    """The body of a generated function, for a caller to splice into its own (:func:`splice`): one
    call less on a hot path. ``lines`` (indented 4 spaces) read the names ``inputs`` and give up with
    ``return None`` where the function would; ``results`` are the expressions it would return; ``ns``
    holds the constants the lines read (names that start with ``_``). The lines also bind the names
    ``f<i>``, ``r<i>``, ``p<i>``, ``d<i>``, ``q<i>``, ``m<i>``, ``n`` and ``m``: a caller keeps to others."""

    inputs: tuple[str, ...]
    lines: tuple[str, ...]
    results: tuple[str, ...]
    ns: dict[str, Any]

    def __deepcopy__(self, memo: dict) -> Fragment:  # read-only, shared (as the functions it made)
        return self


def splice(name: str, args: str, lines: Sequence[str], ns: dict[str, Any], where: str) -> Callable[..., Any]:
    """``def name(args): lines`` compiled in ``ns`` (our own generated source: names and the DBC's numbers,
    constants in the namespace), named ``where`` in tracebacks."""
    src = "\n".join([f"def {name}({args}):", *lines])
    exec(compile(src, f"<{where}>", "exec"), ns)  # noqa: S102
    return ns[name]


@dataclass(frozen=True)
class CompiledMessage:
    """The compiled codec of one message.

    Attributes
    ----------
    name, length
        The message and its payload length, bytes.
    decode
        ``decode(data) -> (values, in_range)``: the ``wanted`` signals by name, physical (as
        cantools' ``decode_simple(data, decode_choices=False, scaling=True)`` gives them), and
        whether every ``checked`` signal lies in its ``[lo, hi]``; ``data`` must have ``length`` bytes.
    encode_args, args
        ``encode_args(*values) -> bytes | None``: ``encode`` of the signals ``args`` given in that order
        (the message's, without ``compile_message``'s ``zeros``), the others 0.
    encode_numbers
        ``encode_args`` for a caller that has checked that every value is a plain ``int`` or ``float``
        (no type test; ``None`` still when a raw value does not fit).
    unpack_fragment, pack_fragment
        :class:`Fragment` of ``unpack`` (input ``data``; results the values, then ``in_range``) and of
        ``encode_numbers`` (inputs its arguments in the order of ``args``; one result, the payload as
        an int, its bytes little-endian).
    unpack
        ``unpack(data) -> (value, ..., in_range)``: what ``decode`` gives, the ``wanted`` signals'
        values in their order as a tuple, ``in_range`` last (a receiver's hot path: no dict).
    encode
        ``encode(values) -> bytes | None``: all signals of the message, physical, to the payload
        (as cantools' ``encode(values, scaling=True, padding=False, strict=False)``), or ``None`` where
        cantools must decide (a value that is not a plain int or float, or a raw value that does not fit).
    source
        The generated Python source of both functions.
    """

    name: str
    length: int
    decode: Callable[[bytes], tuple[dict[str, Any], bool]]
    encode: Callable[[dict[str, Any]], bytes | None]
    source: str
    unpack: Callable[[bytes], tuple[Any, ...]] | None = None
    encode_args: Callable[..., bytes | None] | None = None
    args: tuple[str, ...] = ()
    encode_numbers: Callable[..., bytes | None] | None = None
    unpack_fragment: Fragment | None = None
    pack_fragment: Fragment | None = None

    def __deepcopy__(self, memo: dict) -> CompiledMessage:  # read-only, shared by every codec of a contract
        return self


def _raw_bounds(signal: Any) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def _be_shift(signal: Any, length: int) -> int:
    """Shift of a big-endian (Motorola) signal in the payload read as one big-endian integer:
    its MSB is network bit ``8 (start // 8) + 7 - start % 8`` (cantools' ``start_bit``)."""
    msb = 8 * (signal.start // 8) + 7 - signal.start % 8
    return 8 * length - msb - signal.length


def _decoder_lines(signals: Sequence[Any], length: int, ns: dict[str, Any],
                   checked: dict[str, tuple[float, float]]) -> list[str]:
    """Body of ``decode(data)``: struct fields first, then byte and integer extractions, then scaling."""
    aligned: list[tuple[int, int, Any]] = []  # (byte offset, index, signal) of struct fields
    end = 0
    for i, s in sorted(enumerate(signals), key=lambda t: t[1].start if t[1].byte_order == "little_endian" else -1):
        if (s.byte_order == "little_endian" and s.start % 8 == 0 and s.length in _STRUCT_CODES
                and s.start // 8 >= end and s.start // 8 + s.length // 8 <= length):
            aligned.append((s.start // 8, i, s))
            end = s.start // 8 + s.length // 8
    lines: list[str] = []
    raw: dict[int, str] = {}
    if aligned:
        fmt, pos = "<", 0
        for offset, _, s in aligned:
            fmt += "x" * (offset - pos) + _STRUCT_CODES[s.length][int(s.is_signed)]
            pos = offset + s.length // 8
        ns["_st"] = struct.Struct(fmt)
        names = [f"f{i}" for _, i, _ in aligned]
        lines.append(f"    {', '.join(names)}{',' if len(names) == 1 else ''} = _st.unpack_from(data)")
        raw.update({i: f"f{i}" for _, i, _ in aligned})
    whole = {s.byte_order for i, s in enumerate(signals)
             if i not in raw and not (s.byte_order == "little_endian" and s.start % 8 + s.length <= 8)}
    if "little_endian" in whole:
        lines.append("    n = int.from_bytes(data, 'little')")
    if "big_endian" in whole:
        lines.append("    m = int.from_bytes(data, 'big')")
    for i, s in enumerate(signals):
        if i in raw:
            continue
        mask = (1 << s.length) - 1
        if s.byte_order == "little_endian" and s.start % 8 + s.length <= 8:
            expr = f"data[{s.start // 8}]"
            expr = f"({expr} >> {s.start % 8})" if s.start % 8 else expr
        elif s.byte_order == "little_endian":
            expr = f"(n >> {s.start})"
        else:
            expr = f"(m >> {_be_shift(s, length)})"
        expr = f"{expr} & {mask}"
        if s.is_signed:  # two's complement: subtract 2^L when the sign bit is set
            lines.append(f"    r{i} = {expr}")
            expr = f"r{i} - ((r{i} & {1 << (s.length - 1)}) << 1)"
        lines.append(f"    f{i} = {expr}")
        raw[i] = f"f{i}"
    values, tests = [], []
    for i, s in enumerate(signals):
        conv = _plain_conversion(s)
        if isinstance(conv, IdentityConversion):
            phys = raw[i]
        else:
            ns[f"_k{i}"], ns[f"_o{i}"] = conv.scale, conv.offset
            phys = f"{raw[i]} * _k{i} + _o{i}"
        lines.append(f"    p{i} = {phys}")
        values.append(f"{s.name!r}: p{i}")
        if s.name in checked:
            ns[f"_lo{i}"], ns[f"_hi{i}"] = checked[s.name]
            tests.append(f"_lo{i} <= p{i} <= _hi{i}")
    lines.append(f"    return {{{', '.join(values)}}}, {' and '.join(tests) or 'True'}")
    return lines, (*(f"p{i}" for i in range(len(signals))), " and ".join(tests) or "True")


def _encoder_lines(signals: Sequence[Any], length: int, ns: dict[str, Any], zeros: frozenset[int] = frozenset(),
                   read: bool = True, typed: bool = False) -> tuple[list[str], str]:
    """Body of ``encode(v)``: read (``read``; else the values are the arguments ``a<i>``), type-check
    (unless ``typed``: the caller did), scale and round, range-check, then OR the fields in; the signals
    ``zeros`` (indices) are 0, raw 0, and left out. The lines without the last ``return``, and the
    payload as an int (an expression): the function returns its ``length`` bytes, little-endian."""
    ns["_plain"] = _PLAIN
    used = [i for i in range(len(signals)) if i not in zeros]
    lines = [f"    a{i} = v[{signals[i].name!r}]" for i in used] if read else []
    if used and not typed:
        lines.append(f"    if {' or '.join(f'type(a{i}) not in _plain' for i in used)}:")
        lines.append("        return None")
    fits, little, big = [], [], []
    for i, s in enumerate(signals):
        if i in zeros:
            continue
        conv = _plain_conversion(s)
        if isinstance(conv, IdentityConversion):
            lines.append(f"    r{i} = round(a{i})")
        elif isinstance(conv, LinearIntegerConversion):  # its numeric_scaled_to_raw: exact where it divides
            ns[f"_k{i}"], ns[f"_o{i}"] = conv.scale, conv.offset
            lines.append(f"    d{i} = a{i} - _o{i}")
            lines.append(f"    q{i}, m{i} = divmod(d{i}, _k{i})")
            lines.append(f"    r{i} = round(q{i} if m{i} == 0 else d{i} / _k{i})")
        else:  # LinearConversion.numeric_scaled_to_raw, not is_float
            ns[f"_k{i}"], ns[f"_o{i}"] = conv.scale, conv.offset
            lines.append(f"    r{i} = round((a{i} - _o{i}) / _k{i})")
        lo, hi = _raw_bounds(s)
        fits.append(f"{lo} <= r{i} <= {hi}")
        field = f"(r{i} & {(1 << s.length) - 1})" if s.is_signed else f"r{i}"
        if s.byte_order == "little_endian":
            little.append(f"({field} << {s.start})" if s.start else field)
        else:
            shift = _be_shift(s, length)
            big.append(f"({field} << {shift})" if shift else field)
    if fits:
        lines.append(f"    if not ({' and '.join(fits)}):")
        lines.append("        return None")
    out = " | ".join(little) or "0"
    if big:
        out = f"{out} | int.from_bytes(({' | '.join(big)}).to_bytes({length}, 'big'), 'little')"
    return lines, out


def _returning_bytes(body: tuple[list[str], str], length: int) -> list[str]:
    lines, out = body
    return [*lines, f"    return ({out}).to_bytes({length}, 'little')"]


def _raw_zero(signal: Any) -> bool:
    """Whether the physical value 0 of ``signal`` encodes as raw 0 (its field then adds nothing)."""
    conv = _plain_conversion(signal)
    return isinstance(conv, IdentityConversion) or conv.offset == 0


def compile_message(message: Any, wanted: Sequence[str] | None = None,
                    checked: dict[str, tuple[float, float]] | None = None,
                    zeros: Sequence[str] = ()) -> CompiledMessage:
    """Compile ``message`` (a cantools message that :func:`unsupported_reason` accepts).

    Parameters
    ----------
    message
        The cantools message.
    wanted
        The signals :attr:`CompiledMessage.decode` returns (default all, in DBC order).
    checked
        Per signal name its physical ``(lo, hi)``; ``decode`` says whether all of them lie inside.
    zeros
        Signals that :attr:`CompiledMessage.encode_args` leaves at 0 (raw 0: a CRC computed after, a
        trailer filled in later); it takes the others, in the message's order.

    Raises
    ------
    ValueError
        The message is not supported (see :func:`unsupported_reason`), or a wanted or checked
        signal is not in it.
    """
    reason = unsupported_reason(message)
    if reason is not None:
        raise ValueError(f"cannot compile {message.name}: {reason}")
    by_name = {s.name: s for s in message.signals}
    checked = dict(checked or {})
    names = list(wanted) if wanted is not None else list(by_name)
    unknown = [n for n in [*names, *checked] if n not in by_name]
    if unknown:
        raise ValueError(f"cannot compile {message.name}: no signal(s) {', '.join(unknown)}")
    for n in checked:
        if n not in names:
            names.append(n)
    length = int(message.length)
    dec_ns: dict[str, Any] = {}
    enc_ns: dict[str, Any] = {}
    body, results = _decoder_lines([by_name[n] for n in names], length, dec_ns, checked)
    dec_src = "\n".join(["def decode(data):", *body])
    unpack_src = "\n".join(["def unpack(data):", *body[:-1], f"    return {', '.join(results)}"])
    signals = list(message.signals)
    enc_src = "\n".join(["def encode(v):", *_returning_bytes(_encoder_lines(signals, length, enc_ns), length)])
    fixed = frozenset(i for i, sig in enumerate(signals) if sig.name in set(zeros))
    if {signals[i].name for i in fixed} != set(zeros) or not all(_raw_zero(signals[i]) for i in fixed):
        raise ValueError(f"cannot compile {message.name}: zeros {list(zeros)} must be signals whose 0 is raw 0")
    inputs = tuple(f"a{i}" for i in range(len(signals)) if i not in fixed)
    args = ", ".join(inputs)
    packed = _encoder_lines(signals, length, enc_ns, fixed, read=False, typed=True)
    enc_src = "\n\n".join([enc_src, *("\n".join([f"def {fn}({args}):", *_returning_bytes(
        _encoder_lines(signals, length, enc_ns, fixed, read=False, typed=typed), length)])
                                      for fn, typed in (("encode_args", False), ("encode_numbers", True)))])
    for src, ns in ((dec_src, dec_ns), (unpack_src, dec_ns), (enc_src, enc_ns)):
        # our own generated source, from the DBC's numbers only; constants live in the namespace
        exec(compile(src, f"<compiled codec of {message.name}>", "exec"), ns)  # noqa: S102
    return CompiledMessage(message.name, length, dec_ns["decode"], enc_ns["encode"],
                           f"{dec_src}\n\n{unpack_src}\n\n{enc_src}\n", dec_ns["unpack"], enc_ns["encode_args"],
                           tuple(s.name for i, s in enumerate(signals) if i not in fixed), enc_ns["encode_numbers"],
                           Fragment(("data",), tuple(body[:-1]), results, dec_ns),
                           Fragment(inputs, tuple(packed[0]), (packed[1],), enc_ns))


def frozen_constructor(cls: type) -> Callable[..., Any]:
    """A constructor of the frozen, slotted dataclass ``cls`` taking its fields in order: the same object
    as ``cls(*values)`` makes, its slots set through their descriptors instead of the generated
    ``__init__``'s ``object.__setattr__`` per field (a third of the time, on the 1 kHz path); ``cls``
    itself when it has a ``__post_init__``, a field outside ``__init__`` or a default factory."""
    fields = dataclasses.fields(cls)
    if (hasattr(cls, "__post_init__") or "__slots__" not in cls.__dict__ or any(not f.init for f in fields)
            or any(f.name not in cls.__slots__ for f in fields)):
        return cls
    ns: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    ns.update({f"_s{i}": cls.__dict__[f.name].__set__ for i, f in enumerate(fields)})
    args = ", ".join(f"a{i}" for i in range(len(fields)))
    src = "\n".join([f"def make({args}):", "    o = _new(_cls)", *(f"    _s{i}(o, a{i})" for i in range(len(fields))),
                     "    return o"])
    exec(compile(src, f"<constructor of {cls.__name__}>", "exec"), ns)  # noqa: S102 - our own source, field names only
    return ns["make"]


def _sample_values(message: Any, rng: random.Random) -> dict[str, int | float]:
    """Physical values of every signal from random raw values in range (a tie of the rounding now and then)."""
    values: dict[str, int | float] = {}
    for s in message.signals:
        lo, hi = _raw_bounds(s)
        raw = rng.randint(lo, hi)
        conv = _plain_conversion(s)
        if isinstance(conv, IdentityConversion):
            values[s.name] = raw
        else:
            frac = rng.choice((0.0, 0.5, -0.5, rng.uniform(-0.5, 0.5)))
            values[s.name] = min(max(raw + frac, lo), hi) * conv.scale + conv.offset
    return values


def self_test(message: Any, compiled: CompiledMessage, frames: int = 4, seed: int = 0) -> str | None:
    """Compare ``compiled`` with cantools on ``frames`` random payloads and value sets (the all-zero
    and all-ones payloads included); ``None`` when they agree, else what differs."""
    rng = random.Random(seed)
    n = compiled.length
    payloads = [bytes(n), b"\xff" * n, *(rng.randbytes(n) for _ in range(max(frames - 2, 0)))]
    for data in payloads:
        ours, in_range = compiled.decode(data)
        if compiled.unpack is not None and compiled.unpack(data) != (*ours.values(), in_range):
            return f"unpack of {data.hex()}: {compiled.unpack(data)}, decode {ours} {in_range}"
        theirs = message.decode_simple(data, decode_choices=False, scaling=True)
        for name, value in ours.items():
            if type(value) is not type(theirs[name]) or value != theirs[name]:
                return f"decode of {data.hex()}: {name} = {value!r}, cantools {theirs[name]!r}"
    for _ in range(frames):
        values = _sample_values(message, rng)
        try:
            expected = bytes(message.encode(values, scaling=True, padding=False, strict=False))
        except Exception:  # noqa: BLE001 - cantools refuses it: ours must hand it back to cantools
            if compiled.encode(values) is not None:
                return f"encode of {values}: cantools refuses it, the compiled codec does not"
            continue
        got = compiled.encode(values)
        if got is not None and got != expected:
            return f"encode of {values}: {got.hex()}, cantools {expected.hex()}"
        if compiled.encode_args is not None:
            zeroed = {name: (values[name] if name in compiled.args else 0) for name in values}
            args = [zeroed[n] for n in compiled.args]
            if compiled.encode_args(*args) != compiled.encode(zeroed):
                return f"encode_args of {zeroed} differs from encode"
            if compiled.encode_numbers is not None and compiled.encode_numbers(*args) != compiled.encode(zeroed):
                return f"encode_numbers of {zeroed} differs from encode"
    return None


#: compile_checked's results per cantools message object (weak: a contract's messages go with it)
_COMPILED: weakref.WeakKeyDictionary[Any, dict[tuple, CompiledMessage | None]] = weakref.WeakKeyDictionary()


def compile_checked(message: Any, source: str, wanted: Sequence[str] | None = None,
                    checked: dict[str, tuple[float, float]] | None = None,
                    zeros: Sequence[str] = ()) -> CompiledMessage | None:
    """:func:`compile_message`, then :func:`self_test`; ``None`` where the message is not supported or
    the self-test finds a difference: the caller keeps cantools for it, and that is logged once per
    process and message (a warning naming the DBC ``source``, the message and why).

    Once per message object and arguments in a process: a contract is loaded once per file version
    (:meth:`~hil_suspension.dbc.contract.Contract.load`) and every :class:`~hil_suspension.dbc.Codec`
    on it shares the compiled codecs (read-only), instead of compiling and self-testing again."""
    key_args = (tuple(wanted) if wanted is not None else None,
                tuple(sorted(checked.items())) if checked else (), tuple(zeros))
    per_message = _COMPILED.setdefault(message, {})
    if key_args in per_message:
        return per_message[key_args]
    reason = unsupported_reason(message)
    compiled = None
    if reason is None:
        compiled = compile_message(message, wanted, checked, zeros)
        reason = self_test(message, compiled)
    if reason is None:
        per_message[key_args] = compiled
        return compiled
    per_message[key_args] = None
    key = (source, message.name)
    if key not in _FALLBACK_LOGGED:
        _FALLBACK_LOGGED.add(key)
        _log.warning("DBC %s: %s encoded and decoded by cantools, not compiled: %s", source, message.name, reason)
    return None
