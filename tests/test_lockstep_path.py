"""What the lock-step step's shortcuts must keep (issue 16 part 4): the candump lines python-can's
writer writes, the SecOC guard's signed frames and verdicts against the general path, the plant
core's history views and its divergence check, and the cooperative scheduler naming a follower
that fails."""

from __future__ import annotations

import io

import can
import numpy as np
import pytest
from can.io.canutils import CanutilsLogWriter

from hil_suspension.canlog.candump import write_candump
from hil_suspension.dbc import Axle, Codec, CommandFrame, Contract, SensorFrame, TruthFrame
from hil_suspension.dbc.codec import data_frame
from hil_suspension.dbc.guard import SecOcGuard, check_frame
from hil_suspension.plant.actuator import Actuator
from hil_suspension.plant.core import RECORDED, PlantCore, PlantDivergedError
from hil_suspension.plant.params import HalfCarParams
from hil_suspension.runtime.coop import FollowerFailed, run_lockstep
from hil_suspension.runtime.node import StopFlag
from hil_suspension.runtime.virtual import LocalVirtualBus

_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
           "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")


def _fields(msg: can.Message) -> tuple:
    return tuple(bytes(getattr(msg, f)) if f == "data" else getattr(msg, f) for f in _FIELDS)


def _random_frame(rng: np.random.Generator, ts: float | None) -> can.Message:
    kind = rng.integers(6)
    ext = bool(rng.integers(2)) if kind < 5 else False
    fid = int(rng.integers(1 << 29)) if ext else int(rng.integers(0x800))
    channel = ["hil-1a2b", "vcan0", 0, "1", None][int(rng.integers(5))]
    common = {"timestamp": ts, "arbitration_id": fid, "is_extended_id": ext, "channel": channel,
              "is_rx": bool(rng.integers(2))}
    if kind == 0:
        return can.Message(is_remote_frame=True, dlc=int(rng.integers(9)), **common)
    if kind == 1:
        return can.Message(is_error_frame=True, data=bytes(int(rng.integers(9))), **common)
    if kind in (2, 3):
        return can.Message(is_fd=True, bitrate_switch=bool(rng.integers(2)), error_state_indicator=bool(rng.integers(2)),
                           data=rng.integers(256, size=int(rng.choice([0, 8, 12, 64]))).astype(np.uint8).tobytes(), **common)
    return can.Message(data=rng.integers(256, size=int(rng.integers(9))).astype(np.uint8).tobytes(), **common)


def test_write_candump_writes_python_can_s_lines_for_any_frames():
    """Shared stamps (a step's frames), earlier and missing stamps, numbered, digit and missing channels,
    error, remote, FD frames with every flag: the file is the writer's, character for character."""
    rng = np.random.default_rng(16)
    ts, frames = 1797475419.375730, []
    for _ in range(3000):
        r = rng.random()
        ts = ts + 0.001 if r < 0.3 else ts - 0.002 if r < 0.35 else ts
        frames.append(_random_frame(rng, None if rng.random() < 0.02 else ts))
    ours, theirs = CanutilsLogWriter(io.StringIO(), channel="vcan9"), CanutilsLogWriter(io.StringIO(), channel="vcan9")
    at = 0
    while at < len(frames):
        n = int(rng.integers(1, 200))
        write_candump(ours, frames[at:at + n])
        at += n
    for m in frames:
        theirs.on_message_received(m)
    assert ours.file.getvalue() == theirs.file.getvalue()
    assert ours.file.getvalue().count("\n") == len(frames)


def _guards(tmp_path, node: str) -> tuple[SecOcGuard, SecOcGuard]:
    """Two guards of ``node`` on one key, each with its own freshness store (the same FV sequence)."""
    from hil_suspension.dbc.secoc import generate_key_file

    key = tmp_path / "k.key"
    if not key.exists():
        generate_key_file(key)
    other = tmp_path / "k2.key"
    if not other.exists():
        other.write_bytes(key.read_bytes())
        other.chmod(0o600)
    return SecOcGuard(Contract.load(None), node, key), SecOcGuard(Contract.load(None), node, other)


def _sign_reference(guard: SecOcGuard, msg: can.Message) -> can.Message:
    """The general signing: the frame's bytes with the trailer written into them, as a new data frame."""
    entry = guard._tx.get(msg.arbitration_id)
    if entry is None or msg.is_extended_id:
        return msg
    layout, sender = entry
    if len(msg.data) != layout.length or not msg.is_fd or msg.is_remote_frame:
        return msg
    data = bytearray(msg.data)
    data[layout.authentic:layout.secured_end] = sender.trailer(data[:layout.authentic])
    signed = data_frame(msg.arbitration_id, data, True)
    signed.dlc, signed.bitrate_switch = msg.dlc, msg.bitrate_switch
    return signed


