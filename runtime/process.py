"""A node as its own OS process, started in milliseconds from a preloaded fork server.

Starting a Python process that imports numpy, scipy, python-can and cantools costs about a
second on a host and 10 s or more in an emulated VM. :class:`NodeProcess` starts a node
(``plant``, ``ecu``, ``hil log``, ...) from :mod:`multiprocessing`'s *forkserver*: one
server process imports the node modules once (:func:`preload`), and every node is then a
fresh fork of it. Each node is still a separate OS process with its own sockets, signal
handlers, scheduling and exit status, exactly as one started with ``python -m hil_suspension.ecu``; only
the imports are shared. The server is never the parent itself, so no thread of the caller
(a recorder, pytest's) is forked. Each node gets the caller's environment, working folder
and ``sys.path`` as they are when it starts, as a new process would.

The life cycle (start, wait until ready, stop with SIGTERM and then SIGKILL, exit status) is
the same for every caller: ``hil run``, the benchmarks and the tests.

>>> NodeProcess("hil_suspension.ecu.__main__", ["--help"]).name
'ecu'
"""

from __future__ import annotations

import importlib
import io
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable
from multiprocessing import context as mp_context
from multiprocessing import forkserver, popen_forkserver, spawn, util
from pathlib import Path
from typing import Any

from .errors import RuntimeConfigError

__all__ = ["NodeProcess", "NodeProcessError", "Stall", "preload", "start_server"]

#: seconds between two looks at a starting or running process
POLL_S = 0.02

_PRELOAD: list[str] = []
_CONTEXT: Any = None


class NodeProcessError(RuntimeConfigError):
    """A node process died before it was ready, or would not start."""


def preload(*modules: str) -> None:
    """Modules the fork server imports once, before it forks the first node.

    Call it before the first :meth:`NodeProcess.start` of this process; once the server runs,
    a module not preloaded is imported by each node itself (correct, only slower).
    """
    for m in modules:
        if m not in _PRELOAD:
            _PRELOAD.append(m)


