"""Fuzzing the ECU's one ingress: ``EcuCore.on_frame`` and ``cycle()`` interleaved, no bus.

A numpy-generated stream of 200 000 frames per contract (``--fuzz-frames N`` sets the
size, e.g. ``pytest tests/test_fuzz.py --fuzz-frames 1000000 -s`` for the million-frame run;
``-s`` prints the count and the rate): random 11-bit and some 29-bit IDs with the ECU's sensor IDs at a high
share, DLC 0-8, random payloads, remote and error frames, and sensor frames
with a correct E2E CRC (computed here by an independent numpy CRC8H2F) and
mostly consecutive counters, so they pass E2E and reach the range checks.
Every frame must be accounted for by reason, nothing may escape, the estimate
must stay finite and every command inside the DBC force range.  Hypothesis
checks the same properties frame by frame on a small number of examples.

The hand-made payloads are classical CAN frames of the plain contract
(``suspension-plain.dbc``); each test also runs on the secured contract, whose
sensor frames are 12-byte CAN FD frames (the E2E CRC over the 8-byte authentic
PDU, the sample stamp included, then the SecOC trailer): there the stream mixes classical and
FD frames of any FD length. ``EcuCore`` has no SecOC layer (the node verifies
before it), so the trailer bytes are random here.
"""

from __future__ import annotations

import copy
import functools
import time

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil_suspension.dbc import Codec, Contract
from hil_suspension.ecu.core import EcuCore, stuck_counts
from hil_suspension.ecu.estimator import Estimator, SensorNoise
from hil_suspension.ecu.laws import make_law

pytestmark = pytest.mark.timeout(120)

CHUNK = 50_000
CYCLE_EVERY = 10  # one control cycle per 10 frames
#: the lateness of the secured sensor frames' stamps, per control cycle (cycling): mostly timely, some
#: 1-5 steps late, some too late, some from the future
LATENESS = np.random.default_rng(7).choice(np.r_[np.zeros(80, int), 1, 2, 3, 4, 5, 40, 200, -30, -300], 997)
FD_LENGTHS = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64])
SENSOR_NAMES = ("SENS_FRONT", "SENS_REAR", "SENS_HEIGHT")
OTHER_NAMES = ("ACT_CMD", "ECU_STATUS", "PLANT_TRUTH_F", "PLANT_TRUTH_R")


class Wire:
    """What the fuzzer needs of one contract: IDs, DataIDs, frame lengths and the bytes E2E covers."""

    def __init__(self, contract: Contract) -> None:
        self.contract = contract
        self.codec = Codec(contract)
        self.secured = contract.secured
        self.sensor_ids = [contract.frame_id(n) for n in SENSOR_NAMES]
        self.other_ids = [contract.frame_id(n) for n in OTHER_NAMES]
        self.data_ids = {fid: np.array(contract.data_id_list(n), dtype=np.uint8)
                         for fid, n in zip(self.sensor_ids, SENSOR_NAMES)}
        self.length = {contract.frame_id(n): contract.dlc(n) for n in SENSOR_NAMES}
        self.authentic = {contract.frame_id(n): (contract.secoc(n).authentic if contract.secoc(n) else contract.dlc(n))
                          for n in SENSOR_NAMES}
        self.is_fd = {contract.frame_id(n): contract.is_fd(n) for n in SENSOR_NAMES}
        self.width = max(contract.dlc(n) for n in (*SENSOR_NAMES, *OTHER_NAMES))
        self.force_range = contract.signal_range("FORCE_F")
        assert contract.signal_range("FORCE_R") == self.force_range


PLAIN = Wire(Contract.load_plain())
SECURED = Wire(Contract.load())
assert not PLAIN.secured and SECURED.secured
# the sensor frames' authentic PDU carries the 16-bit sample stamp (8 bytes), the height frame's has none (6)
assert set(SECURED.length.values()) == {12} and set(SECURED.authentic.values()) == {8, 6} and all(SECURED.is_fd.values())
WIRES = [pytest.param(PLAIN, id="plain"), pytest.param(SECURED, id="secured")]