def test_guard_signs_as_the_general_path_and_verifies_as_check_frame(tmp_path):
    codec = Codec()
    plant, plant_ref = _guards(tmp_path, "PLANT")
    ecu, ecu_ref = _guards(tmp_path, "ECU")
    rng = np.random.default_rng(4)
    try:
        sent = []
        for k in range(600):  # through wraps of the 8-bit truncated FV
            frames = [codec.encode(SensorFrame(Axle.FRONT, k & 0xF, float(rng.normal()), 0.5, k)),
                      codec.encode(SensorFrame(Axle.REAR, k & 0xF, 0.25, float(rng.normal()), k)),
                      codec.encode(TruthFrame(Axle.FRONT, 0.1, 0.2, 0.01, 0.002))]
            short = codec.encode(SensorFrame(Axle.REAR, 1, 0.0, 0.0, k))
            short.data = short.data[:8]  # a wrong-DLC fault: sent as it is
            for msg in (*frames, short):
                got, want = plant.sign(msg), _sign_reference(plant_ref, msg)
                assert _fields(got) == _fields(want)
                sent.append(got)
        # what the ECU receives: authentic frames, replays, forged MACs, padding, wrong shapes
        for i, msg in enumerate(sent):
            variants = [msg]
            if i % 7 == 0:
                variants.append(msg)  # replayed
            if i % 11 == 0:
                bad = data_frame(msg.arbitration_id, bytearray(msg.data), True)
                bad.data[-1] ^= 0x01
                variants.append(bad)
            if i % 13 == 0:
                variants += [can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_remote_frame=True),
                             can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(8)),
                             can.Message(arbitration_id=msg.arbitration_id, is_extended_id=True, data=bytes(12),
                                         is_fd=True)]
            for v in variants:
                entry = ecu_ref._rx.get(v.arbitration_id)
                want = None if entry is None or v.is_extended_id else check_frame(*entry, v)
                got = ecu.verify(v)
                assert (got is None) == (want is None or want.name == "OK"), (i, v)
                if got is not None:
                    assert got == f"secoc_{want.name.lower()}"
        assert ecu.rejected and set(ecu.rejected) >= {"secoc_replayed", "secoc_bad_mac", "secoc_bad_length"}
        cmd = ecu.sign(codec.encode(CommandFrame(1, 1, 10.0, -10.0)))
        assert plant.verify(cmd) is None and plant.verify(cmd) == "secoc_replayed"
    finally:
        for g in (plant, plant_ref, ecu, ecu_ref):
            g.close()


def test_plant_history_views_outputs_and_divergence():
    n = 50
    zr = np.zeros((2, n + 1))
    core = PlantCore(HalfCarParams(), zr, 1e-3, Actuator(1000.0, 0.005))
    for k in range(n):
        core.advance((300.0, -200.0))
    assert core.records.shape == (len(RECORDED), n) and core.forces.shape == (2, n)
    out = core.outputs()
    for i, name in enumerate(RECORDED):
        assert out[name].flags.c_contiguous and np.array_equal(out[name], core.records[i])
    assert np.array_equal(core.true_accel(), core._Cs @ core.x + core._Dus @ np.array([300.0, -200.0]))
    unlimited = PlantCore(HalfCarParams(), zr, 1e-3, Actuator(None, 0.0))
    with pytest.raises(PlantDivergedError, match="non-finite at step 0"):
        unlimited.advance((np.inf, 0.0))


class _Driver:
    """A plant-like driver: each step sends one frame and waits for an answer on 0x200."""

    def __init__(self, steps: int) -> None:
        self.k, self.steps = 0, steps

    @property
    def done(self) -> bool:
        return self.k >= self.steps

    def begin_step(self, bus: can.BusABC) -> int:
        bus.send(can.Message(arbitration_id=0x101, data=bytes([self.k]), is_extended_id=False))
        return self.k

    def take_frame(self, msg: can.Message) -> bool:
        return msg.arbitration_id == 0x200

    def end_step(self) -> None:
        self.k += 1


def test_a_failing_follower_is_named_with_its_error():
    plant = LocalVirtualBus(channel="t-coop-fail")
    ecu = LocalVirtualBus(channel="t-coop-fail")

    def take(bus: can.BusABC, msg: can.Message) -> None:
        if msg.data[0] == 3:
            raise ValueError("law returned NaN")
        bus.send(can.Message(arbitration_id=0x200, data=msg.data, is_extended_id=False))

    try:
        driver = _Driver(10)
        with pytest.raises(FollowerFailed) as caught:
            run_lockstep(driver, plant, [(ecu, take)], StopFlag())
        assert caught.value.index == 0 and isinstance(caught.value.__cause__, ValueError) and driver.k == 3
        assert run_lockstep(_Driver(2), plant, [(ecu, lambda b, m: take(b, m) if m.data[0] < 3 else None)],
                            StopFlag()) == 2
    finally:
        plant.shutdown()
        ecu.shutdown()
