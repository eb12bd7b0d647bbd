"""Where a campaign's results live, and the table, summary and plot made from them.

Each run's row is written as ``OUT/results/<hash>.json`` the moment it arrives (to a temporary
file, then renamed, so a killed campaign never leaves half a row): that folder *is* the campaign's
state, and a campaign started again on the same ``OUT`` runs only the hashes that have no row yet.
The table (``campaign.parquet`` with pyarrow, else ``campaign.csv``), ``campaign.json`` (rows,
oracles, summary) and ``oracles.png`` are made from the rows of the campaign's matrix, in matrix
order, each time it ends (also when stopped early, from what has run).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hil_suspension.dbc.values import json_safe
from hil_suspension.runtime.node import write_json_atomically

from .oracle import Oracle
from .spec import Campaign
from .task import verdict


class ResultStore:
    """The rows of one campaign folder, by run hash."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.results = self.out / "results"
        self.runs = self.out / "runs"

    def open(self) -> ResultStore:
        """Create the folders (an existing campaign folder is kept as it is: its rows are the resume)."""
        self.results.mkdir(parents=True, exist_ok=True)
        self.runs.mkdir(parents=True, exist_ok=True)
        return self

    def done(self) -> dict[str, dict[str, Any]]:
        """Every row written so far, by hash (an unreadable file is a run to do again)."""
        rows: dict[str, dict[str, Any]] = {}
        for path in sorted(self.results.glob("*.json")) if self.results.is_dir() else []:
            try:
                row = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            if isinstance(row, dict) and row.get("key") == path.stem:
                rows[path.stem] = row
        return rows

    def write(self, row: Mapping[str, Any]) -> Path:
        """One row, atomically (a temporary file renamed over the final name)."""
        path = self.results / f"{row['key']}.json"
        write_json_atomically(path, json_safe(row), indent=1)
        return path



