"""The codec compiled from the DBC (dbc/compiled.py) against cantools' own codec, and today's ECU cycle
(Python floats) against the former numpy one: identical payloads, values and command frames."""

from __future__ import annotations

import logging
import random

import cantools
import numpy as np
import pytest

from hil_suspension.benchmarks.ecu_reference import NumpyEcuCore
from hil_suspension.dbc import Axle, Codec, Contract, SensorFrame
from hil_suspension.dbc.bindings import REQUIRED_SIGNALS
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.dbc.compiled import compile_checked, compile_message, unsupported_reason
from hil_suspension.ecu.core import EcuCore, stuck_counts
from hil_suspension.ecu.estimator import Estimator, SensorNoise
from hil_suspension.ecu.laws import make_law

DBCS = ("suspension.dbc", PLAIN_DBC)


def _raw_range(s) -> tuple[int, int]:
    return (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)


def _physical(s, rng: random.Random) -> float | int:
    """A value of signal ``s``: a raw value in range, as often as not half an LSB off (a rounding tie),
    else a random fraction of an LSB off."""
    lo, hi = _raw_range(s)
    raw = rng.randint(lo, hi)
    if s.scale == 1 and s.offset == 0:
        return raw
    frac = rng.choice((0.5, -0.5, rng.uniform(-0.5, 0.5)))
    return min(max(raw + frac, lo), hi) * s.scale + s.offset


def _agree(msg, frames: int, rng: random.Random) -> None:
    """``frames`` random decodes and encodes of ``msg``: compiled and cantools give the same."""
    c = compile_message(msg)
    for _ in range(frames):
        data = rng.randbytes(msg.length)
        ours, _ = c.decode(data)
        theirs = msg.decode_simple(data, decode_choices=False, scaling=True)
        assert ours == theirs and [type(v) for v in ours.values()] == [type(theirs[k]) for k in ours], data.hex()
        values = {s.name: _physical(s, rng) for s in msg.signals}
        try:
            expected = msg.encode(values, scaling=True, padding=False, strict=False)
        except Exception:  # a value one LSB beyond the raw range after rounding: cantools' to refuse
            assert c.encode(values) is None, values
            continue
        assert c.encode(values) == expected, values


@pytest.mark.parametrize("dbc", DBCS)
def test_compiled_codec_equals_cantools_on_random_frames_of_the_shipped_dbcs(dbc):
    db = cantools.database.load_file(str(packaged_dbc(dbc)))
    rng = random.Random(16)
    for msg in db.messages:  # 8 and 7 messages: 16 000 and 14 000 decodes and as many encodes
        assert unsupported_reason(msg) is None
        _agree(msg, 2000, rng)


# a user's DBC of the same shape, with what the shipped ones lack: Motorola signals of odd lengths
# and starts, fields across byte boundaries, offsets, negative scales, odd signed lengths
USER_DBC = """VERSION ""
BS_:
BU_: A B
BO_ 100 ODD: 8 A
 SG_ M7 : 7|7@0- (0.25,-3) [-20|20] "" B
 SG_ L1 : 0|1@1+ (1,0) [0|1] "" B
 SG_ Z3 : 8|3@1+ (1,0) [0|7] "" B
 SG_ L13 : 11|13@1- (-0.1,2.5) [-500|500] "" B
 SG_ M11 : 26|11@0+ (3,0) [0|6000] "" B
 SG_ L5 : 27|5@1- (1,0) [-16|15] "" B
 SG_ L9 : 40|9@1+ (0.5,1) [0|256] "" B
 SG_ L7 : 49|7@1+ (0.01,0) [0|1.27] "" B
 SG_ M8 : 63|8@0- (2,0) [-256|254] "" B
BO_ 101 BIG: 16 A
 SG_ X64 : 0|64@1- (1e-6,0) [-1|1] "" B
 SG_ Y32 : 71|32@0- (0.01,100) [-1e6|1e6] "" B
 SG_ Z3B : 100|3@1+ (1,0) [0|7] "" B
 SG_ W16 : 106|16@1+ (0.125,-4) [0|100] "" B
"""


def test_compiled_codec_equals_cantools_on_a_user_dbc_of_other_layouts(tmp_path):
    path = tmp_path / "user.dbc"
    path.write_text(USER_DBC)
    db = cantools.database.load_file(str(path))
    rng = random.Random(7)
    for msg in db.messages:
        _agree(msg, 1500, rng)