class Stall:
    """How a wait on a slow machine gives up: only after ``stall_s`` seconds without progress.

    >>> t = [0.0]
    >>> stall = Stall(10.0, clock=lambda: t[0])
    >>> t[0] = 9.0; stall.check(moved=False)
    False
    >>> t[0] = 15.0; stall.check(moved=True)      # progress: the 10 s count again from here
    False
    >>> t[0] = 25.5; stall.check(moved=False)
    True
    """

    __slots__ = ("stall_s", "_clock", "_last")

    def __init__(self, stall_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.stall_s = stall_s
        self._clock = clock
        self._last = clock()

    def check(self, moved: bool) -> bool:
        """Note whether there was progress since the last look; whether the wait has stalled."""
        now = self._clock()
        if moved:
            self._last = now
            return False
        return now - self._last > self.stall_s


def start_server() -> None:
    """Start the fork server now (it imports the preloaded modules while the caller goes on),
    rather than at the first :meth:`NodeProcess.start`."""
    _context()
    forkserver.ensure_running()


def _context() -> Any:
    global _CONTEXT
    if _CONTEXT is None:
        _CONTEXT = multiprocessing.get_context("forkserver")
    _CONTEXT.set_forkserver_preload(list(_PRELOAD))
    return _CONTEXT


class _Popen(popen_forkserver.Popen):
    """multiprocessing's forkserver launch (``popen_forkserver.Popen._launch``) without the two
    keys that ask the child to import the caller's main module.

    multiprocessing re-imports (re-runs) the parent's ``__main__`` in every child it starts
    that way, so a script that starts nodes at its top level would need an
    ``if __name__ == "__main__":`` guard, and would run twice. A node needs nothing from the
    caller's main module: it gets a module name, a function name and plain data.
    """

    def _launch(self, process_obj: Any) -> None:
        # the caller's fds 1 and 2 as they are now (the server's are the ones it started with):
        # the first two inherited fds of the child, see _entry
        self.duplicate_for_child(1)
        self.duplicate_for_child(2)
        prep_data = spawn.get_preparation_data(process_obj._name)
        prep_data.pop("init_main_from_name", None)
        prep_data.pop("init_main_from_path", None)
        buf = io.BytesIO()
        mp_context.set_spawning_popen(self)
        try:
            mp_context.reduction.dump(prep_data, buf)
            mp_context.reduction.dump(process_obj, buf)
        finally:
            mp_context.set_spawning_popen(None)
        self.sentinel, w = forkserver.connect_to_new_process(self._fds)
        _parent_w = os.dup(w)
        self.finalizer = util.Finalize(self, util.close_fds, (_parent_w, self.sentinel))
        with open(w, "wb", closefd=True) as f:
            f.write(buf.getbuffer())
        self.pid = forkserver.read_signed(self.sentinel)


class _Process(mp_context.ForkServerProcess):
    @staticmethod
    def _Popen(process_obj: Any) -> _Popen:
        return _Popen(process_obj)


def _entry(module: str, function: str, argv: list[str], stdout: str | None, stderr: str | None,
           env: dict[str, str], cwd: str, path: list[str]) -> None:
    """The node process: the caller's environment, folder and import path as they are now (not
    as they were when the server started), optional redirection of fds 1 and 2, then
    ``module.function(argv)``."""
    _die_with_parent()
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    sys.path[:] = path
    inherited = forkserver.get_inherited_fds() or []
    for fd, caller_fd in zip((1, 2), inherited[:2]):  # the caller's output, as a new process has it
        os.dup2(caller_fd, fd)
    for fd, file in ((1, stdout), (2, stderr)):
        if file is not None:
            if fd == 2 and file == stdout:
                os.dup2(1, 2)  # one file for both: one offset, nothing overwritten
                continue
            target = os.open(file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(target, fd)
            os.close(target)
    main = getattr(importlib.import_module(module), function)
    status = main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(status or 0)


def _die_with_parent() -> None:
    """SIGTERM this process when its parent (the fork server, which exits with the caller) dies,
    so a killed caller leaves no node answering on the bus (Linux ``PR_SET_PDEATHSIG``)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # not Linux: the node outlives a killed caller, as before
        pass


def cpu_ticks(pid: int | None) -> int | None:
    """CPU time (user + system, clock ticks) process ``pid`` has used, from /proc; None if unknown."""
    if pid is None:
        return None
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])
    except (OSError, IndexError, ValueError):
        return None


class NodeProcess:
    """One node program (``module.main(argv) -> int``) as its own OS process.

    Parameters
    ----------
    module
        Importable module with a ``main(argv) -> int`` function, e.g. ``'hil_suspension.ecu.__main__'``.
    function
        Another name for that function (default ``'main'``).
    argv
        Its command line (without the program name).
    ready_file
        A file the node writes once it listens on its bus (the nodes' ``--ready-file``):
        :meth:`wait_ready` waits for it. ``None``: :meth:`wait_ready` returns at once.
    stdout, stderr
        Files the node's output goes to (created, truncated); ``None`` keeps the caller's.
    name
        For messages (default: the module's package, ``'ecu'``).
    """

    def __init__(self, module: str, argv: Iterable[str], ready_file: str | Path | None = None,
                 stdout: str | Path | None = None, stderr: str | Path | None = None, name: str | None = None,
                 function: str = "main") -> None:
        self.module = module
        self.function = function
        self.argv = [str(a) for a in argv]
        self.ready_file = Path(ready_file) if ready_file is not None else None
        self.stdout = str(stdout) if stdout is not None else None
        self.stderr = str(stderr) if stderr is not None else None
        self.name = name or module.split(".")[0]
        self._proc: Any = None
        self._ticks: int | None = None

    # -- life cycle ------------------------------------------------------------------------

    def start(self) -> NodeProcess:
        if self._proc is not None:
            raise NodeProcessError(f"{self.name} process already started")
        if self.ready_file is not None:
            self.ready_file.unlink(missing_ok=True)
        preload(self.module)
        _context()
        proc = _Process(target=_entry, args=(self.module, self.function, self.argv, self.stdout, self.stderr,
                                                       dict(os.environ), os.getcwd(), list(sys.path)),
                                 name=f"hil-{self.name}", daemon=False)
        # multiprocessing refuses children to a daemonic process (a Pool or Dask worker) because they
        # would be orphaned when it is killed; a node dies with its server, which dies with its caller
        config = multiprocessing.current_process()._config
        daemonic = config.get("daemon")
        config["daemon"] = False
        try:
            proc.start()
        finally:
            if daemonic is not None:
                config["daemon"] = daemonic
        self._proc = proc
        return self

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def returncode(self) -> int | None:
        """Exit status (negative: killed by that signal), ``None`` while running."""
        return None if self._proc is None else self._proc.exitcode

    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def used_cpu(self) -> bool:
        """Whether the process used CPU time since the last call (the first call: True)."""
        ticks = cpu_ticks(self.pid)
        moved = ticks is not None and ticks != self._ticks
        self._ticks = ticks
        return moved

    def wait_ready(self, progress: Callable[[], bool] | None = None, stall_s: float = 120.0,
                   poll_s: float = POLL_S) -> None:
        """Wait until the ready file exists (looking every ``poll_s`` seconds).

        Raises :class:`NodeProcessError` when the process exits first, or when ``stall_s``
        seconds pass without the process becoming ready while ``progress()`` reports nothing
        new (default: whether the process used CPU time): a slow start on a busy machine is
        waited for as long as it moves.
        """
        if self.ready_file is None:
            return
        if progress is None:
            progress = self.used_cpu
        stall = Stall(stall_s)
        while not self.ready_file.exists():
            if not self.alive():
                raise NodeProcessError(f"{self.name} process exited with status {self.returncode} before it was ready")
            if stall.check(progress()):
                raise NodeProcessError(f"{self.name} process not ready after {stall_s:g} s without progress")
            time.sleep(poll_s)

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for the exit (at most ``timeout`` s); return the exit status, ``None`` if still running."""
        if self._proc is None:
            raise NodeProcessError(f"{self.name} process was never started")
        self._proc.join(timeout)
        return self._proc.exitcode

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self._proc.pid, sig)

    def terminate(self) -> None:
        self.signal(signal.SIGTERM)

    def pause(self) -> None:
        """Stop the process where it is (SIGSTOP) until :meth:`resume`; :meth:`stop` resumes it first."""
        self.signal(signal.SIGSTOP)

    def resume(self) -> None:
        self.signal(signal.SIGCONT)

    def stop(self, grace_s: float = 30.0) -> int | None:
        """SIGTERM (a node writes its results and exits), then SIGKILL once it has used no CPU
        time for ``grace_s`` seconds (a slow machine's node still writing is waited for); the status."""
        if self._proc is None:
            return None
        if self.alive():
            self.terminate()
            self.resume()  # a paused process takes its SIGTERM only once it runs again
            self.used_cpu()
            stall = Stall(grace_s)
            while self.wait(min(0.5, grace_s)) is None:
                if stall.check(self.used_cpu()):
                    self._proc.kill()
                    self.wait(10.0)
                    break
        if self.ready_file is not None:
            self.ready_file.unlink(missing_ok=True)
        return self._proc.exitcode

    def __enter__(self) -> NodeProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"<NodeProcess {self.name} pid={self.pid} status={self.returncode}>"
