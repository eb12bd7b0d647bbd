"""The latency benchmark's driver, over python-can's virtual bus (mechanics, not timing)."""

from __future__ import annotations

import json
import sys
import threading
import uuid
from pathlib import Path

import can
import pytest

from hil_suspension.dbc import Codec, Contract
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.dbc.guard import SecOcGuard
from hil_suspension.ecu.node import EcuConfig, EcuNode
from hil_suspension.runtime import BusConfig, StopFlag
from hil_suspension.bench import vm
from hil_suspension.benchmarks.latency import LatencyBenchError, bench_latency, measure, sensor_frames


@pytest.fixture
def channel():
    return f"lat-{uuid.uuid4().hex[:8]}"


def test_sensor_frames_have_consecutive_counters_and_decode():
    codec = Codec(Contract.load())
    pairs = sensor_frames(codec, 20)
    for k, (front, rear) in enumerate(pairs):
        f, r = codec.decode(front), codec.decode(rear)
        assert f.crc_ok and r.crc_ok and f.frame.counter == r.frame.counter == k & 0xF


def test_measure_against_an_echo_counts_every_answer_and_every_loss(channel):
    contract = Contract.load()
    trigger, answer = contract.frame_id("SENS_REAR"), contract.frame_id("ACT_CMD")
    pairs = sensor_frames(Codec(contract), 20)
    stop, ready = threading.Event(), threading.Event()
    seen = []

    def echo():
        with can.Bus(interface="virtual", channel=channel) as bus:
            ready.set()
            while not stop.is_set():
                msg = bus.recv(timeout=0.01)
                if msg is not None and msg.arbitration_id == trigger:
                    seen.append(msg)
                    if len(seen) % 10 != 0:  # every 10th request is left unanswered
                        bus.send(can.Message(arbitration_id=answer, data=bytes(6), is_extended_id=False))

    driver = can.Bus(interface="virtual", channel=channel)
    t = threading.Thread(target=echo)
    t.start()
    assert ready.wait(10)
    try:
        ns, lost = measure(driver, pairs, answer, period_ns=0, timeout_s=1.0)
    finally:
        stop.set()
        t.join()
        driver.shutdown()
    assert len(seen) == 20
    assert lost == 2 and len(ns) == 18 and (ns > 0).all()


@pytest.mark.parametrize("secured", [False, True], ids=["plain", "secured"])
def test_measure_against_the_real_ecu_node(channel, secured, secoc_key):
    # plain: the classical contract, frames as encoded; secured (the default contract): the ECU has
    # the pair's key and the driver signs each pair as the plant would (its own freshness store)
    contract = Contract.load() if secured else Contract.load_plain()
    codec = Codec(contract)
    pairs = sensor_frames(codec, 40)
    if secured:
        plant = SecOcGuard(contract, "PLANT", secoc_key)
        pairs = [(plant.sign(front), plant.sign(rear)) for front, rear in pairs]
        assert all(m.is_fd and len(m.data) == 12 for pair in pairs for m in pair)
    config = EcuConfig(secoc_key=secoc_key) if secured else EcuConfig(dbc=str(packaged_dbc(PLAIN_DBC)))
    node = EcuNode(config, BusConfig("virtual", channel))
    stop, ready = StopFlag(), threading.Event()
    t = threading.Thread(target=lambda: node.run(stop, ready=ready.set))
    driver = can.Bus(interface="virtual", channel=channel)
    try:
        with node:
            t.start()
            assert ready.wait(30)
            ns, lost = measure(driver, pairs, contract.frame_id("ACT_CMD"), period_ns=0)
            stop.set()
            t.join(10)
    finally:
        driver.shutdown()
    assert lost == 0 and len(ns) == 40
    assert node.core.updates == 40  # every pair became one Kalman update and one command
    assert not any(reason.startswith("secoc_") for reason in node.core.rejected)


def test_in_the_vm_it_reruns_itself_and_reads_the_report_back(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    calls = []

    def fake_run_in_vm(command, interfaces, workdir=None, **kwargs):
        calls.append((command, interfaces, workdir))
        (workdir / "out" / "vm").mkdir(parents=True)  # run_in_vm's scratch folder
        out = Path(command[command.index("--json-out") + 1])
        out.write_text(json.dumps({"pass": True, "lines": ["printed in the VM"]}))
        return 0

    monkeypatch.setattr(vm, "run_in_vm", fake_run_in_vm)
    report, lines = bench_latency(samples=10, warmup=1, ecu_requests=20, period_us=500, channel="vcan2", vm=True)
    ((command, interfaces, workdir),) = calls
    result = tmp_path / "out" / "bench" / "latency.json"
    assert command == [str(Path(sys.executable).with_name("hil")), "bench", "latency", "--samples", "10",
                       "--ecu-requests", "20", "--warmup", "1", "--period-us", "500", "-c", "vcan2",
                       "--json-out", str(result)]
    assert interfaces == ["vcan2"] and workdir == result.parent
    assert report == {"pass": True} and lines == [f"(measured inside the VM, printed above; the report is in {result})"]
    assert not (result.parent / "out").exists()

    monkeypatch.setattr(vm, "run_in_vm", lambda *a, **kw: 3)
    with pytest.raises(LatencyBenchError, match=r"failed inside the VM \(status 3\)"):
        bench_latency(vm=True)