# the same on both contracts
SENSOR_IDS = PLAIN.sensor_ids
FORCE_LO, FORCE_HI = PLAIN.force_range
assert SECURED.force_range == (FORCE_LO, FORCE_HI)
assert SECURED.sensor_ids == SENSOR_IDS and SECURED.other_ids == PLAIN.other_ids


def _crc_table() -> np.ndarray:
    """CRC8H2F (poly 0x2F) table, bit by bit."""
    table = np.zeros(256, dtype=np.uint8)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return table


CRC_TABLE = _crc_table()


def profile2_crc(payload: np.ndarray, data_ids: np.ndarray) -> np.ndarray:
    """Row-wise CRC8H2F(init 0xFF, xorout 0xFF) over bytes 1.. of each row, then the row's DataID."""
    crc = np.full(len(payload), 0xFF, dtype=np.uint8)
    for j in range(1, payload.shape[1]):
        crc = CRC_TABLE[crc ^ payload[:, j]]
    return CRC_TABLE[crc ^ data_ids] ^ np.uint8(0xFF)


@functools.cache
def _template(wire: Wire) -> EcuCore:
    return EcuCore(Codec(wire.contract), make_law("skyhook", c_sky=2500.0), Estimator(dt=1e-3),
                   stuck_count=stuck_counts(SensorNoise(), 1e-3), nis_limit=200.0)


def on_wire(core: EcuCore, cmd) -> tuple[float, float]:
    """The command as the plant receives it: encoded (the codec saturates to the DBC range) and decoded."""
    decoded = core.codec.decode(core.codec.encode(cmd))
    assert decoded.crc_ok and decoded.in_range
    return decoded.frame.force_front, decoded.frame.force_rear


def make_core(wire: Wire = PLAIN) -> EcuCore:
    """A fresh ECU as hil run configures it (a copy: building the estimator solves a Riccati equation)."""
    return copy.deepcopy(_template(wire))


@pytest.mark.parametrize("wire", WIRES)
def test_numpy_crc_agrees_with_the_codec(wire: Wire):
    from hil_suspension.dbc import Axle, SensorFrame

    msg = wire.codec.encode(SensorFrame(Axle.FRONT, 3, 1.0, -2.0))
    assert (msg.dlc, bool(msg.is_fd)) == (wire.length[msg.arbitration_id], wire.is_fd[msg.arbitration_id])
    row = np.frombuffer(bytes(msg.data)[:wire.authentic[msg.arbitration_id]], dtype=np.uint8)[None, :]
    assert profile2_crc(row, wire.data_ids[msg.arbitration_id][[3]])[0] == msg.data[0]


