"""The pieces of the ECU's 1 kHz path made faster (session 18, issue 16.3) against what they replace:
the unrolled E2E CRC, the E2E receiver's usual-frame shortcut, the spliced sensor reader and command
encoder, the fused step's float NIS and its history of states; each the same numbers as before."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest

from hil_suspension.dbc import Axle, Codec, CommandFrame, Contract, E2EStatus, SensorFrame
from hil_suspension.dbc.compiled import splice
from hil_suspension.dbc.e2e import COUNTER_MODULO, E2EReceiver, crc8h2f_function, crc8h2f_with_id
from hil_suspension.ecu import steady
from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law

pytestmark = pytest.mark.timeout(60)


def test_the_unrolled_crc_is_the_loop_s_on_every_length():
    rng = random.Random(1)
    assert crc8h2f_function(9)(b"\x00123456789", ord("9")) == 0xDF  # AUTOSAR's check value of b"123456789"
    for end in range(2, 65):
        crc = crc8h2f_function(end)
        for _ in range(40):
            payload = rng.randbytes(end + rng.randrange(3))
            data_id = rng.randrange(256)
            assert crc(payload, data_id) == crc8h2f_with_id(payload, data_id, end)
            assert crc(bytearray(payload), data_id) == crc8h2f_with_id(payload[:end], data_id)
    with pytest.raises(ValueError):
        crc8h2f_function(1)


class _ReferenceReceiver:
    """E2E_P02Check as :class:`E2EReceiver` was before its usual-frame shortcut (its code, as it was)."""

    def __init__(self, max_delta: int, max_no_new: int, sync_init: int) -> None:
        self.init, self.max_no_new, self.sync_init = max_delta, max_no_new, sync_init
        self.last, self.max_delta, self.waiting, self.no_new, self.sync, self.lost = 0, 0, True, 0, 0, 0

    def check(self, counter: int | None, crc_ok: bool) -> E2EStatus:
        if self.max_delta < 15:
            self.max_delta += 1
        if counter is None:
            if self.no_new < 14:
                self.no_new += 1
            return E2EStatus.NO_NEW_DATA
        if not crc_ok:
            return E2EStatus.WRONG_CRC
        if self.waiting:
            self.waiting, self.max_delta, self.last = False, self.init, counter & 0x0F
            return E2EStatus.INITIAL
        counter &= 0x0F
        delta = (counter - self.last) % COUNTER_MODULO
        if delta == 0:
            if self.no_new < 14:
                self.no_new += 1
            return E2EStatus.REPEATED
        if delta <= self.max_delta:
            self.max_delta, self.last, self.lost = self.init, counter, delta - 1
            status = E2EStatus.OK if delta == 1 else E2EStatus.OK_SOME_LOST
            if self.no_new > self.max_no_new:
                self.sync = self.sync_init
            self.no_new = 0
            if self.sync > 0:
                self.sync -= 1
                return E2EStatus.SYNC
            return status
        self.no_new = 0
        self.sync = self.sync_init
        if self.sync > 0:
            self.max_delta, self.last = self.init, counter
        return E2EStatus.WRONG_SEQUENCE


@pytest.mark.parametrize("max_delta,max_no_new,sync_init", [(1, 14, 0), (1, 14, 1), (2, 3, 2), (1, 0, 1), (15, 15, 15)])
def test_the_receiver_s_shortcut_makes_the_state_machine_s_statuses(max_delta: int, max_no_new: int, sync_init: int):
    rng = random.Random(max_delta * 100 + max_no_new * 10 + sync_init)
    rx, ref = E2EReceiver(max_delta, max_no_new, sync_init), _ReferenceReceiver(max_delta, max_no_new, sync_init)
    counter, seen = 0, set()
    for _ in range(20000):  # mostly the next frame, with losses, repeats, gaps, silences and bad CRCs
        r = rng.random()
        if r < 0.05:
            got = None
        else:
            counter = (counter + (1 if r < 0.8 else rng.randrange(0, 16))) % COUNTER_MODULO
            got = counter + 16 * rng.randrange(2)  # the receiver masks the counter's high bits
        crc_ok = rng.random() > 0.02
        status = rx.check(got, crc_ok)
        assert status is ref.check(got, crc_ok) and rx.status is status
        assert (rx.last_counter, rx.lost_data) == (None if ref.waiting else ref.last, ref.lost)
        seen.add(status)
    assert {E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.REPEATED, E2EStatus.WRONG_CRC,
            E2EStatus.NO_NEW_DATA} <= seen


@pytest.mark.parametrize("contract", ["secured", "plain"])
def test_the_spliced_reader_and_command_encoder_are_the_codec_s(contract: str):
    contract_ = Contract.load_plain() if contract == "plain" else Contract.load()
    codec, generic = Codec(contract_), Codec(contract_, compiled=False)
    rng = np.random.default_rng(7)
    for axle in Axle:
        read = codec.sensor_reader(axle)
        for k in range(300):
            stamp = int(rng.integers(0, 1000)) if contract == "secured" and k % 3 else None
            msg = codec.encode(SensorFrame(axle, k & 0xF, float(rng.normal(0, 30)), float(rng.normal(0, 300)), stamp))
            if k % 5 == 4:  # any payload: a wrong CRC, a value out of range
                msg.data = bytearray(rng.integers(0, 256, len(msg.data), dtype=np.uint8).tobytes())
            d = generic.decode(msg)
            f = d.frame
            assert read(msg) == (f.counter, f.body_accel, f.wheel_accel, f.stamp, d.crc_ok, d.in_range)
        msg.is_fd = int(msg.is_fd)  # not a bool: the reader leaves it to decode
        assert read(msg) is None
    limit = 2 * max(abs(v) for v in contract_.signal_range("FORCE_F"))
    for k in range(2000):  # inside and outside the range, on and off the LSB grid (ties of the rounding)
        u0, u1 = (float(v) for v in rng.uniform(-limit, limit, 2))
        if k % 4 == 0:
            u0 = round(u0) + 0.5
        cmd = CommandFrame(k & 0xF, (k * 7) & 0xF, u0, u1)
        assert codec.encode(cmd).data == generic.encode(cmd).data, cmd
    for name in codec.compiled_messages:  # the fragments are their functions' bodies
        c = codec._compiled[name]  # pylint: disable=protected-access
        unpack = splice("f", "data", [*c.unpack_fragment.lines, f"    return {', '.join(c.unpack_fragment.results)}"],
                        dict(c.unpack_fragment.ns), "test")
        pack = splice("g", ", ".join(c.pack_fragment.inputs),
                      [*c.pack_fragment.lines, f"    return {c.pack_fragment.results[0]}"], dict(c.pack_fragment.ns), "test")
        for _ in range(50):
            data = bytes(rng.integers(0, 256, c.length, dtype=np.uint8))
            assert unpack(data) == c.unpack(data)
        got = pack(*([0] * len(c.args)))
        assert got.to_bytes(c.length, "little") == c.encode_numbers(*([0] * len(c.args)))


def test_the_float_nis_is_numpy_s_dot_where_it_is_used():
    rng = np.random.default_rng(11)
    est = Estimator(dt=1e-3)
    assert est._float_nis == steady._float_dot_is_numpy_s()  # pylint: disable=protected-access
    if not est._float_nis:  # pylint: disable=protected-access
        pytest.skip("this BLAS sums a 4-element dot otherwise: the NIS keeps numpy's dot")
    v = np.zeros(8)
    for row in rng.normal(size=(4000, 8)) * np.exp(rng.uniform(-20, 20, size=(4000, 1))):
        v[:] = row
        y0, y1, y2, y3, s0, s1, s2, s3 = row.tolist()
        assert (((0.0 + y0 * s0) + y1 * s1) + y2 * s2) + y3 * s3 == float(v[0:4].dot(v[4:8]))


def test_the_history_s_states_stay_what_they_were_while_the_pool_turns():
    codec = Codec()
    core = EcuCore(codec, make_law("skyhook"), Estimator(dt=1e-3, steady_cycles=20, steady_tol=10.0))
    est = core.estimator
    rng = np.random.default_rng(2)
    kept: list = []
    for k in range(400):
        a = rng.normal(0.0, [0.5, 0.5, 5.0, 5.0])
        for axle, body, wheel in ((Axle.FRONT, a[0], a[2]), (Axle.REAR, a[1], a[3])):
            core.on_frame(codec.encode(SensorFrame(axle, k & 0xF, float(body), float(wheel), k)))
        core.cycle()
        if est.steady:  # every record's state is the state the cycle began with
            kept.append((est._history[-1][0][0], est.x.copy()))  # pylint: disable=protected-access
            assert all(np.array_equal(x, want) for x, want in kept[-est._history.maxlen:])  # pylint: disable=protected-access
    assert len(kept) > 3 * len(est._pool)  # pylint: disable=protected-access


def test_a_copy_of_a_steady_core_runs_on_its_own_arrays_as_the_original_does():
    import copy

    codec = Codec()
    core = EcuCore(codec, make_law("skyhook"), Estimator(dt=1e-3, steady_cycles=20, steady_tol=10.0))
    rng = np.random.default_rng(4)
    sets = [rng.normal(0.0, [0.5, 0.5, 5.0, 5.0]) for _ in range(400)]

    def run(c: EcuCore, k: int):
        a = sets[k]
        for axle, body, wheel in ((Axle.FRONT, a[0], a[2]), (Axle.REAR, a[1], a[3])):
            c.on_frame(codec.encode(SensorFrame(axle, k & 0xF, float(body), float(wheel), k)))
        return c.cycle()

    for k in range(300):  # steady from cycle 206
        run(core, k)
    assert core.estimator.steady
    twin = copy.deepcopy(core)
    for k in range(300, 400):
        assert run(core, k) == run(twin, k), k
        assert np.array_equal(core.estimator.x, twin.estimator.x) and core.estimator.x is not twin.estimator.x
    assert twin.estimator.kf.x.base is twin.estimator._buf  # pylint: disable=protected-access
    assert core.estimator.nis == twin.estimator.nis
    # the whole report, the per-channel NIS included (ecu.consistency.ChannelNis rebuilds its view on a copy)
    same = [json.dumps(c.report(), sort_keys=True, default=str) for c in (core, twin)]
    assert same[0] == same[1] and core.accepted["sensor"] == twin.accepted["sensor"] == 800
