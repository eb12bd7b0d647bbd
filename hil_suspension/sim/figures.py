"""The PNGs of the paper and the sweep: matplotlib without a display, one way to finish a figure."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (imported on first use: it is slow to import)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: Path) -> None:
    """Lay ``fig`` out, write it to ``path`` at 110 dpi and free it."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot().close(fig)


def _slug(spec: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in spec).strip("_")


def write_figures(out: Path, figures: Sequence[tuple[str, str, str, list[str], str]], roads: Sequence[str],
                  runs: Mapping[tuple[str, str, str], Any], window: float,
                  labels: Mapping[tuple[str, str, str], str] | None = None,
                  progress: Callable[[int], object] | None = None) -> list[str]:
    """The paper's figures, one PNG per figure and road in ``out``: ``figures`` are
    ``(id, model, output, case names, title)``, ``runs[(model, road, case)]`` the offline runs (a case
    missing from ``runs`` is left out), ``labels`` a note per case (e.g. an unstable case's);
    the first ``window`` s shown. Their file names; ``progress(1)`` after each."""
    plt = pyplot()
    labels = labels or {}
    written = []
    for fig_id, model, output, names, title in figures:
        for spec in roads:
            fig, ax = plt.subplots(figsize=(9, 4))
            unit = "m/s²" if "accel" in output else "m"
            for name in names:
                if (model, spec, name) not in runs:
                    continue
                run, note = runs[(model, spec, name)], labels.get((model, spec, name))
                if run.result is None:
                    ax.plot([], [], label=f"{name} ({note or 'unstable, not simulated'})")
                    continue
                n = min(len(run.result.t), int(round(window / run.result.dt)))
                rms = f"RMS {np.sqrt(np.mean(run.result[output] ** 2)):.4g} {unit}"
                ax.plot(run.result.t[:n], run.result[output][:n], lw=0.8,
                        label=f"{name} ({note + '; ' if note else ''}{rms})")
            ax.set_xlabel("time [s]")
            ax.set_ylabel(output.replace("_", " ") + f" [{unit}]")
            ax.set_title(f"Figure {fig_id}. {title} — road {spec}")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, loc="upper right")
            path = out / f"figure_{fig_id}_{_slug(spec)}.png"
            save(fig, path)
            written.append(path.name)
            if progress is not None:
                progress(1)
    return written