def stream(rng: np.random.Generator, n: int, counters: dict[int, int], wire: Wire = PLAIN,
           first: int = 0) -> list[can.Message]:
    """``n`` random frames; ``counters`` carries each sensor ID's running E2E counter across chunks.

    On the plain contract the draws are those of the classical-only stream (the same frames for a
    seed); on the secured one about half the frames are CAN FD frames of any FD length, and the
    valid sensor frames carry a sample stamp (``first``: the index of the chunk's first frame in the
    whole stream)."""
    sensor_ids, other_ids = wire.sensor_ids, wire.other_ids
    kind = rng.random(n)
    ids = np.where(kind < 0.6, rng.choice(sensor_ids, n),
                   np.where(kind < 0.7, rng.choice(other_ids, n), rng.integers(0, 0x800, n)))
    dlc = rng.integers(0, 9, n)
    data = rng.integers(0, 256, (n, wire.width), dtype=np.uint8)
    fd = np.zeros(n, dtype=bool)
    if wire.secured:
        fd = rng.random(n) < 0.5
        dlc = np.where(fd, rng.choice(FD_LENGTHS, n), dlc)
    # a third of the sensor frames: right DLC, E2E-valid CRC, mostly the next counter, random values
    valid = (kind < 0.6) & (rng.random(n) < 1 / 3)
    for fid in sensor_ids:
        rows = np.flatnonzero(valid & (ids == fid))
        if rows.size == 0:
            continue
        nxt = counters[fid] + np.arange(1, rows.size + 1)
        cnt = np.where(rng.random(rows.size) < 0.9, nxt, rng.integers(0, 16, rows.size)) & 0xF
        counters[fid] = int(nxt[-1])
        auth = wire.authentic[fid]
        block = data[rows, :auth]
        block[:, 1] = (block[:, 1] & 0xF0) | cnt
        if auth >= 8:  # the secured sensor frames' 16-bit sample stamp, bytes 6..7 (little-endian)
            # the cycle that takes the frame, less its window's lateness (a front and a rear frame that
            # land in different cycles are no set)
            window = (first + rows) // CYCLE_EVERY
            stamp = (window - LATENESS[window % LATENESS.size]) % 65535
            block[:, 6], block[:, 7] = stamp & 0xFF, stamp >> 8
        block[:, 0] = profile2_crc(block, wire.data_ids[fid][cnt])
        data[rows, :auth] = block
        dlc[rows] = wire.length[fid]
        fd[rows] = wire.is_fd[fid]
    extended = rng.random(n) < 0.02
    remote = rng.random(n) < 0.01
    error = rng.random(n) < 0.005
    ids = np.where(extended, rng.integers(0, 1 << 29, n), ids)
    # an FD length beyond the row: the payload is the row repeated (its content does not matter)
    rows = [row.tobytes() * (1 + d // wire.width) for row, d in zip(data, dlc.tolist())] if wire.secured else data
    return [can.Message(arbitration_id=int(i), is_extended_id=bool(x), is_remote_frame=bool(r), is_error_frame=bool(e),
                        is_fd=bool(f), bitrate_switch=bool(f),
                        dlc=int(d), data=bytes(row[:d]) if not r else b"", check=False)
            for i, x, r, e, f, d, row in zip(ids.tolist(), extended.tolist(), remote.tolist(), error.tolist(),
                                             fd.tolist(), dlc.tolist(), rows)]


@pytest.mark.parametrize("wire", WIRES)
def test_a_stream_of_random_frames_through_the_ingress(capsys, request, wire: Wire):
    n_frames = request.config.getoption("--fuzz-frames")
    core = make_core(wire)
    rng = np.random.default_rng(20261213)
    counters = {fid: 0 for fid in wire.sensor_ids}
    fed = cycles = 0
    worst = 0.0
    build = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    while fed < n_frames:
        tb = time.perf_counter()
        msgs = stream(rng, min(CHUNK, n_frames - fed), counters, wire, fed)
        build += time.perf_counter() - tb
        for i, msg in enumerate(msgs):
            core.on_frame(msg)  # anything escaping fails the test
            if i % CYCLE_EVERY == CYCLE_EVERY - 1:
                cmd = core.cycle().command
                cycles += 1
                if not (np.isfinite(cmd.force_front) and np.isfinite(cmd.force_rear)):
                    pytest.fail(f"non-finite command: {cmd}")
                f, r = on_wire(core, cmd)
                if not (FORCE_LO <= f <= FORCE_HI and FORCE_LO <= r <= FORCE_HI):
                    pytest.fail(f"command outside the DBC force range: {cmd}")
                worst = max(worst, abs(cmd.force_front), abs(cmd.force_rear))
        fed += len(msgs)
        assert np.all(np.isfinite(core.estimator.x)), core.estimator.x
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    accounted = sum(core.accepted.values()) + sum(core.rejected.values())
    assert fed == n_frames and accounted == fed, (accounted, dict(core.accepted), dict(core.rejected))
    assert cycles == n_frames // CYCLE_EVERY == core.cycles
    # the stream reached every layer: E2E-valid sensor frames were used (about 9 % of the stream on
    # either contract; 0.3 % of it complete estimator updates, 0.05 % on the secured one, whose front
    # and rear frames must also carry the same sample stamp), and range checks fired
    assert core.accepted["sensor"] > n_frames // 20 and core.updates > n_frames // (4000 if wire.secured else 1000)
    if wire.secured:  # the stamps reached the late-set paths: applied at their step, and refused
        assert core.late["applied"] > 0 and core.late["too_late"] > 0 and core.late["from_future"] > 0, core.late
    reasons = ["unknown_id", "bad_length", "wrong_crc", "out_of_range", "not_for_ecu"]
    # a classical frame on a secured (FD) message and an FD one on a classical message
    reasons += ["wrong_format"] if wire.secured else []
    for reason in reasons:
        assert core.rejected[reason] > 0, reason
    if not wire.secured:
        assert "wrong_format" not in core.rejected
    with capsys.disabled():
        print(f"\nfuzz ({'secured' if wire.secured else 'plain'}): {fed} frames, {cycles} cycles in {elapsed:.1f} s "
              f"wall, {cpu:.1f} s CPU "
              f"({fed / elapsed:,.0f} frames/s wall, {fed / cpu:,.0f} frames/s CPU; {build:.1f} s wall of it "
              f"building the frames); accepted {dict(core.accepted)}, "
              f"rejected {dict(core.rejected)}; largest demand {worst:.1f} N (on the wire saturated to the DBC range: "
              f"{dict(core.codec.saturated)})")


def _frames(wire: Wire):
    return st.builds(
        lambda fid, ext, remote, fd, data: can.Message(
            arbitration_id=fid, is_extended_id=ext, is_remote_frame=remote and not fd, is_fd=fd, bitrate_switch=fd,
            dlc=len(data), data=b"" if remote and not fd else data, check=False),
        st.one_of(st.sampled_from(wire.sensor_ids + wire.other_ids), st.integers(0, 0x7FF)),
        st.booleans(), st.booleans(), st.booleans(),
        st.one_of(st.binary(max_size=8), st.sampled_from(FD_LENGTHS.tolist()).flatmap(
            lambda n: st.binary(min_size=n, max_size=n))))


@pytest.mark.parametrize("wire", WIRES)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), every=st.integers(1, 5))
def test_any_frames_are_accounted_for_one_by_one(wire: Wire, data, every):
    frames = data.draw(st.lists(_frames(wire), max_size=30), label="frames")
    core = make_core(wire)
    for i, msg in enumerate(frames):
        before = sum(core.accepted.values()) + sum(core.rejected.values())
        assert core.on_frame(msg) in (True, False)
        assert sum(core.accepted.values()) + sum(core.rejected.values()) == before + 1
        if i % every == 0:
            f, r = on_wire(core, core.cycle().command)
            assert FORCE_LO <= f <= FORCE_HI and FORCE_LO <= r <= FORCE_HI
    assert np.all(np.isfinite(core.estimator.x))


