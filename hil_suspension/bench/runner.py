"""Runs a scenario: the plant and the ECU over CAN, recorded, stopped, reported.

By default both nodes run as separate processes on socketcan ``vcan0``, each given its
configuration as one file (``plant.json``, ``ecu.json`` in the run's folder). With no bus
named and no usable ``vcan0`` on this host, it says so in one line and falls back: a
real-time run to the same separate processes over ``hil-local`` (:mod:`runtime.localbus`,
AF_UNIX stream sockets), a lock-step run to both nodes in this process over python-can's
``virtual`` interface, with the configuration objects themselves (results real, timings not
representative). A bus named explicitly that is not there is an error, never a silent fallback.

The report (:class:`~hil_suspension.bench.report.RunReport`): vehicle metrics over CAN beside
the same scenario simulated offline with ideal state feedback; the estimator's error against
the plant's truth and its consistency (NIS); timing (loop lateness, overruns,
sensor-to-actuator latency); frames rejected and saturated; the recorder's frames and drops.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import threading
import uuid
from collections.abc import Callable
from pathlib import Path

from hil_suspension.canlog.plot import plot_run
from hil_suspension.canlog.record import BackgroundRecorder, SimulatedStamps
from hil_suspension.dbc import Contract
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.dbc.secoc import generate_key_file
from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import one_line
from hil_suspension.ecu.config import EcuConfig
from hil_suspension.ecu.diag.summary import run_section
from hil_suspension.ecu.node import EcuNode
from hil_suspension.plant.config import PlantConfig
from hil_suspension.plant.node import PlantNode
from hil_suspension.runtime import BusConfig, StopFlag, socketcan_available
from hil_suspension.runtime.bus import LOCAL_INTERFACE
from hil_suspension.runtime.canbits import bus_load_report
from hil_suspension.runtime.coop import FollowerFailed, run_lockstep
from hil_suspension.runtime.cli import write_node_file
from hil_suspension.runtime.process import POLL_S, NodeProcess, NodeProcessError, Stall, preload

from .live import Progress, StatusWatcher
from .report import RunReport, build_report
from .scenario import RunSettings, Scenario

#: seconds without progress (no CPU time used by a starting node, no frame on the bus) before a run is stopped
STALL_S = 120.0

#: seconds between two looks for a real-time node's ready file (the ECU is held from its own until the plant's)
POLL_RT_S = 0.0005

# the nodes are forked from a server that has imported them once (runtime.process), with what they
# import only when built (filterpy, for the ECU's estimator) and the hil-local bus: in real time the ECU
# sends from its start, and each frame it sends before the plant listens moves its SecOC freshness on
# (8 bits on the wire: the plant follows at most 255 lost frames), so the plant must start quickly
preload("hil_suspension.plant.__main__", "hil_suspension.ecu.__main__", "hil_suspension.ecu.kalman",
        "hil_suspension.runtime.localbus")


class RunError(HilError, RuntimeError):
    """A node process failed or the run could not complete."""


class RunStopped(RunError):
    """The run was stopped (SIGTERM, SIGINT) before the plant's first step: nothing to report.

    Attributes
    ----------
    reason
        The stop flag's reason, e.g. ``'SIGTERM'``.
    """

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


def _virtual(cfg: BusConfig, interface: str = "virtual") -> BusConfig:
    return BusConfig(interface, f"hil-{uuid.uuid4().hex[:8]}", emulate_bitrate=cfg.emulate_bitrate)


def choose_bus(run: RunSettings, notes: list[str] | None = None, *,
               realtime: bool = False) -> tuple[BusConfig, bool]:
    """The bus to run on, and whether both nodes run in this process.

    With no bus named and no usable vcan0 it falls back: a ``realtime`` run to separate node
    processes over ``hil-local`` (:mod:`runtime.localbus`, a fresh channel; one process would
    put both nodes on one GIL), a lock-step run to this process over ``virtual`` (the cooperative
    scheduler, faster than processes). Falling back adds a one-line note to ``notes``, for the
    caller to show once the whole run has been checked; with ``notes`` None it is printed to
    stderr at once."""
    cfg = BusConfig.from_args(run)
    if run.in_process:
        if cfg.explicit and cfg.interface != "virtual":
            raise RunError("--in-process runs over the 'virtual' interface; drop -i/-c or use -i virtual")
        return _virtual(cfg), True
    if cfg.interface == "socketcan":
        ok, why = socketcan_available(cfg.channel)
        if not ok:
            if cfg.explicit:
                raise RunError(why)
            note = f"note: {why}; " + ("running the nodes as processes over hil-local" if realtime
                                       else "running in-process")
            if notes is None:
                print(note, file=sys.stderr)
            else:
                notes.append(note)
            return (_virtual(cfg, LOCAL_INTERFACE), False) if realtime else (_virtual(cfg), True)
    if cfg.interface == "virtual":
        return cfg, True  # a virtual bus only exists inside one process
    return cfg, False


def _as_run_error(node: str, exc: BaseException) -> RunError:
    """A node's failure as one line naming the node: ``ECU: control law ... returned 3 values``
    (an error not of ours, a bug, also names its type)."""
    text = one_line(exc) if isinstance(exc, (HilError, OSError)) else f"{type(exc).__name__}: {one_line(exc)}"
    return RunError(f"{node}: {text}")


#: how an in-process run steps its nodes: one thread for both (lock-step only), or a thread each
SCHEDULERS = ("cooperative", "threads")


def cooperative(pcfg: PlantConfig, ecfg: EcuConfig, bus: BusConfig, scheduler: str = "cooperative") -> bool:
    """Whether an in-process run of these nodes is stepped by the cooperative scheduler: asked
    for, both nodes in lock-step (real time needs each node on its own clock) and no emulated bit
    rate (its bus holds each frame for its transmission time, as each node's own thread sees it)."""
    if scheduler not in SCHEDULERS:
        raise RunError(f"unknown scheduler {scheduler!r}; choose from {', '.join(SCHEDULERS)}")
    return (scheduler == "cooperative" and pcfg.mode == "lockstep" and ecfg.mode == "lockstep"
            and not bus.emulate_bitrate)


def _run_cooperative(ecu: EcuNode, plant: PlantNode, stop: StopFlag,
                     after_step: tuple[Callable[[], object], ...]) -> None:
    """Both lock-step nodes stepped from this thread (:func:`runtime.coop.run_lockstep`)."""
    try:
        with ecu, plant, ecu.serving() as ecu_bus, plant.serving() as plant_bus:
            run_lockstep(plant, plant_bus, [(ecu_bus, ecu.take_lockstep_frame)], stop, after_step)
    except FollowerFailed as failed:  # the ECU's take_lockstep_frame raised
        cause = failed.__cause__ if failed.__cause__ is not None else failed
        raise _as_run_error("ECU", cause) from cause
    except Exception as exc:
        raise _as_run_error("plant", exc) from exc


def run_in_process(pcfg: PlantConfig, ecfg: EcuConfig, bus: BusConfig, stop: StopFlag | None = None,
                   nodes: tuple[EcuNode, PlantNode] | None = None, *, scheduler: str = "cooperative",
                   after_step: tuple[Callable[[], object], ...] = ()) -> None:
    """Both nodes in this process until the plant is done or ``stop``: in lock-step stepped by one
    thread (``scheduler="cooperative"``, the default, :mod:`runtime.coop`: the same frames in
    the same order for each node as with threads, so the same results bit for bit, several times
    faster), else the ECU in a thread of its own (``"threads"``, and always in real time).

    ``nodes``: the two nodes already built (:func:`build_nodes`), else they are built here.
    ``after_step``: called once per step by the cooperative scheduler (a recorder's pump). A node
    that fails stops the other and is raised as a :class:`RunError` naming it (the ECU failing
    at a step ends the plant's wait for that step's answer at once)."""
    ecu, plant = nodes if nodes is not None else build_nodes(pcfg, ecfg, bus)
    stop = stop if stop is not None else StopFlag()
    if cooperative(pcfg, ecfg, bus, scheduler):
        _run_cooperative(ecu, plant, stop, after_step)
        return
    stop_ecu, stop_plant = StopFlag(), StopFlag()
    errors: list[BaseException] = []
    ready = threading.Event()

    def serve() -> None:
        try:
            with ecu:
                ecu.run(stop_ecu, ready=ready.set)
        except BaseException as exc:  # re-raised on the caller below
            errors.append(exc)
            stop_plant.set("the ECU failed")
            ready.set()

    def relay() -> None:  # the caller's stop (a signal) stops the plant too
        while not stop_plant.wait(0.05):
            if stop:
                stop_plant.set(stop.reason or "requested")

    thread = threading.Thread(target=serve, name="ecu", daemon=True)
    watcher = threading.Thread(target=relay, name="stop-relay", daemon=True)
    try:
        thread.start()
        ready.wait(10.0)
        if errors:
            raise _as_run_error("ECU", errors[0]) from errors[0]
        watcher.start()
        try:
            with plant:
                plant.run(stop_plant)
        except Exception as exc:
            if errors:  # the plant's error (its wait for an answer) follows from the ECU's
                raise _as_run_error("ECU", errors[0]) from errors[0]
            raise _as_run_error("plant", exc) from exc
    finally:
        stop_ecu.set()
        stop_plant.set("done")
        thread.join(10.0)
        if watcher.is_alive():
            watcher.join(1.0)
    if errors:
        raise _as_run_error("ECU", errors[0]) from errors[0]


def build_nodes(pcfg: PlantConfig, ecfg: EcuConfig, bus: BusConfig) -> tuple[EcuNode, PlantNode]:
    """The two nodes of an in-process run, built (a bad law, DBC or road fails here, as the
    configuration error it is) but not started."""
    return EcuNode(ecfg, bus), PlantNode(pcfg, bus)


def node_failure(name: str, status: int | None, output: Path) -> RunError:
    """A node process that exited with ``status``, as one line with the cause it printed last
    (its ``error: ...`` line, or the last line of a traceback) from its ``output`` file."""
    last = ""
    try:
        lines = [line.strip() for line in output.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        lines = []
    for line in reversed(lines):
        for prefix in ("error: hil plant: ", "error: hil ecu: ", "hil plant: error: ", "hil ecu: error: "):
            if line.startswith(prefix):  # the node's own one-line error (runtime.cli), or argparse's
                last = line[len(prefix):]
                break
        if last:
            break
    else:
        last = lines[-1] if lines else ""
    if last:
        return RunError(f"{name}: {last}")
    return RunError(f"{name} process exited with status {status} (no output; see {output})")


def run_processes(pcfg: PlantConfig, ecfg: EcuConfig, bus: BusConfig, out: Path,
                  recorder: BackgroundRecorder, stop: StopFlag | None = None) -> None:
    """The ECU, then the plant, each its own OS process (forked from the preloaded server of
    :mod:`runtime.process`), until the plant is done or ``stop`` (then both are stopped
    cleanly: they write their results).

    No fixed time limit: a node is waited for as long as it makes progress (CPU time while it
    starts, frames on the bus while it runs); ``STALL_S`` seconds of neither is an error. Each
    node's output goes to ``plant.stderr`` / ``ecu.stderr`` in ``out``; a node that fails is one
    line with the cause it printed (:func:`node_failure`).
    """
    stop = stop if stop is not None else StopFlag()
    ready, plant_ready = out / "run.ready", out / "plant.ready"
    ecu_file = write_node_file(out / "ecu.json", ecfg, bus)
    plant_file = write_node_file(out / "plant.json", pcfg, bus)
    ecu_err, plant_err = out / "ecu.stderr", out / "plant.stderr"
    ecu = NodeProcess("hil_suspension.ecu.__main__", ["--config", str(ecu_file), "--ready-file", str(ready)],
                      ready_file=ready, stderr=ecu_err)
    # in real time each node runs on its own clock from its start, and what the ECU sends before the plant
    # listens is lost while its SecOC freshness moves on (8 bits on the wire: the plant follows at most 255
    # lost frames; a plant slow to start would refuse every command): the ECU is held (SIGSTOP) from the
    # moment it listens until the plant listens too (both ready files looked for every POLL_RT_S)
    gate = pcfg.mode == "realtime"
    plant = NodeProcess("hil_suspension.plant.__main__",
                        ["--config", str(plant_file)] + (["--ready-file", str(plant_ready)] if gate else []),
                        ready_file=plant_ready if gate else None, stderr=plant_err)
    poll = POLL_RT_S if gate else POLL_S
    status: int | None = None
    try:
        ecu.start()
        try:
            ecu.wait_ready(stall_s=STALL_S, poll_s=poll)
        except NodeProcessError as exc:
            if ecu.returncode not in (None, 0):
                raise node_failure("ECU", ecu.returncode, ecu_err) from None
            raise RunError(str(exc).replace("ecu process", "ECU process")) from None
        if gate:
            ecu.pause()
        if stop:
            return
        plant.start()
        if gate:
            try:
                plant.wait_ready(stall_s=STALL_S, poll_s=poll)
            except NodeProcessError:
                pass  # the plant's exit is reported below
            finally:
                ecu.resume()
        frames, stall = recorder.frames, Stall(STALL_S)
        while plant.wait(0.1) is None:
            if stop:
                break
            moved = recorder.frames != frames or plant.used_cpu()
            frames = recorder.frames
            if stall.check(moved):
                raise RunError(f"the run made no progress for {STALL_S:g} s (no frame on the bus, no CPU time "
                               f"used by the plant); stopped")
            if not ecu.alive():
                raise node_failure("ECU", ecu.returncode, ecu_err)
        if stop:
            plant.stop()
        if plant.returncode != 0:
            if not ecu.alive() and ecu.returncode not in (0, -15):
                raise node_failure("ECU", ecu.returncode, ecu_err)  # the plant's timeout follows from it
            raise node_failure("plant", plant.returncode, plant_err)
    finally:
        plant.stop()
        status = ecu.stop()
    if status not in (0, -15):
        raise node_failure("ECU", status, ecu_err)


def contract_of(scenario: Scenario) -> Contract:
    """The contract a scenario runs: its DBC, the packaged secured one, or the plain one (``--no-secoc``).

    A signal with a scale of 0 is refused here, before a node starts (no value could be encoded
    or decoded: the nodes would fail at their first frame)."""
    if scenario.run.no_secoc and scenario.plant.dbc is None:
        return Contract.load_plain()
    contract = Contract.load(scenario.plant.dbc)
    if scenario.run.no_secoc and contract.secured:
        raise RunError(f"--no-secoc runs a plain contract, but the DBC {scenario.plant.dbc} is secured (SecOC)")
    for name in contract.message_names:
        for sig in contract.message(name).signals:
            if not sig.scale:
                raise RunError(f"DBC {contract.source}: signal {sig.name} of {name} has a scale of 0, "
                               f"so no value can be sent in it; give it its resolution (the factor in (factor,offset))")
    return contract


def secure(scenario: Scenario, out: Path, contract: Contract) -> tuple[PlantConfig, EcuConfig]:
    """The two nodes' configurations with the run's contract (:func:`contract_of`) and key: a
    secured contract without a key file gets a fresh key in the run folder (mode 0600; never in the
    log or the report), its freshness values beside it."""
    pcfg, ecfg = scenario.plant, scenario.ecu
    if scenario.run.no_secoc and pcfg.dbc is None:
        plain = str(packaged_dbc(PLAIN_DBC))
        return dataclasses.replace(pcfg, dbc=plain), dataclasses.replace(ecfg, dbc=plain)
    if not contract.secured or pcfg.secoc_key is not None:
        return pcfg, ecfg
    key = out / "secoc.key"
    for old in (key, *out.glob("secoc.key.*.fv")):
        old.unlink(missing_ok=True)  # a fresh key for a fresh run: no freshness to carry over
    generate_key_file(key)
    return dataclasses.replace(pcfg, secoc_key=str(key)), dataclasses.replace(ecfg, secoc_key=str(key))


def secoc_section(contract: Contract, key: str | None, rep: dict) -> dict:
    """What authenticated the run's frames (never the key itself: its file) and what SecOC refused."""
    layouts = {n: lay for n in contract.message_names if (lay := contract.secoc(n)) is not None}
    refused = {}
    for node in ("plant", "ecu"):
        refused[node] = {k: v for k, v in (rep[node].get("rejected") or {}).items() if k.startswith("secoc_")}
    if not layouts:
        return {"secured": False, "contract": contract.source}
    first = next(iter(layouts.values()))
    return {"secured": True, "contract": contract.source, "key_file": key, "messages": sorted(layouts),
            "mac_bits": first.profile.mac_bits, "freshness_bits": first.profile.fv_bits, "refused": refused}


#: files of an earlier run in the same folder that this run replaces (a stale one would mislead)
_REPLACED = ("plant.npz", "ecu.npz", "response.png", "plant.status.json", "ecu.status.json", "plant.stderr",
             "ecu.stderr", "report.json")


def execute(scenario: Scenario, *, stop: StopFlag | None = None, watch: Callable[[Progress], None] | None = None,
            png: bool = False, scheduler: str = "cooperative") -> RunReport:
    """Run ``scenario``; write the log, the nodes' results, the response picture (``png``) and
    ``report.json`` to its ``out`` folder, and return the report.

    ``stop`` (set by the caller's signal handlers, :func:`runtime.install_signal_handlers`) ends
    the run early and cleanly: the nodes write what they ran and the report says it was stopped
    (:attr:`RunReport.stopped`). ``watch`` is called a few times a second from another thread with
    the nodes' latest status (:class:`~hil_suspension.bench.live.Progress`), and once at the end.
    A note for the user (the fallback to the in-process bus) goes to stderr only once the run's
    contract, bus load and nodes have been checked. ``scheduler``: how an in-process run steps its
    nodes (:func:`run_in_process`); on separate processes it has no effect."""
    run = scenario.run
    stop = stop if stop is not None else StopFlag()
    notes: list[str] = []
    bus, in_process = choose_bus(run, notes, realtime="realtime" in (scenario.plant.mode, scenario.ecu.mode))
    contract = contract_of(scenario)
    data_rate = contract.bitrates()[1]
    if data_rate:  # the CAN FD data phase's rate is the DBC's (BaudRateCANFD)
        bus = dataclasses.replace(bus, emulate_data_bitrate=data_rate)
    bus_load = bus_load_report(contract, bus.emulate_bitrate,  # refuses a schedule that does not fit
                               data_bitrate=bus.emulate_data_bitrate)
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    for f in _REPLACED:
        (out / f).unlink(missing_ok=True)
    pcfg, ecfg = secure(scenario, out, contract)
    pcfg = dataclasses.replace(pcfg, result=str(out / "plant.npz"))
    ecfg = dataclasses.replace(ecfg, result=str(out / "ecu.npz"))
    nodes = build_nodes(pcfg, ecfg, bus) if in_process else None
    for note in notes:
        print(note, file=sys.stderr)
    stamps = SimulatedStamps.for_contract(contract) if pcfg.mode == "lockstep" else None
    coop = in_process and cooperative(pcfg, ecfg, bus, scheduler)
    # stepped with the nodes, once per step, by the cooperative scheduler; else its own thread
    recorder = BackgroundRecorder(bus, out / "run.log", STALL_S, stamps=stamps, threaded=not coop)
    watcher = StatusWatcher(out, watch) if watch is not None else None
    try:
        if watcher is not None:
            watcher.start()
        if in_process:
            run_in_process(pcfg, ecfg, bus, stop, nodes, scheduler=scheduler, after_step=(recorder.pump,))
        else:
            run_processes(pcfg, ecfg, bus, out, recorder, stop)
    except BaseException:
        if watcher is not None:
            watcher.close(final=False)
        try:
            recorder.close()
        except HilError:
            pass  # the run's own error is the one to report; the log keeps what was recorded
        raise
    if watcher is not None:
        watcher.close()
    recorded = recorder.close()
    if stop and not (out / "plant.npz").exists():
        raise RunStopped(f"stopped by {stop.reason} before the plant's first step: nothing to report "
                         f"(the log is {out / 'run.log'})", stop.reason or "requested")
    rep = build_report(pcfg, ecfg, out, bus, in_process)
    rep["recorder"] = recorded
    rep["bus_load"] = bus_load
    rep["secoc"] = secoc_section(contract, pcfg.secoc_key, rep)
    rep["diag"] = run_section(out / "ecu.npz")  # the fault memory at the ECU's shutdown, the gain writes
    if stop:
        rep["stopped"] = {"reason": stop.reason, "after_s": rep["scenario"]["duration_s"], "of_s": pcfg.duration}
    rep["node_output"] = [str(f) for f in (out / "plant.stderr", out / "ecu.stderr")
                          if f.exists() and f.stat().st_size]
    rep["png"] = None
    (out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    if png:
        picture(out, rep)
        (out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    return RunReport(rep, out)


def picture(out: Path, rep: dict) -> None:
    """The response plot (``plot_run``) into ``out/response.png``, named in ``rep["png"]``; a run
    with no step, or a plot that fails, says why in ``rep["png_error"]`` (the report stands)."""
    if not rep["plant"]["steps"]:
        rep["png"], rep["png_error"] = None, "no steps run"
        return
    try:
        rep["png"] = str(plot_run(out).path)
    except (HilError, OSError, ValueError) as exc:
        rep["png"], rep["png_error"] = None, one_line(exc)