def test_a_message_the_compiler_does_not_support_is_left_to_cantools_and_said_once(tmp_path, caplog):
    path = tmp_path / "mux.dbc"
    path.write_text('VERSION ""\nBS_:\nBU_: A\nBO_ 5 MUX: 8 A\n SG_ SEL M : 0|8@1+ (1,0) [0|1] "" A\n'
                    ' SG_ V0 m0 : 8|16@1- (0.1,0) [-100|100] "" A\n SG_ V1 m1 : 8|16@1+ (1,0) [0|9] "" A\n'
                    'BO_ 6 FLT: 8 A\n SG_ F : 0|32@1- (1,0) [0|0] "" A\nSIG_VALTYPE_ 6 F : 1;\n')
    db = cantools.database.load_file(str(path))
    mux, flt = db.get_message_by_name("MUX"), db.get_message_by_name("FLT")
    assert unsupported_reason(mux) == "multiplexed"
    assert unsupported_reason(flt) == "signal F is an IEEE float"
    with pytest.raises(ValueError, match="cannot compile MUX: multiplexed"):
        compile_message(mux)
    with caplog.at_level(logging.WARNING, logger="hil_suspension.dbc.compiled"):
        assert compile_checked(mux, str(path)) is None
        assert compile_checked(mux, str(path)) is None
    said = [r.getMessage() for r in caplog.records]
    assert said == [f"DBC {path}: MUX encoded and decoded by cantools, not compiled: multiplexed"]


def test_the_encoder_hands_back_to_cantools_what_only_cantools_may_judge():
    msg = Contract.load().message("SENS_FRONT")
    c = compile_message(msg)
    values = {s.name: 0 for s in msg.signals}
    assert c.encode({**values, "BODY_ACC_F": 1.0}) == msg.encode({**values, "BODY_ACC_F": 1.0}, strict=False)
    assert c.encode({**values, "BODY_ACC_F": np.float64(1.0)}) is None  # not a plain float
    assert c.encode({**values, "SENS_FRONT_CNT": 16}) is None  # does not fit 4 bits: cantools raises
    codec, reference = Codec(), Codec(compiled=False)
    assert set(codec.compiled_messages) == {*REQUIRED_SIGNALS, "STEP_END"} and not reference.compiled_messages
    frame = SensorFrame(Axle.FRONT, 5, np.float64(0.37), 1e9)  # saturated, and a numpy scalar
    assert codec.encode(frame).data == reference.encode(frame).data
    assert codec.saturated == reference.saturated == {"WHEEL_ACC_F": 1}


class _Law:
    """Skyhook with a gain that saturates the actuators, and a demand that is not finite now and then."""

    def __init__(self) -> None:
        self.law, self.calls = make_law("skyhook", c_sky=4e5), 0

    def __call__(self, est):
        self.calls += 1
        u = self.law(est)
        return np.array([np.nan, 0.0]) if self.calls % 397 == 0 else u


def test_todays_cycle_sends_the_former_paths_command_frames():
    """2000 cycles of today's path (compiled codec, floats) and the former (cantools, numpy) side by
    side on the same frames: saturated forces, non-finite demands, stuck sensors, dropped and corrupt
    frames; every command frame the same bytes, every mode and counter the same."""
    rng = np.random.default_rng(3)
    codec, reference = Codec(), Codec(compiled=False)
    dt = codec.contract.cycle_time_s("SENS_FRONT")
    stuck = stuck_counts(SensorNoise(), dt)
    # the steady gain early (tolerance 1.0); `hil bench ecu --cycles 30000` compares 30 000 cycles
    cores = [cls(c, _Law(), Estimator(dt=dt, steady_tol=1.0, steady_cycles=20), stuck_count=stuck)
             for cls, c in ((EcuCore, codec), (NumpyEcuCore, reference))]
    n = 2000
    accel = rng.normal(0.0, [0.8, 0.8, 8.0, 8.0], size=(n, 4))
    accel[600:610] = accel[600]  # a stuck set: STUCK_SENSOR, fallback
    accel[900:903, 2] = 1e4  # beyond the sensor range: saturated on the wire
    drop = rng.random(n) < 0.01
    drop[1200:1205] = True  # 5 cycles without a set: SENSOR_TIMEOUT, fallback
    encoder = Codec(compiled=False)
    modes = set()
    for k in range(n):
        c = k & 0xF
        front = encoder.encode(SensorFrame(Axle.FRONT, c, float(accel[k, 0]), float(accel[k, 2])))
        rear = encoder.encode(SensorFrame(Axle.REAR, c, float(accel[k, 1]), float(accel[k, 3])))
        if k % 500 == 250:
            rear.data[3] ^= 0x40  # corrupt: WRONG_CRC
        sent = []
        for core, cod in zip(cores, (codec, reference)):
            core.on_frame(front)
            if not drop[k]:
                core.on_frame(rear)
            res = core.cycle()
            sent.append((bytes(cod.encode(res.command).data), res.mode, res.updated, res.command))
        assert sent[0] == sent[1], k
        modes.add(sent[0][1])
    a, b = cores
    assert (a.detected, a.rejected, a.fallbacks, a.updates) == (b.detected, b.rejected, b.fallbacks, b.updates)
    assert {"stuck_sensor", "estimator_divergence", "wrong_crc", "sensor_timeout"} <= set(a.detected)
    assert len(modes) >= 2 and a.estimator.steady_at is not None
