"""Signals over time as a PNG, from a log or from a ``hil run`` folder: ``hil plot``'s library.

:func:`plot_log`: the DBC signals of a log (any format :mod:`canlog.decode` reads), one panel
per signal over the time since the first frame (:func:`log_series`; default: every signal the
DBC gives a unit, i.e. the physical ones, of the messages in the log). The time is the log's
stamps from its first frame: wall-clock time, or simulated time for a lock-step run recorded
with :class:`~hil_suspension.canlog.record.SimulatedStamps`.

:func:`plot_run`: the vehicle response of a ``hil run`` output folder from the plant's own
record (``plant.npz``: ``out_*`` arrays per step, ``force``; :func:`run_series`): body and pitch
acceleration, tyre and suspension deflection, actuator force, front and rear.

Both take a time window (``start_s``, ``end_s``: from the first frame, or simulated time) and
return a :class:`Plotted`: where the PNG went and what it shows (:meth:`Plotted.describe`).

:func:`new_figure` and :func:`save_figure` are the matplotlib set-up every PNG of
:mod:`hil_suspension.canlog` shares.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import check_number, one_line

from hil_suspension.canlog.logio import FD_UNRECORDED, Database, Decoder, load_database, log_format, read_log, select

#: panels of ``--run``: title, unit, (npz array, label) per line
RUN_PANELS: tuple[tuple[str, str, tuple[tuple[str, str], ...]], ...] = (
    ("body acceleration", "m/s²", (("out_body_accel_front", "front"), ("out_body_accel_rear", "rear"),
                                   ("out_body_accel", "CG"))),
    ("pitch acceleration", "rad/s²", (("out_pitch_accel", "pitch"),)),
    ("tyre deflection", "m", (("out_tire_deflection_front", "front"), ("out_tire_deflection_rear", "rear"))),
    ("suspension deflection", "m", (("out_susp_deflection_front", "front"), ("out_susp_deflection_rear", "rear"))),
    ("actuator force", "N", (("force:0", "front"), ("force:1", "rear"))),
)


class PlotError(HilError, ValueError):
    """Nothing to plot, or a ``hil run`` folder that lacks what a plot needs."""


Series = dict[str, tuple[np.ndarray, np.ndarray, str]]
"""signal name -> (time s, values, unit)"""

#: x axis of a log's plot: its stamps from its first frame (wall-clock or simulated time)
LOG_TIME_LABEL = "time from first frame (s)"
#: x axis of a run folder's plot: the plant's steps
RUN_TIME_LABEL = "simulated time (s)"
#: a time this close to a window's bound is in it (half a log's microsecond: differences of stamps round)
WINDOW_TOLERANCE_S = 0.5e-6


@dataclass(frozen=True, slots=True)
class Window:
    """A time window, s (``end_s`` None: to the end); :meth:`check` first."""

    start_s: float = 0.0
    end_s: float | None = None

    @classmethod
    def check(cls, start_s: float | None = None, end_s: float | None = None) -> Window:
        """The window ``start_s`` .. ``end_s`` (None: from 0, to the end).

        Raises
        ------
        PlotError
            A negative or non-finite bound, or an end not after the start.
        """
        start = 0.0 if start_s is None else check_number(start_s, "window start", unit="s", nonnegative=True,
                                                         error=PlotError)
        end = None if end_s is None else check_number(end_s, "window end", unit="s", positive=True, error=PlotError)
        if end is not None and end <= start:
            raise PlotError(f"the time window is empty: its end {end:g} s is not after its start {start:g} s")
        return cls(start, end)

    def holds(self, t: float) -> bool:
        """``t`` in the window, to :data:`WINDOW_TOLERANCE_S` (a log's stamps are microseconds)."""
        return t >= self.start_s - WINDOW_TOLERANCE_S and (self.end_s is None or t <= self.end_s + WINDOW_TOLERANCE_S)

    def describe(self) -> str:
        return f"{self.start_s:g} s to " + ("the end" if self.end_s is None else f"{self.end_s:g} s")


@dataclass(frozen=True, slots=True)
class Plotted:
    """What :func:`plot_log` or :func:`plot_run` drew.

    Attributes
    ----------
    path
        The PNG written.
    signals
        Lines drawn (a log's signals; a run's curves over its panels).
    samples, sample_unit
        How many frames (a log) or plant steps (a run) they come from.
    first_s, last_s
        The time of the first and the last sample drawn, s.
    time
        What the time axis is (:data:`LOG_TIME_LABEL`, :data:`RUN_TIME_LABEL`).
    """

    path: Path
    signals: int
    samples: int
    sample_unit: str
    first_s: float
    last_s: float
    time: str
    warnings: tuple[str, ...] = ()  # e.g. the log is truncated: what was read before the cut is plotted

    def describe(self) -> str:
        """One line: the path and what was plotted, with units."""
        what = self.time.rsplit(" (", 1)[0]
        return (f"{self.path}: {self.signals} signal{'s' * (self.signals != 1)} from {self.samples} "
                f"{self.sample_unit}{'s' * (self.samples != 1)}, {what} {self.first_s:.3f} s to {self.last_s:.3f} s "
                f"({self.last_s - self.first_s:.3f} s)")


def log_series(path: Path, database: Database, signals: str | None, *, window: Window = Window(),
               progress: Callable[[Iterator[can.Message]], Iterable[can.Message]] | None = None) -> Series:
    """Time series of the selected signals in the log at ``path`` (time since its first frame),
    within ``window``; ``progress`` wraps the frames read (e.g. ``tqdm``)."""
    return _log_series(path, database, signals, window, progress)[0]


def _log_series(path: Path, database: Database, signals: str | None, window: Window,
                progress: Callable[[Iterator[can.Message]], Iterable[can.Message]] | None,
                warnings: list[str] | None = None) -> tuple[Series, int]:
    """:func:`log_series` and the number of frames it used."""
    db = database.db
    if signals is None:
        wanted = {s.name for m in db.messages for s in m.signals if s.unit}
        selection = select(db, None, ",".join(sorted(wanted))) if wanted else select(db)
    else:
        selection = select(db, None, signals)
    units = {s.name: s.unit or "" for m in db.messages for s in m.signals}
    decoder = Decoder(database, fd_known=log_format(path)[0] not in FD_UNRECORDED)
    t: dict[str, list[float]] = {}
    v: dict[str, list[float]] = {}
    t0 = last = None
    used = 0
    frames: Iterable[can.Message] = read_log(path, None if warnings is None else warnings.append)
    for msg in frames if progress is None else progress(iter(frames)):
        t0 = msg.timestamp if t0 is None else t0
        last = msg.timestamp - t0
        if not window.holds(last):
            continue
        d = decoder.decode(msg)
        got = False
        for s in selection.get(d.name or "", ()):
            if s in d.signals and isinstance(d.signals[s], (int, float)):
                t.setdefault(s, []).append(last)
                v.setdefault(s, []).append(float(d.signals[s]))
                got = True
        used += got
    wanted = sorted({s for x in selection.values() for s in x})
    if last is None:
        raise PlotError(f"nothing to plot: {path} holds no frame")
    if not t and window != Window():
        what = ", ".join(wanted) if signals is not None else "a signal with a unit"
        raise PlotError(f"nothing to plot: no frame of {path} carrying {what} in the window "
                        f"{window.describe()} (the log spans 0 s to {last:.3f} s from its first frame)")
    if not t:
        raise PlotError(f"nothing to plot: no frame in {path} carries any of the signals {', '.join(wanted)}")
    order = [s for sigs in selection.values() for s in sigs if s in t]
    return {s: (np.asarray(t[s]), np.asarray(v[s]), units[s]) for s in order}, used


def run_series(folder: Path, *, window: Window = Window()
               ) -> tuple[list[tuple[str, str, list[tuple[str, np.ndarray, np.ndarray]]]], str]:
    """The ``--run`` panels of a ``hil run`` folder within ``window`` (simulated time) and a title line."""
    npz = folder / "plant.npz"
    if not npz.is_file():
        raise PlotError(f"{folder} is not a 'hil run' output folder: no plant.npz")
    try:
        with np.load(npz) as data:
            plant = {name: data[name] for name in data.files}
        report = json.loads(str(plant["report"]))
        dt = float(report["dt"])
    except (OSError, ValueError, KeyError) as exc:
        raise PlotError(f"cannot read {npz}: {one_line(exc)}") from exc
    panels = []
    for title, unit, lines in RUN_PANELS:
        got = []
        for key, label in lines:
            name, _, row = key.partition(":")
            if name not in plant:
                raise PlotError(f"{npz} lacks array {name!r}")
            y = plant[name][int(row)] if row else plant[name]
            t = dt * np.arange(y.shape[-1])
            end = np.inf if window.end_s is None else window.end_s
            keep = (t >= window.start_s - WINDOW_TOLERANCE_S) & (t <= end + WINDOW_TOLERANCE_S)
            if not keep.any():
                span = f"0 s to {t[-1]:.3f} s" if t.size else "no step"
                raise PlotError(f"nothing to plot: no step of {npz} in the window {window.describe()} "
                                f"(simulated time; the run spans {span})")
            got.append((label, t[keep], y[keep]))
        panels.append((title, unit, got))
    title = f"{folder}: {report.get('vehicle', '?')} car, {report.get('road', '?')}, mode {report.get('mode', '?')}"
    rep = folder / "report.json"
    if rep.is_file():
        try:
            law = json.loads(rep.read_text())["scenario"]["law"]
            title += f", law {law.get('law', law) if isinstance(law, dict) else law}"
        except (ValueError, KeyError, TypeError):
            pass
    return panels, title


def new_figure(nrows: int, ncols: int = 1, *, figsize: tuple[float, float], sharex: bool = False) -> tuple[Any, Any]:
    """A matplotlib figure (Agg: no display needed) and its ``nrows`` x ``ncols`` axes, always 2-D."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, sharex=sharex, figsize=figsize, squeeze=False)


def save_figure(fig: Any, out: Path, dpi: int) -> None:
    """Lay ``fig`` out, write it to ``out`` (its folder created) and close it."""
    import matplotlib.pyplot as plt

    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    plt.close(fig)


def _panels(n: int) -> tuple[Any, Any]:
    fig, axes = new_figure(n, figsize=(10, 1.9 * n + 1), sharex=True)
    return fig, axes[:, 0]


def plot_series(series: Series, title: str, out: Path) -> Path:
    """One panel per signal of ``series`` (:func:`log_series`) over :data:`LOG_TIME_LABEL`, as a PNG at ``out``."""
    fig, axes = _panels(len(series))
    for ax, (name, (t, y, unit)) in zip(axes, series.items()):
        ax.plot(t, y, lw=0.8, drawstyle="steps-post")
        ax.set_ylabel(f"{name}\n[{unit}]" if unit else name, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel(LOG_TIME_LABEL)
    save_figure(fig, out, dpi=110)
    return out


def plot_log(path: str | Path, out: str | Path | None = None, *, dbc: str | Path | None = None,
             signals: str | None = None, start_s: float | None = None, end_s: float | None = None,
             progress: Callable[[Iterator[can.Message]], Iterable[can.Message]] | None = None) -> Plotted:
    """The signals of the log at ``path`` (comma-separated ``signals``; None: every signal with a
    unit) decoded through ``dbc`` (the packaged contract when None), from ``start_s`` to ``end_s``
    seconds after its first frame (None: from it, to the end), one panel each, as a PNG at ``out``
    (default: the log with suffix ``.png``); ``progress`` wraps the frames read (e.g. ``tqdm``).

    Raises
    ------
    PlotError
        A bad window, or no frame in it carrying the signals.
    """
    path = Path(path)
    window = Window.check(start_s, end_s)
    warnings: list[str] = []
    series, frames = _log_series(path, load_database(dbc), signals, window, progress, warnings)
    out = plot_series(series, str(path), Path(out) if out is not None else path.with_suffix(".png"))
    first = min(float(t[0]) for t, _, _ in series.values())
    last = max(float(t[-1]) for t, _, _ in series.values())
    return Plotted(out, len(series), frames, "frame", first, last, LOG_TIME_LABEL, tuple(warnings))


def plot_run(folder: str | Path, out: str | Path | None = None, *, start_s: float | None = None,
             end_s: float | None = None) -> Plotted:
    """The vehicle response of a ``hil run`` folder (:func:`run_series`) from ``start_s`` to
    ``end_s`` of simulated time (None: from 0, to the end) as a PNG at ``out`` (default
    ``folder/response.png``).

    Raises
    ------
    PlotError
        A bad window or one outside the run, or a folder without a readable ``plant.npz``.
    """
    folder = Path(folder)
    out = Path(out) if out is not None else folder / "response.png"
    panels, title = run_series(folder, window=Window.check(start_s, end_s))
    fig, axes = _panels(len(panels))
    for ax, (name, unit, lines) in zip(axes, panels):
        for label, t, y in lines:
            ax.plot(t, y, lw=0.8, label=label)
        ax.set_ylabel(f"{name}\n[{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel(RUN_TIME_LABEL)
    save_figure(fig, out, dpi=110)
    times = [t for _, _, lines in panels for _, t, _ in lines]
    return Plotted(out, len(times), max(len(t) for t in times), "step", min(float(t[0]) for t in times),
                   max(float(t[-1]) for t in times), RUN_TIME_LABEL)
