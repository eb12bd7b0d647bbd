"""Period statistics, alive-counter gaps and bus load of a recorded CAN log: ``hil jitter``'s library.

Any log :func:`logio.read_log` reads is analysed per message ID: intervals against the DBC's
cycle times (:func:`interval_stats`), the gaps of each alive counter (:func:`counter_gaps`,
:func:`counter_report`) and the bus load with worst-case and exact stuffing, CAN FD data phases
at the data bit rate (:mod:`runtime.canbits`; :func:`bus_load`). :func:`analyze` returns a
JSON-ready dict; :mod:`hil_suspension.canlog.jitter_report` reads a log and gives
``hil jitter``'s text and PNG.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import can
import numpy as np

from hil_suspension.dbc.guard import check_frame, receiver_for
from hil_suspension.dbc.errors import HilError
from hil_suspension.runtime.canbits import (DEFAULT_DATA_BITRATE, FrameBits, exact_bits, fd_exact_bits,
                                            fd_worst_case_bits, worst_case_bits)

from hil_suspension.canlog.logio import load_database, read_log

#: an interval longer than this many cycles makes the frame late
LATE_FACTOR = 1.5


class JitterError(HilError, ValueError):
    """The log cannot be read or holds nothing to analyse."""


# -- pure analysis ------------------------------------------------------------------------------


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q))


def interval_stats(t_s: np.ndarray, cycle_s: float | None = None) -> dict[str, Any]:
    """Period statistics of one message from its timestamps (s, in log order).

    Returns intervals in ms (``p50_ms``, ``p99_ms``, ``p99_9_ms``, ``max_ms``, ``min_ms``,
    ``mean_ms``), the cycle-to-cycle jitter ``|Δinterval|`` (``jitter_p50_ms``,
    ``jitter_p99_ms``, ``jitter_max_ms``, ``jitter_rms_ms``); with ``cycle_s``:
    ``rate_error_pct`` (measured rate over nominal rate minus one, from the mean
    interval), ``late`` (intervals > 1.5 cycles) and ``missing`` (sum of
    ``round(interval / cycle) - 1`` over intervals, at least 0 each).
    """
    t = np.asarray(t_s, dtype=np.float64)
    out: dict[str, Any] = {"count": int(t.size), "cycle_ms": None if cycle_s is None else cycle_s * 1e3}
    iv = np.diff(t)
    keys = ("min_ms", "mean_ms", "p50_ms", "p99_ms", "p99_9_ms", "max_ms", "jitter_p50_ms", "jitter_p99_ms",
            "jitter_max_ms", "jitter_rms_ms", "rate_error_pct", "late", "missing")
    out.update(dict.fromkeys(keys))
    if iv.size == 0:
        return out
    ms = iv * 1e3
    out.update(min_ms=float(ms.min()), mean_ms=float(ms.mean()), p50_ms=_pct(ms, 50), p99_ms=_pct(ms, 99),
               p99_9_ms=_pct(ms, 99.9), max_ms=float(ms.max()))
    d = np.abs(np.diff(ms))
    if d.size:
        out.update(jitter_p50_ms=_pct(d, 50), jitter_p99_ms=_pct(d, 99), jitter_max_ms=float(d.max()),
                   jitter_rms_ms=float(np.sqrt(np.mean(np.diff(ms) ** 2))))
    if cycle_s is not None and cycle_s > 0:
        mean = float(iv.mean())
        out["rate_error_pct"] = (cycle_s / mean - 1.0) * 100.0 if mean > 0 else None
        out["late"] = int(np.count_nonzero(iv > LATE_FACTOR * cycle_s))
        out["missing"] = int(np.maximum(np.rint(iv / cycle_s) - 1, 0).sum())
    return out


def counter_gaps(values: np.ndarray, modulo: int = 16) -> dict[str, Any]:
    """Gaps of an alive counter that counts +1 per frame modulo ``modulo``.

    ``delta = (c[k+1] - c[k]) mod modulo``: 1 is in order; 0 a repeated frame; any other
    value a gap of ``delta - 1`` lost frames (more than ``modulo - 1`` lost in a row look
    like fewer: the counter cannot tell).
    """
    c = np.asarray(values, dtype=np.int64)
    delta = np.mod(np.diff(c), modulo)
    gaps = delta > 1
    return {"frames": int(c.size), "modulo": int(modulo), "in_order": int(np.count_nonzero(delta == 1)),
            "gaps": int(np.count_nonzero(gaps)), "lost": int((delta[gaps] - 1).sum()),
            "repeated": int(np.count_nonzero(delta == 0))}


def _share(bits: np.ndarray, data: np.ndarray | None, cap: float, data_cap: float) -> float | None:
    """``(sum(bits) - sum(data)) / cap + sum(data) / data_cap``; ``None`` when ``cap`` is 0."""
    if not cap > 0:
        return None
    d = float(np.sum(data)) if data is not None else 0.0
    return float(np.sum(bits)) / cap if not d else (float(np.sum(bits)) - d) / cap + d / data_cap


def bus_load(t_s: np.ndarray, ids: np.ndarray, bits_worst: np.ndarray, bits_exact: np.ndarray,
             bitrate: int, data_worst: np.ndarray | None = None, data_exact: np.ndarray | None = None,
             data_bitrate: int = DEFAULT_DATA_BITRATE) -> dict[str, Any]:
    """Bus load over the log's span (first to last frame), overall and per ID, as fractions.

    ``load = sum(bits) / (bitrate * (t_last - t_first))``; ``None`` when the span is 0. With
    ``data_worst`` / ``data_exact`` (the CAN FD data-phase bits among ``bits_*``, frame by
    frame), those count at ``data_bitrate``: ``(bits - data) / bitrate + data / data_bitrate``.
    """
    t = np.asarray(t_s, dtype=np.float64)
    span = float(t.max() - t.min()) if t.size else 0.0
    cap, dcap = bitrate * span, data_bitrate * span
    out: dict[str, Any] = {"bitrate": int(bitrate), "span_s": span, "frames": int(t.size),
                           "bits_worst": int(np.sum(bits_worst)), "bits_exact": int(np.sum(bits_exact)),
                           "worst": _share(bits_worst, data_worst, cap, dcap),
                           "exact": _share(bits_exact, data_exact, cap, dcap), "per_id": {}}
    ids = np.asarray(ids)
    for i in np.unique(ids):
        sel = ids == i
        out["per_id"][int(i)] = {
            "worst": _share(bits_worst[sel], None if data_worst is None else data_worst[sel], cap, dcap),
            "exact": _share(bits_exact[sel], None if data_exact is None else data_exact[sel], cap, dcap)}
    return out


# -- log and DBC --------------------------------------------------------------------------------

SKIPPED_LISTED = 100  #: at most this many skipped frames are listed one by one (the rest only counted)


def id_label(ident: int, extended: bool) -> str:
    """``0x100`` (11-bit) or ``0x001ABCDE`` (29-bit): how the report names an ID."""
    return f"0x{ident:08X}" if extended else f"0x{ident:03X}"


def frame_problem(timestamp: float, ident: int, extended: bool, fd: bool, dlc: int, n_data: int) -> str | None:
    """Why a logged frame cannot have been a CAN frame (its ID, DLC or length, a stamp that is no
    number), or ``None`` when it can."""
    if not np.isfinite(timestamp):
        return "its time stamp is not a number"
    if extended and not 0 <= ident <= 0x1FFFFFFF:
        return f"extended CAN ID 0x{ident:X} does not fit in 29 bits"
    if not extended and not 0 <= ident <= 0x7FF:
        return f"CAN ID 0x{ident:X} does not fit in 11 bits and the frame is not marked extended"
    if fd:
        return None if n_data <= 64 else f"CAN FD carries at most 64 data bytes; got {n_data}"
    if not 0 <= dlc <= 15:
        return f"DLC {dlc} is not 0..15"
    return None if n_data <= 8 else f"classical CAN carries at most 8 data bytes; got {n_data}"


@dataclass
class LogFrames:
    """Data frames of a log as arrays (error frames are counted, not kept; frames that cannot be
    CAN frames, :func:`frame_problem`, counted and the first :data:`SKIPPED_LISTED` listed in
    ``skipped``: ``{"frame": number in the file from 1, "time_s", "id", "reason"}``).

    ``fd``, ``brs``, ``esi``: per frame, CAN FD, bit-rate switch, error state indicator; of the
    ``fd_frames``, ``inferred_fd`` are CAN FD for their length alone (over 8 bytes in a format
    without a CAN FD flag, python-can's ``.csv``: they count without bit-rate switch).
    """

    t: np.ndarray  # s
    ids: np.ndarray
    extended: np.ndarray
    remote: np.ndarray
    dlc: np.ndarray
    data: list[bytes]
    error_frames: int = 0
    fd_frames: int = 0
    fd: np.ndarray | None = None  # None: all classical
    brs: np.ndarray | None = None
    esi: np.ndarray | None = None
    skipped_frames: int = 0
    skipped: list[dict[str, Any]] = field(default_factory=list)
    inferred_fd: int = 0
    channels: tuple[str, ...] = ()
    warnings: list[str] = field(default_factory=list)  # e.g. the log is truncated

    @classmethod
    def from_messages(cls, messages: Any) -> LogFrames:
        rows: list[tuple[Any, ...]] = []
        errors = inferred = bad = 0
        skipped: list[dict[str, Any]] = []
        channels: set[str] = set()
        for number, m in enumerate(messages, 1):
            if m.is_error_frame:
                errors += 1
                continue
            payload = b"" if m.is_remote_frame else bytes(m.data or b"")[: max(int(m.dlc), 0)]
            # CAN FD has no remote frames: one marked CAN FD (python-can reads Vector's CANFD lines so) is
            # classical; more than 8 bytes without the flag (.csv keeps none) can only be CAN FD
            is_fd = not m.is_remote_frame and (bool(m.is_fd) or 8 < len(payload) <= 64)
            problem = frame_problem(float(m.timestamp), int(m.arbitration_id), bool(m.is_extended_id), is_fd,
                                    int(m.dlc), len(payload))
            if problem is not None:
                bad += 1
                if len(skipped) < SKIPPED_LISTED:
                    skipped.append({"frame": number, "time_s": float(m.timestamp),
                                    "id": id_label(int(m.arbitration_id), bool(m.is_extended_id)), "reason": problem})
                continue
            inferred += is_fd and not m.is_fd
            channels.update([str(m.channel)] if m.channel is not None else [])
            rows.append((m.timestamp, m.arbitration_id, bool(m.is_extended_id), bool(m.is_remote_frame), int(m.dlc),
                         payload, is_fd, bool(is_fd and m.bitrate_switch), bool(is_fd and m.error_state_indicator)))
        t, ids, ext, rtr, dlc, data, fd, brs, esi = (list(c) for c in zip(*rows)) if rows else ([],) * 9
        arrays = [np.asarray(c, dtype=d) for c, d in ((t, np.float64), (ids, np.int64), (ext, bool), (rtr, bool),
                                                       (dlc, np.int64))]
        return cls(*arrays, data, errors, int(sum(fd)), *(np.asarray(c, dtype=bool) for c in (fd, brs, esi)),
                   bad, skipped, int(inferred), tuple(sorted(channels)))

    def flags(self, k: int) -> tuple[bool, bool, bool]:
        """``(fd, brs, esi)`` of frame ``k``."""
        return ((False, False, False) if self.fd is None or self.brs is None or self.esi is None
                else (bool(self.fd[k]), bool(self.brs[k]), bool(self.esi[k])))


def skipped_text(frames: LogFrames, listed: int = 3) -> str:
    """``'2 frames that cannot be CAN frames: frame 1 at 12.000000 s, ID 0x4444444: why; ...'``."""
    more = frames.skipped_frames - min(listed, len(frames.skipped))
    return f"{_n(frames.skipped_frames, 'frame')} that cannot be CAN frames: " + "; ".join(
        f"frame {s['frame']} at {s['time_s']:.6f} s, ID {s['id']}: {s['reason']}" for s in frames.skipped[:listed]
    ) + (f"; and {more} more" if more else "")


def read_frames(path: str | Path, progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None) -> LogFrames:
    """Every frame of the log at ``path`` (:func:`logio.read_log`: a killed ``.log`` up to its last
    complete line; ``progress`` wraps the frames as they are read, e.g. ``tqdm``); one-line errors."""
    warnings: list[str] = []  # a truncated log: what was read before the cut is analysed, and said so
    messages = read_log(path, warnings.append)
    frames = LogFrames.from_messages(progress(messages) if progress is not None else messages)
    frames.warnings = warnings
    if frames.t.size == 0:
        why = (f": it holds only {skipped_text(frames)}" if frames.skipped_frames
               else f" (only {frames.error_frames} error frames)" if frames.error_frames else "")
        raise JitterError(f"log {path} holds no CAN data frames{why}")
    return frames


class CounterSignal(NamedTuple):
    """An alive counter: its signal, ``modulo = 2 ** bits``, why it serves as one, and for a
    multiplexed signal the multiplexer's name and the values that select it."""

    name: str
    modulo: int
    bits: int
    source: str
    multiplexer: tuple[str, tuple[int, ...]] | None = None


def _choices(names: Iterable[str], most: int = 30) -> str:
    names = sorted(set(names))
    return ", ".join(names[:most]) + (f", ... ({len(names)} in all)" if len(names) > most else "")


def named_counters(db: Any, names: Iterable[str], source: str) -> dict[str, set[str]]:
    """``{message: {signal, ...}}`` for names ``SIGNAL`` (in every message carrying it) or
    ``MESSAGE.SIGNAL``; an unknown name is a :class:`JitterError` naming the choices."""
    by_msg = {m.name: m for m in db.messages}
    out: dict[str, set[str]] = {}
    for text in names:
        msg_name, dot, sig = text.strip().rpartition(".")
        if dot and msg_name not in by_msg:
            raise JitterError(f"--counter {text}: no message {msg_name!r} in {source}; choose from {_choices(by_msg)}")
        within = [by_msg[msg_name]] if dot else list(db.messages)
        hits = [m.name for m in within if sig in {s.name for s in m.signals}]
        if not hits:
            raise JitterError(f"--counter {text}: no signal {sig!r} in {f'message {msg_name}' if dot else source}; "
                              f"choose from {_choices(s.name for m in within for s in m.signals)}")
        for name in hits:
            out.setdefault(name, set()).add(sig)
    return out


@dataclass
class DbcInfo:
    """What the analysis needs from a DBC, per (ID, extended)."""

    messages: dict[tuple[int, bool], Any] = field(default_factory=dict)  # cantools messages
    cycle_s: dict[tuple[int, bool], float] = field(default_factory=dict)
    counters: dict[tuple[int, bool], list[CounterSignal]] = field(default_factory=dict)
    secoc: dict[tuple[int, bool], Any] = field(default_factory=dict)  # SecOcLayout of the secured messages

    @classmethod
    def load(cls, path: Path | None, counters: Iterable[str] = ()) -> DbcInfo:
        """The packaged contract (``None``) or any DBC, strictly (:func:`logio.load_database`); alive
        counters: ``*_CNT`` signals, the contract's E2E counters and ``counters`` (:func:`named_counters`)."""
        database = load_database(path)
        contract = database.codec.contract if database.codec is not None else None
        named = named_counters(database.db, counters, database.source)
        info = cls()
        for m in database.db.messages:
            key = (int(m.frame_id), bool(m.is_extended_frame))
            info.messages[key] = m
            cycle = contract.cycle_time_s(m.name) * 1e3 if contract is not None else m.cycle_time
            if cycle:
                info.cycle_s[key] = float(cycle) / 1e3
            why = {s.name: "name ends in _CNT" for s in m.signals if s.name.upper().endswith("_CNT")}
            if contract is not None and contract.is_protected(m.name):
                why[f"{m.name}_CNT"] = "E2E counter of the contract"
            why.update(dict.fromkeys(named.get(m.name, ()), "named by --counter"))
            sigs = [CounterSignal(s.name, 1 << s.length, int(s.length), why[s.name],
                                  None if s.multiplexer_ids is None
                                  else (str(s.multiplexer_signal), tuple(int(v) for v in s.multiplexer_ids)))
                    for s in m.signals if s.name in why]
            if sigs:
                info.counters[key] = sigs
            if contract is not None and contract.secoc(m.name) is not None:
                info.secoc[key] = contract.secoc(m.name)
        return info


def check_bitrate(bitrate: int, data_bitrate: int = DEFAULT_DATA_BITRATE) -> None:
    if bitrate <= 0:
        raise JitterError(f"--bitrate must be > 0 bit/s; got {bitrate}")
    if data_bitrate <= 0:
        raise JitterError(f"--data-bitrate must be > 0 bit/s; got {data_bitrate}")


def _lengths(ident: int, ext: bool, rtr: bool, dlc: int, data: bytes,
             fd: bool, brs: bool, esi: bool) -> tuple[FrameBits, FrameBits]:
    """(worst case, exact) length of one frame of a log."""
    if fd:
        return fd_worst_case_bits(len(data), ext, brs), fd_exact_bits(ident, data, ext, brs, esi)
    exact = exact_bits(ident, data, ext, rtr, dlc=min(dlc, 8) if rtr else None)
    return FrameBits(worst_case_bits(0 if rtr else len(data), ext)), FrameBits(exact)


def secoc_statuses(layout: Any, key: Any, frames: list[can.Message]) -> dict[str, int]:
    """The SecOC status of each frame of one secured message, in log order, by a receiver that
    starts from freshness 0 (the log's first frame on): counts by status."""
    receiver = receiver_for(key, layout)
    return dict(sorted(Counter(check_frame(layout, receiver, msg).name for msg in frames).items()))


def counter_report(msg: Any, sigs: list[CounterSignal], payloads: Iterable[bytes]) -> dict[str, Any]:
    """The gaps (:func:`counter_gaps`) of each counter of one message over its frames' payloads (raw,
    cantools; ``undecodable`` frames left out); a multiplexed counter counts only in the frames whose
    multiplexer selects it (``not_selected``: frames that decoded but selected another page)."""
    values: dict[str, list[int]] = {c.name: [] for c in sigs}
    undecodable = decoded_frames = 0
    for payload in payloads:
        try:
            decoded = msg.decode(payload, decode_choices=False, scaling=False)
        except Exception:  # cantools raises DecodeError, ValueError, ... on a short frame
            undecodable += 1
            continue
        decoded_frames += 1
        for name, got in values.items():
            if name in decoded:
                got.append(int(decoded[name]))
    out = {}
    for c in sigs:
        entry = {**counter_gaps(np.asarray(values[c.name], dtype=np.int64), c.modulo), "bits": c.bits,
                 "source": c.source, "undecodable": undecodable}
        if c.multiplexer is not None:
            entry.update(multiplexer={"signal": c.multiplexer[0], "values": list(c.multiplexer[1])},
                         not_selected=decoded_frames - len(values[c.name]))
        out[c.name] = entry
    return out


def analyze(frames: LogFrames, dbc: DbcInfo, bitrate: int, data_bitrate: int = DEFAULT_DATA_BITRATE,
            secoc_key: Any = None) -> dict[str, Any]:
    """The whole report of :func:`analyse_log` (without file names) from frames and a DBC;
    CAN FD data phases (bit-rate switch) at ``data_bitrate``; with ``secoc_key``, each secured
    message's frames counted by SecOC status. ``summary`` is its first line, ``notes`` what a
    reader must know (skipped frames, stamps that cannot be real time, ...)."""
    check_bitrate(bitrate, data_bitrate)
    order = np.argsort(frames.t, kind="stable")
    t = frames.t[order] - frames.t[order][0]
    ids, ext, rtr, dlc = (a[order] for a in (frames.ids, frames.extended, frames.remote, frames.dlc))
    data = [frames.data[k] for k in order]
    cache: dict[tuple[Any, ...], tuple[FrameBits, FrameBits]] = {}
    exact, worst, data_exact, data_worst = (np.empty(t.size, dtype=np.int64) for _ in range(4))
    for k in range(t.size):
        key = (int(ids[k]), bool(ext[k]), bool(rtr[k]), int(dlc[k]), data[k], *frames.flags(int(order[k])))
        if key not in cache:
            cache[key] = _lengths(*key)
        w, e = cache[key]
        worst[k], exact[k], data_worst[k], data_exact[k] = w.total, e.total, w.data, e.data
    # a key per ID kind: extended IDs get 1 << 29 added so that 0x100 std and 0x100 ext differ
    keys = ids + np.where(ext, 1 << 29, 0)
    load = bus_load(t, keys, worst, exact, bitrate, data_worst, data_exact, data_bitrate)
    per_id: dict[str, Any] = {}
    for kk in np.unique(keys):
        sel = keys == kk
        fid, is_ext = int(kk) & 0x1FFFFFFF, bool(kk >> 29)
        msg = dbc.messages.get((fid, is_ext))
        entry = {"id": fid, "extended": is_ext, "name": msg.name if msg is not None else None,
                 **interval_stats(t[sel], dbc.cycle_s.get((fid, is_ext))),
                 "load_worst_pct": _to_pct(load["per_id"][int(kk)]["worst"]),
                 "load_exact_pct": _to_pct(load["per_id"][int(kk)]["exact"]), "counters": {}}
        idx = np.flatnonzero(sel)
        if msg is not None and (fid, is_ext) in dbc.counters:
            entry["counters"] = counter_report(msg, dbc.counters[(fid, is_ext)], (data[k] for k in idx))
        layout = dbc.secoc.get((fid, is_ext))
        if secoc_key is not None and layout is not None:
            entry["secoc"] = secoc_statuses(layout, secoc_key, [
                can.Message(arbitration_id=fid, is_extended_id=is_ext, is_remote_frame=bool(rtr[k]), data=data[k],
                            dlc=int(dlc[k]), is_fd=frames.flags(int(order[k]))[0], check=False) for k in idx])
        per_id[id_label(fid, is_ext)] = entry
    bus = {"worst_pct": _to_pct(load["worst"]), "exact_pct": _to_pct(load["exact"]),
           "bits_worst": load["bits_worst"], "bits_exact": load["bits_exact"],
           "stuffing": "worst case (Davis et al. 2007) and exact (can-utils CFL_EXACT), IFS included"}
    rep = {"frames": int(t.size), "span_s": load["span_s"], "error_frames": frames.error_frames,
           "fd_frames": frames.fd_frames, "bitrate": int(bitrate), "bus_load": bus, "ids": per_id,
           "skipped_frames": frames.skipped_frames, "skipped": frames.skipped, "channels": list(frames.channels)}
    if frames.fd_frames:  # a classical log's report stays as it was
        rep["data_bitrate"] = int(data_bitrate)
        bus.update(data_bits_worst=int(data_worst.sum()), data_bits_exact=int(data_exact.sum()),
                   stuffing=bus["stuffing"] + "; CAN FD per ISO 11898-1:2015, data phase at the data bit rate")
    rep["stamps_not_real_time"] = stamps_not_real_time(rep)
    rep["notes"] = _notes(rep, frames)
    rep["summary"] = _summary(rep)
    return rep


def _to_pct(x: float | None) -> float | None:
    return None if x is None else 100.0 * x


FAST_FACTOR = 0.5  #: a median interval below this many cycles, with a counter that lost nothing, is no bus


def stamps_not_real_time(rep: dict[str, Any], listed: int = 1) -> str | None:
    """``'the stamps are not real time: ...'`` when the stamps cannot be a bus's clock, else ``None``:
    over 100 % bus load with exact stuffing, or IDs whose median interval is below :data:`FAST_FACTOR`
    cycles while their counter lost nothing (no frame sent extra): a lock-step run's wall clock, say."""
    why, exact = [], rep["bus_load"]["exact_pct"]
    if exact is not None and exact > 100.0 and len(rep["channels"]) <= 1:  # several buses add up
        why.append(f"the frames would need {exact:.1f} % of a {rep['bitrate']} bit/s bus (exact stuffing)")
    fast = [f"{label} {e['name']} comes every {e['p50_ms']:.3f} ms (median) against its {e['cycle_ms']:g} ms cycle "
            f"while its counter {c} lost no frame" for label, e in rep["ids"].items()
            for c, g in list(e["counters"].items())[:1]
            if e["cycle_ms"] and e["p50_ms"] is not None and e["p50_ms"] < FAST_FACTOR * e["cycle_ms"]
            and g["frames"] > 1 and g["lost"] == 0 and g["in_order"] >= 0.9 * (g["frames"] - 1)]
    if fast:
        why.append("; ".join(fast[:listed]) + (f" (and {_n(len(fast) - listed, 'more ID')})" if fast[listed:] else ""))
    return None if not why else ("the stamps are not real time: " + "; ".join(why) + "; its periods, missing frames "
                                 "and bus load are not the bus's (a lock-step run stamped by the wall clock, a "
                                 "replay too fast, or a faster bus?)")


def _notes(rep: dict[str, Any], frames: LogFrames) -> list[str]:
    notes = [rep["stamps_not_real_time"]] if rep["stamps_not_real_time"] else []
    notes += [f"skipped {skipped_text(frames)}"] if frames.skipped_frames else []
    if frames.inferred_fd:
        notes.append(f"{frames.inferred_fd} frames carry more than 8 data bytes without a CAN FD flag (the log format "
                     "keeps none): counted as CAN FD without bit-rate switch")
    if len(frames.channels) > 1:
        notes.append(f"the log holds {len(frames.channels)} channels ({', '.join(frames.channels)}), "
                     "analysed as one bus")
    late = []
    for label, e in rep["ids"].items():
        for name, c in e["counters"].items():
            if "multiplexer" in c and c["frames"] == 0 and c["not_selected"]:
                notes.append(f"counter {name} of {label} not checked: {c['multiplexer']['signal']} never selects it "
                             f"(needs {', '.join(map(str, c['multiplexer']['values']))})")
        counted = [c for c in e["counters"].values() if c["frames"] == e["count"]]
        if e["missing"] and counted and not any(c["lost"] for c in counted):
            late.append(f"{label} {e['missing']}")
    if late and not rep["stamps_not_real_time"]:
        notes.append(f"frames missing by the cycle times while the counters lost none ({', '.join(late)}): "
                     "they came late, none was lost")
    return notes


def _n(count: int, word: str) -> str:
    return f"{count} {word}{'' if count == 1 else 's'}"


def _summary(rep: dict[str, Any]) -> str:
    b, ids = rep["bus_load"], rep["ids"].values()
    parts = [f"{_n(rep['frames'], 'frame')} of {_n(len(rep['ids']), 'ID')} over {rep['span_s']:.3f} s",
             "no bus load (the frames span no time)" if b["worst_pct"] is None
             else f"bus load {b['worst_pct']:.2f} % with worst-case stuffing at {rep['bitrate']} bit/s"]
    if any(e["missing"] is not None for e in ids):
        parts.append(f"{_n(sum(e['missing'] or 0 for e in ids), 'frame')} missing by the DBC cycle times")
    if any(e["counters"] for e in ids):
        parts.append(f"{sum(c['lost'] for e in ids for c in e['counters'].values())} lost by the alive counters")
    if rep["skipped_frames"]:
        parts.append(f"{_n(rep['skipped_frames'], 'invalid frame')} skipped")
    if rep["stamps_not_real_time"]:
        parts.append("the stamps are not real time")
    return ", ".join(parts)


# -- output -------------------------------------------------------------------------------------