@pytest.mark.parametrize("wire", WIRES)
@settings(max_examples=100, deadline=None)
@given(frames=st.lists(st.tuples(st.sampled_from(SENSOR_IDS[:2]), st.integers(0, 15), st.binary(min_size=4, max_size=4),
                                 st.binary(min_size=6, max_size=6)),
                       min_size=1, max_size=40))
def test_e2e_valid_sensor_frames_with_random_values(wire: Wire, frames):
    """Right length and CRC, random counter and values: used, or rejected for E2E sequence or range only.

    On the secured contract the sample stamp (the authentic PDU's last two bytes) is random too, and
    the bytes after the authentic PDU (SecOC trailer) are random: the ECU core does not read them (its
    node's SecOC layer verified them before)."""
    core = make_core(wire)
    for fid, counter, values, trailer in frames:
        stamp = trailer[:2] if wire.authentic[fid] >= 8 else b""
        row = np.frombuffer(bytes([0, counter]) + values + stamp, dtype=np.uint8).copy()[None, :]
        row[0, 0] = profile2_crc(row, wire.data_ids[fid][[counter]])[0]
        payload = row.tobytes() + trailer[len(stamp):len(stamp) + wire.length[fid] - wire.authentic[fid]]
        core.on_frame(can.Message(arbitration_id=fid, is_extended_id=False, dlc=wire.length[fid], data=payload,
                                  is_fd=wire.is_fd[fid], bitrate_switch=wire.is_fd[fid]))
        cmd = core.cycle().command
        assert np.isfinite(cmd.force_front) and np.isfinite(cmd.force_rear)
        f, r = on_wire(core, cmd)
        assert FORCE_LO <= f <= FORCE_HI and FORCE_LO <= r <= FORCE_HI
    assert set(core.rejected) <= {"out_of_range", "repeated", "wrong_sequence", "sync"}, dict(core.rejected)
    assert sum(core.accepted.values()) + sum(core.rejected.values()) == len(frames)
    assert np.all(np.isfinite(core.estimator.x))
