"""A running ``hil run`` as it goes: the nodes' status files read back, as progress and live lines.

Each node of a run keeps a small JSON status file in the run's folder (``plant.status.json``,
``ecu.status.json``, :meth:`runtime.node.BusNode.write_status`), rewritten atomically about 4
times a second of wall time, in the process mode as in the in-process one. This module reads
them: :class:`StatusWatcher` polls the folder from a thread and hands each snapshot
(:class:`Progress`) to a callback (``hil run``'s progress bar, or its ``--live`` line);
:class:`LiveLine` turns snapshots into the line people read::

    t 12.30/30 s  ACTIVE  faults -  F +123/-45 N  est-truth body +0.003/-0.004 wheel +0.010/-0.020 m/s  late p99 -/35 us

The estimator error is the ECU's estimate minus the plant's truth, only from two statuses the
nodes wrote in the same slot of their shared clock (within a cycle of each other, see
:class:`~runtime.node.BusNode`); otherwise the last such pair's is shown.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil_suspension.runtime import StopFlag

#: seconds between two looks at the status files
POLL_S = 0.25

#: the states both statuses carry, in the order the live line shows them
STATES = ("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear")


def read_status(path: Path) -> dict[str, Any] | None:
    """A node's status file, ``None`` while there is none (the node has not started) or it is
    not readable JSON (never the case for a file replaced atomically, but a status is not worth
    an error)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


@dataclass(frozen=True)
class Progress:
    """One look at a run: the nodes' latest statuses (``None``: none yet)."""

    plant: dict[str, Any] | None
    ecu: dict[str, Any] | None

    @classmethod
    def read(cls, folder: str | Path) -> Progress:
        folder = Path(folder)
        return cls(read_status(folder / "plant.status.json"), read_status(folder / "ecu.status.json"))

    @property
    def sim_s(self) -> float:
        """Simulated seconds the plant has run."""
        return float(self.plant["sim_time_s"]) if self.plant else 0.0

    @property
    def total_s(self) -> float | None:
        """Simulated seconds the run is for (None before the plant's first status)."""
        return float(self.plant["duration_s"]) if self.plant else None

    @property
    def real_time_factor(self) -> float | None:
        """Simulated seconds per wall second since the plant's loop began (None: too early)."""
        if not self.plant or not self.plant.get("since_s"):
            return None
        return self.sim_s / float(self.plant["since_s"])


class StatusWatcher:
    """Calls ``callback(Progress)`` every ``interval_s`` from its own thread while a run goes, and
    once more at :meth:`close` (the final statuses). An exception in the callback stops the
    watching and is raised by :meth:`close`."""

    def __init__(self, folder: str | Path, callback: Callable[[Progress], None], interval_s: float = POLL_S) -> None:
        self.folder = Path(folder)
        self.callback = callback
        self.interval_s = interval_s
        self._stop = StopFlag()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop, name="status-watcher", daemon=True)

    def start(self) -> StatusWatcher:
        self._thread.start()
        return self

    def _loop(self) -> None:
        try:
            while not self._stop.wait(self.interval_s):
                self.callback(Progress.read(self.folder))
        except BaseException as exc:  # raised by close()
            self._error = exc

    def close(self, final: bool = True) -> None:
        """Stop watching; with ``final``, show the last statuses and raise what the callback hit."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        if not final:
            return
        if self._error is not None:
            raise self._error
        self.callback(Progress.read(self.folder))


def _signed(values: list[float], digits: int) -> str:
    return "/".join(f"{v:+.{digits}f}" for v in values)


def _us(value: Any) -> str:
    return "-" if value is None else f"{float(value):.0f}"


class LiveLine:
    """The ``--live`` line of a run from its :class:`Progress` snapshots; keeps the last
    estimator error of a matching pair of statuses (see the module's text)."""

    def __init__(self) -> None:
        self.error: list[float] | None = None

    def estimator_error(self, progress: Progress) -> list[float] | None:
        """ECU estimate minus plant truth, m/s (:data:`STATES`), from statuses of one slot; else the
        last such."""
        p, e = progress.plant, progress.ecu
        if p and e and p.get("slot") == e.get("slot") and "estimate" in e and "truth" in p:
            self.error = [float(e["estimate"][n]) - float(p["truth"][n]) for n in STATES]
        return self.error

    def line(self, progress: Progress) -> str:
        """One line: simulated time, ECU mode and faults, forces (N), estimator error (m/s),
        lateness p99 of the plant and the ECU (us, real-time mode; '-' in lock-step)."""
        p, e = progress.plant, progress.ecu
        total = progress.total_s
        parts = [f"t {progress.sim_s:6.2f}/{total:g} s" if total is not None else "t -"]
        if e and "mode" in e:
            parts.append(e["mode"])
            parts.append(f"faults {'|'.join(e['faults']) or '-'}")
            parts.append(f"F {_signed(e['force_N'], 0)} N")
        else:
            parts.append("ECU -")
        err = self.estimator_error(progress)
        if err is not None:
            parts.append(f"est-truth body {_signed(err[:2], 3)} wheel {_signed(err[2:], 3)} m/s")
        parts.append(f"late p99 {_us(p and p.get('lateness_p99_us'))}/{_us(e and e.get('lateness_p99_us'))} us")
        rejected = (p or {}).get("rejected", 0) + (e or {}).get("rejected", 0)
        if rejected:
            parts.append(f"rejected {rejected}")
        return "  ".join(parts)
