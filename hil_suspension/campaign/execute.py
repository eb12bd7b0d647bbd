"""Runs a campaign on Dask distributed (or one run after another), resuming what is already done.

By default an embedded ``LocalCluster`` on loopback: ``workers`` worker processes, one thread
each (a lock-step run keeps one core busy with its two node threads). With ``scheduler``
(``tcp://HOST:8786``) the runs go to that cluster's workers instead; each worker needs this
package installed and ``out`` must be the same folder there (a shared file system), since a
worker writes a failing run's folder under ``out/runs``. ``serial`` runs them in this process,
with no Dask at all: the reference a distributed campaign equals bit for bit.

Rows come back to this process and are written as they arrive (:class:`ResultStore`), so killing
the campaign (even ``kill -9``) loses only the runs in flight; the same command resumes. A stop
(SIGINT/SIGTERM in ``hil campaign``: the ``stop`` flag) cancels the runs not yet finished and
still writes the table of what ran. A worker that dies takes its run with it: that run has no
row, is counted as lost and is run again by the next session.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from .oracle import CampaignError
from .spec import Campaign, Run
from .store import ResultStore, plot_oracles, summary, table_rows, write_json, write_table
from .task import BUSES, run_one

#: a bar made by ``progress(total=, initial=)``: ``update(n)`` and ``close()`` (tqdm's)
Progress = Callable[..., Any]


@contextlib.contextmanager
def _main_not_reimported() -> Iterator[None]:
    """While the block runs, processes started with multiprocessing's spawn (Dask's worker processes)
    are not asked to re-run the caller's ``__main__``, so a script that runs a campaign at its top
    level needs no ``if __name__ == "__main__":`` guard (as :mod:`hil_suspension.runtime.process`
    does for the nodes): a worker needs nothing from it, it gets a function of this package."""
    from multiprocessing import spawn

    original = spawn.get_preparation_data

    def preparation_data(name: str) -> dict[str, Any]:
        data = original(name)
        data.pop("init_main_from_name", None)
        data.pop("init_main_from_path", None)
        return data

    spawn.get_preparation_data = preparation_data
    try:
        yield
    finally:
        spawn.get_preparation_data = original


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[tuple[Any, str]]:
    """A Dask client and a description of where it runs: ``scheduler``'s cluster, or a new
    LocalCluster of ``workers`` processes on 127.0.0.1 (no dashboard), closed on exit."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise CampaignError(f"hil campaign needs Dask distributed ({exc.name} is missing): "
                            f"pip install -e '.[campaign]'") from None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="30s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"no Dask scheduler at {scheduler}: {exc}") from None
        with client:
            n = len(client.scheduler_info(n_workers=-1).get("workers", {}))
            yield client, f"{scheduler} ({n} worker{'' if n == 1 else 's'})"
        return
    if workers < 1:
        raise CampaignError(f"--workers must be at least 1, got {workers}")
    # workers that may start processes of their own (the nodes on vcan); no dashboard, no spill to disk
    logging.getLogger("distributed").setLevel(logging.ERROR)  # its INFO lines are not the campaign's output
    with dask.config.set({"distributed.worker.daemon": False, "distributed.worker.memory.spill": False}), \
            _main_not_reimported():
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                          scheduler_kwargs={"dashboard": False}, dashboard_address="127.0.0.1:0",
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            yield client, f"a LocalCluster of {workers} worker process{'es' if workers > 1 else ''}"


def run_campaign(campaign: Campaign, out: str | Path, *, workers: int = 2, scheduler: str | None = None,
                 serial: bool = False, bus: str = "inprocess", keep: bool = False,
                 progress: Progress | None = None, stop: Any = None) -> dict[str, Any]:
    """Run every run of ``campaign`` that ``out`` has no row for; write the table, JSON and plot.

    Returns ``{"summary": ..., "files": {...}, "rows": [...]}`` (the table's rows, matrix order).
    ``bus``: ``'inprocess'`` or ``'auto'`` (vcan0 where a worker has it), see :mod:`.task`.
    ``stop``: anything whose truth means stop (a :class:`hil_suspension.runtime.StopFlag`).
    """
    if bus not in BUSES:
        raise CampaignError(f"unknown bus {bus!r}; choose from {list(BUSES)}")
    store = ResultStore(out).open()
    rows = store.done()
    todo = [r for r in campaign.runs if r.key not in rows]
    resumed = len(campaign.runs) - len(todo)
    bar = progress(total=len(campaign.runs), initial=resumed) if progress is not None else None
    session = {"ran": 0, "resumed": resumed, "lost": 0, "simulated_s": 0.0, "where": "this process (serial)",
               "stopped": None}
    start = time.perf_counter()

    def arrived(run: Run, row: dict[str, Any]) -> None:
        store.write(row)
        rows[row["key"]] = row
        session["ran"] += 1
        session["simulated_s"] += run.duration
        if bar is not None:
            bar.update(1)

    args = (campaign.oracles, str(store.runs), bus, keep)
    try:
        if serial:
            for run in todo:
                if stop:
                    break
                arrived(run, run_one(run.key, run.scenario, *args))
        elif todo:
            with dask_client(workers, scheduler) as (client, where):
                session["where"] = where
                session["lost"] = _distributed(client, todo, args, arrived, stop)
    finally:
        if bar is not None:
            bar.close()
    if stop:
        session["stopped"] = getattr(stop, "reason", None) or "requested"
    session["wall_s"] = time.perf_counter() - start
    flat = table_rows(campaign, rows)
    s = summary(campaign, flat, session)
    files = {"table": str(write_table(flat, store.out)), "json": str(write_json(campaign, flat, s, store.out))}
    png = plot_oracles(campaign.oracles, flat, store.out) if flat else None
    files["png"] = str(png) if png is not None else None
    return {"summary": s, "files": files, "rows": flat}


def _distributed(client: Any, todo: list[Run], args: tuple, arrived: Callable[[Run, dict], None], stop: Any) -> int:
    """Submit ``todo`` to ``client`` and hand each row to ``arrived`` as it comes; the count of runs lost."""
    from distributed import as_completed

    by_key = {}
    futures = []
    for run in todo:
        fut = client.submit(run_one, run.key, run.scenario, *args, key=f"hil-run-{run.key}", pure=False)
        by_key[fut.key] = run
        futures.append(fut)
    lost = 0
    pending = as_completed(futures)
    for fut in pending:
        if stop:
            break
        try:
            row = fut.result()
        except Exception as exc:  # the worker died (KilledWorker) or the run could not be sent: no row
            logging.getLogger(__name__).warning("run %s lost: %s", by_key[fut.key].key, exc)
            lost += 1
            continue
        arrived(by_key[fut.key], row)
    client.cancel([f for f in futures if not f.done()])
    return lost