def table_rows(campaign: Campaign, rows: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One flat row per run of the matrix that has a result, in matrix order: index, hash, the axes,
    status (re-judged with the campaign's oracles as written now), each oracle's result, the metrics."""
    out = []
    names = sorted({n for r in rows.values() for n in r.get("metrics", {})})
    for run in campaign.runs:
        row = rows.get(run.key)
        if row is None:
            continue
        metrics = row.get("metrics") or {}
        status, checks = (row["status"], [None] * len(campaign.oracles)) if row["status"] == "error" \
            else verdict(metrics, campaign.oracles)
        flat: dict[str, Any] = {"run": run.index + 1, "hash": run.key, **run.axes, "status": status}
        flat.update({o.text: c for o, c in zip(campaign.oracles, checks)})
        flat.update({n: metrics.get(n) for n in names})
        flat.update({"error": row.get("error"), "folder": row.get("folder"), "wall_s": row.get("wall_s"),
                     "bus": row.get("bus"), "worker": row.get("worker")})
        out.append(flat)
    return out


def write_table(rows: Sequence[Mapping[str, Any]], out: Path) -> Path:
    """The rows as ``out/campaign.parquet`` when pyarrow is installed, else ``out/campaign.csv``."""
    columns = list(dict.fromkeys(k for r in rows for k in r))
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        path = out / "campaign.csv"
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns)
            writer.writeheader()
            writer.writerows([{c: r.get(c) for c in columns} for r in rows])
        return path
    path = out / "campaign.parquet"
    data = {c: [r.get(c) for r in rows] for c in columns}
    pq.write_table(pa.table({c: _column(v) for c, v in data.items()}), path)
    return path


def _column(values: list[Any]) -> Any:
    """A Parquet column: numbers as float64 (ints that are all ints stay int64), else text."""
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else str(v) for v in values], pa.string())


def summary(campaign: Campaign, rows: Sequence[Mapping[str, Any]], session: Mapping[str, Any]) -> dict[str, Any]:
    """Counts of the campaign so far, each oracle's record, and this session's throughput."""
    counts = {s: sum(r["status"] == s for r in rows) for s in ("pass", "fail", "error")}
    oracles = []
    for o in campaign.oracles:
        vals = [r.get(o.metric) for r in rows if r.get(o.text) is not None and r.get(o.metric) is not None]
        worst = (max(vals) if o.op in ("<", "<=") else min(vals)) if vals and o.op not in ("==", "!=") else None
        oracles.append({"oracle": o.text, "pass": sum(r.get(o.text) is True for r in rows),
                        "fail": sum(r.get(o.text) is False for r in rows),
                        "not_applicable": sum(r.get(o.text) is None and r["status"] != "error" for r in rows),
                        "worst": worst})
    wall = session["wall_s"]
    ran = session["ran"]
    return {"campaign": campaign.name, "runs": len(campaign.runs), "done": len(rows), **counts,
            "missing": len(campaign.runs) - len(rows), "oracles": oracles,
            "session": {**session, "runs_per_s": ran / wall if wall > 0 else None,
                        "simulated_s_per_wall_s": session["simulated_s"] / wall if wall > 0 else None}}


def summary_lines(s: Mapping[str, Any]) -> list[str]:
    """The summary as ``hil campaign`` prints it."""
    se = s["session"]
    lines = [f"campaign {s['campaign']}: {s['done']} of {s['runs']} runs done: {s['pass']} pass, {s['fail']} fail, "
             f"{s['error']} error" + (f"; {s['missing']} still to run (run the same command again to resume)"
                                     if s["missing"] else "")]
    for o in s["oracles"]:
        worst = f", worst {o['worst']:.6g}" if o["worst"] is not None else ""
        na = f", {o['not_applicable']} not applicable" if o["not_applicable"] else ""
        lines.append(f"  {o['oracle']}: {o['pass']} pass, {o['fail']} fail{na}{worst}")
    rate = f"{se['runs_per_s']:.3f} runs/s, {se['simulated_s_per_wall_s']:.2f} simulated s per s" \
        if se["runs_per_s"] else "nothing run"
    lines.append(f"  this session: {se['ran']} runs ({se['resumed']} done before) in {se['wall_s']:.1f} s on "
                 f"{se['where']}: {rate}" + (f"; {se['lost']} lost with their worker, to rerun" if se["lost"] else "")
                 + (f"; stopped early ({se['stopped']})" if se.get("stopped") else ""))
    return lines


def write_json(campaign: Campaign, rows: Sequence[Mapping[str, Any]], s: Mapping[str, Any], out: Path) -> Path:
    """``out/campaign.json``: the campaign's axes and oracles, its summary and every row."""
    path = out / "campaign.json"
    data = {"campaign": campaign.name, "source": campaign.source, "description": campaign.description,
            "axes": {a: [v if isinstance(v, (str, int, float)) else json.dumps(v, sort_keys=True) for v in vals]
                     for a, vals in campaign.axes.items()},
            "oracles": [o.text for o in campaign.oracles], "summary": s, "rows": list(rows)}
    path.write_text(json.dumps(json_safe(data), indent=1) + "\n")
    return path


def plot_oracles(oracles: Sequence[Oracle], rows: Sequence[Mapping[str, Any]], out: Path) -> Path | None:
    """``out/oracles.png``: per oracle, its metric for every run (pass green, fail red) and the bound;
    ``None`` when the campaign has no oracle."""
    if not oracles:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(oracles), 1, figsize=(9, 2.4 * len(oracles) + 0.6), squeeze=False)
    for ax, o in zip(axes[:, 0], oracles):
        for result, colour, name in ((True, "tab:green", "pass"), (False, "tab:red", "fail")):
            pts = [(r["run"], r[o.metric]) for r in rows if r.get(o.text) is result and r.get(o.metric) is not None]
            if pts:
                ax.plot(*zip(*pts), "o", ms=3, color=colour, label=f"{name} ({len(pts)})")
        ax.axhline(o.value, color="k", lw=0.8, ls="--", label=f"{o.op} {o.value:g}")
        ax.set_title(o.text, fontsize=9)
        ax.set_ylabel(o.metric, fontsize=8)
        ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel("run")
    fig.tight_layout()
    path = out / "oracles.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
