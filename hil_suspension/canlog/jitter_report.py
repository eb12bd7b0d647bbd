"""``hil jitter``'s report: the text lines, the interval histograms and :func:`analyse_log`, which
reads a log and its DBC and does all of :mod:`hil_suspension.canlog.jitter` for it."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from hil_suspension.dbc.secoc import load_key
from hil_suspension.runtime.canbits import DEFAULT_DATA_BITRATE
from hil_suspension.canlog.plot import new_figure, save_figure
from hil_suspension.canlog.jitter import (DbcInfo, LogFrames, analyze, check_bitrate, id_label, read_frames)


def _f(x: float | None, fmt: str = "8.3f") -> str:
    if x is not None:
        return f"{x:{fmt}}"
    width = fmt.split(".")[0].lstrip("+")
    return f"{'-':>{width}}" if width else "-"


def _counter_line(label: str, name: str, c: dict[str, Any]) -> str:
    mux = (f", counted where {c['multiplexer']['signal']} = {'/'.join(map(str, c['multiplexer']['values']))}"
           if "multiplexer" in c else "")
    return (f"  counter {name} of {label} ({c['source']}, {c['bits']} bit, modulo {c['modulo']}{mux}): "
            f"{c['frames']} frames, {c['gaps']} gaps, {c['lost']} frames lost, {c['repeated']} repeated"
            + (f", {c['undecodable']} undecodable" if c["undecodable"] else ""))


def report_lines(rep: dict[str, Any], log: str) -> list[str]:
    """``hil jitter``'s text, line by line: the summary, the notes, the bus load, a table per ID
    (units in its second header line), the counters and SecOC statuses."""
    b, fd = rep["bus_load"], (f" ({rep['fd_frames']} CAN FD frames, data phase at {rep['data_bitrate']} bit/s)"
                              if rep.get("fd_frames") else "")
    lines = [f"hil jitter {log}: {rep['summary']}", *(f"  {note}" for note in rep["notes"]),
             f"  bus load at {rep['bitrate']} bit/s{fd}: {_f(b['worst_pct'], '.2f')} % worst-case stuffing, "
             f"{_f(b['exact_pct'], '.2f')} % exact stuffing (IFS included)",
             f"  {'ID':10s} {'name':14s} {'frames':>7s} {'cycle':>6s} {'p50':>8s} {'p99':>8s} {'p99.9':>8s} "
             f"{'max':>8s} {'jit p99':>8s} {'rate err':>8s} {'late':>6s} {'miss':>6s} {'load wc/ex':>13s}",
             f"  {'':10s} {'':14s} {'frames':>7s} {'ms':>6s} {'ms':>8s} {'ms':>8s} {'ms':>8s} {'ms':>8s} {'ms':>8s} "
             f"{'%':>8s} {'frames':>6s} {'frames':>6s} {'%':>13s}"]
    for label, e in rep["ids"].items():
        late, miss = ("-" if e[k] is None else str(e[k]) for k in ("late", "missing"))
        lines.append(
            f"  {label:10s} {(e['name'] or '(not in DBC)')[:14]:14s} {e['count']:7d} {_f(e['cycle_ms'], '6.1f')} "
            f"{_f(e['p50_ms'])} {_f(e['p99_ms'])} {_f(e['p99_9_ms'])} {_f(e['max_ms'])} {_f(e['jitter_p99_ms'])} "
            f"{_f(e['rate_error_pct'], '+8.3f')} {late:>6s} {miss:>6s} "
            f"{_f(e['load_worst_pct'], '6.2f')}/{_f(e['load_exact_pct'], '6.2f')}")
    lines += [_counter_line(label, name, c) for label, e in rep["ids"].items() for name, c in e["counters"].items()]
    lines += [f"  SecOC {label} ({e['name']}): " + ", ".join(f"{k} {v}" for k, v in e["secoc"].items())
              for label, e in rep["ids"].items() if "secoc" in e]
    return lines + ([f"  skipped: {rep['error_frames']} error frames"] if rep["error_frames"] else [])


def _axis_range(iv: np.ndarray, cycle_ms: float | None) -> tuple[float, float]:
    """The x range of one histogram, ms: the intervals and the cycle, from 0 up, at least 1 % of the
    largest or 1 us wide (equal intervals would otherwise read in offset notation)."""
    lo, hi = min(float(iv.min()), cycle_ms or np.inf), max(float(iv.max()), cycle_ms or 0.0)
    mid, width = (lo + hi) / 2, max(hi - lo, 0.01 * hi, 1e-3)
    return max(0.0, mid - 0.55 * width), mid + 0.55 * width


def histogram_figure(frames: LogFrames, dbc: DbcInfo) -> Any:
    """A matplotlib figure: one histogram of the intervals per ID (ms, log counts), the DBC cycle
    marked; plain tick labels (no offset or scientific notation)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    keys = frames.ids + np.where(frames.extended, 1 << 29, 0)
    uniq = list(np.unique(keys))
    ncol = min(3, len(uniq))
    fig, axes = new_figure(-(-len(uniq) // ncol), ncol, figsize=(4.2 * ncol, 3.0 * -(-len(uniq) // ncol)))
    for ax, kk in zip(axes.flat, uniq):
        fid, is_ext = int(kk) & 0x1FFFFFFF, bool(int(kk) >> 29)
        iv = np.diff(np.sort(frames.t[keys == kk])) * 1e3
        msg, cycle = dbc.messages.get((fid, is_ext)), dbc.cycle_s.get((fid, is_ext))
        if iv.size:
            lo, hi = _axis_range(iv, cycle * 1e3 if cycle else None)
            ax.hist(iv, bins=60, range=(lo, hi), log=True, color="tab:blue")
            ax.set(xlim=(lo, hi), ylim=(0.7, None))
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.0f}" if v >= 1 else f"{v:.1g}"))
            ax.yaxis.set_minor_formatter(NullFormatter())
        if cycle:
            ax.axvline(cycle * 1e3, color="tab:red", lw=1, label=f"cycle {cycle * 1e3:g} ms")
            ax.legend(fontsize=7)
        ax.ticklabel_format(axis="x", style="plain", useOffset=False)
        ax.set_title(f"{id_label(fid, is_ext)} {msg.name if msg is not None else '(not in DBC)'}", fontsize=9)
        ax.set(xlabel="interval, ms", ylabel="frames")
    for ax in list(axes.flat)[len(uniq):]:
        ax.set_visible(False)
    return fig


def plot_histograms(frames: LogFrames, dbc: DbcInfo, out: Path) -> Path:
    """:func:`histogram_figure` as a PNG at ``out``."""
    save_figure(histogram_figure(frames, dbc), out, dpi=100)
    return out


def analyse_log(path: str | Path, dbc: str | Path | None = None, bitrate: int = 500_000,
                png: str | Path | None = None, data_bitrate: int = DEFAULT_DATA_BITRATE,
                key: str | Path | None = None, counters: Iterable[str] = (),
                progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None) -> dict[str, Any]:
    """The report of the log at ``path``: :func:`analyze` with the cycle times and counters of
    ``dbc`` (the packaged contract when None; ``counters`` names more, :func:`named_counters`)
    at ``bitrate`` bit/s (CAN FD data phases at ``data_bitrate``), and ``"log"`` its name; with
    ``png``, the histograms (:func:`plot_histograms`) are written there too and ``"png"`` names
    them. ``progress`` wraps the frames as they are read (:func:`read_frames`).

    Raises
    ------
    JitterError
        A bit rate <= 0 or an unknown counter (before the log is read), a log without data frames.
    LogFileError, DbcError
        A log or DBC that cannot be read.
    """
    check_bitrate(bitrate, data_bitrate)
    secret = load_key(key) if key is not None else None
    info = DbcInfo.load(None if dbc is None else Path(dbc), counters)
    frames = read_frames(path, progress)
    rep = analyze(frames, info, bitrate, data_bitrate, secret)
    rep["log"] = str(path)
    rep["warnings"] = list(frames.warnings)
    if png is not None:
        rep["png"] = str(plot_histograms(frames, info, Path(png)))
    return rep
