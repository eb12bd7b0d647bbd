"""The ECU's steady fast path (EcuCore.cycle, ecu.steady) against its full path, cycle by cycle.

Two cores get the same frames, one with the fast path and one without (``steady_fast_path = False``):
their command frames, estimator states, NIS values, counters and reports must be the same to the bit,
through every event the fast path hands back to the full path (a drop, a late set, a duplicate, a
stuck sensor, a NIS above the limit, a non-finite state, a frame out of range, a ride height).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil_suspension.dbc import Axle, Codec, CommandFrame, Contract, EcuMode, HeightFrame, SensorFrame
from hil_suspension.dbc.compiled import frozen_constructor
from hil_suspension.ecu.core import CycleResult, EcuCore
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import CornerEstimate, make_law
from hil_suspension.ecu.node import CheckedLaw
from hil_suspension.ecu.steady import float_law

pytestmark = pytest.mark.timeout(60)

CYCLES = 450


def _pair(codec: Codec, k: int, a: np.ndarray, stamp: int | None):
    return (codec.encode(SensorFrame(Axle.FRONT, k & 0xF, float(a[0]), float(a[2]), stamp)),
            codec.encode(SensorFrame(Axle.REAR, k & 0xF, float(a[1]), float(a[3]), stamp)))


def _schedule(codec: Codec, stamped: bool) -> list[list]:
    """Per cycle the frames the ECU gets: the plant's accelerations, and after the gain is steady (from
    about update 220 with the cores' tolerance) now and then an event."""
    from hil_suspension.plant.core import PlantCore
    from hil_suspension.plant.params import HALF_CARS
    from hil_suspension.plant.road import make_road
    from hil_suspension.sim.offline import road_delays

    p, road = HALF_CARS["iwm"], make_road("paper")
    plant = PlantCore(p, road.profiles(1e-3, CYCLES, road_delays(p, road.speed)), 1e-3)
    accel = np.zeros((CYCLES, 4))
    for k in range(CYCLES):  # the plant's sensors (what hil bench ecu feeds), at zero force
        accel[k] = plant.sense()[:4]
        plant.advance(np.zeros(2))
    accel[290:302] = accel[289]  # a stuck set of sensors (the stuck count is 7 and 8)
    accel[330] = [40.0, 40.0, 900.0, 900.0]  # a burst: NIS above the limit
    frames = [list(_pair(codec, k, accel[k], k if stamped else None)) for k in range(CYCLES)]
    late = frames[260]
    frames[260] = []  # a dropped set ...
    frames[262] = late + frames[262]  # ... that comes two cycles late (applied at its step when stamped)
    frames[275] = frames[275] + frames[274]  # a duplicate of the previous set
    frames[350] = frames[350][:1]  # half a set
    bad = codec.encode(SensorFrame(Axle.FRONT, 370 & 0xF, 1e9, 0.0, 370 if stamped else None))  # saturated
    frames[370] = [bad, frames[370][1]]
    for k in (100,):  # a ride height (no pattern: the accelerometers' steady state)
        frames[k].append(codec.encode(HeightFrame(k & 0xF, 0.001, -0.002)))
    return frames


def _cores(codec: Codec, law: str, nis_limit: float | None = 40.0) -> list[EcuCore]:
    cores = []
    for fast in (True, False):
        core = EcuCore(Codec(codec.contract), CheckedLaw(make_law(law), law),
                       Estimator(dt=1e-3, steady_cycles=20, steady_tol=10.0), stuck_count=(7, 7, 8, 8),
                       nis_limit=nis_limit)
        core.steady_fast_path = fast
        cores.append(core)
    return cores


@pytest.mark.parametrize("contract,law", [("secured", "skyhook"), ("plain", "hybrid")])
def test_the_fast_path_makes_the_same_cycles_as_the_full_path(contract: str, law: str):
    codec = Codec(Contract.load_plain() if contract == "plain" else Contract.load())
    fast, full = _cores(codec, law)
    took = 0
    for k, frames in enumerate(_schedule(codec, contract == "secured")):
        results = []
        for core in (fast, full):
            for msg in frames:
                core.on_frame(msg)
            before = core.estimator.steady and core is fast
            results.append((core.cycle(), before))
        (a, steady), (b, _) = results
        took += steady and a.updated
        assert a == b, k
        assert codec.encode(a.command).data == codec.encode(b.command).data
        ea, eb = fast.estimator, full.estimator
        assert np.array_equal(ea.x, eb.x), k
        assert np.array_equal(ea.last_quantities, eb.last_quantities), k
        assert np.array_equal(ea.last_corner.tire_defl_rate, eb.last_corner.tire_defl_rate), k
    assert took > CYCLES // 3  # the fast path did many cycles (the first ~220 converge the gain)
    assert fast.estimator.nis == full.estimator.nis
    assert fast.report() == full.report()
    assert fast.law.calls == full.law.calls  # the float form counts as a call
    assert fast.detected == full.detected and fast.detected["stuck_sensor"] and fast.detected["implausible"]


def test_a_diverged_state_leaves_the_fast_path_as_the_full_path_does():
    codec = Codec()
    fast, full = _cores(codec, "skyhook", nis_limit=None)
    for k in range(60):
        results = []
        for core in (fast, full):
            if k == 5:
                core.estimator.steady = True  # the steady gain now
            if k == 40:  # a state far past any number the filter makes: x.x overflows
                assert core.estimator.steady and core.mode is EcuMode.ACTIVE
                # the road under the front wheel: no sensor sees it, the NIS stays finite
                core.estimator.kf.x[12, 0] = 1e200
            for msg in _pair(codec, k, np.full(4, 0.1 * (k % 3)), k):
                core.on_frame(msg)
            with np.errstate(over="ignore", invalid="ignore"):
                results.append(core.cycle())
        assert results[0] == results[1], k
        assert np.array_equal(fast.estimator.x, full.estimator.x), k
    assert fast.estimator.resets == full.estimator.resets == 1
    assert fast.report() == full.report()


@pytest.mark.parametrize("law,gains", [("skyhook", {}), ("groundhook", {}), ("groundhook_road", {}), ("passive", {}),
                                       ("hybrid", {"semi_active": True}), ("hybrid", {"f_max": 700}),
                                       ("skyhook", {"semi_active": True, "f_max": 300.0})])
def test_a_law_s_float_form_gives_the_numbers_of_its_call(law: str, gains: dict):
    ctl = make_law(law, **gains)
    forces = float_law(ctl)
    rng = np.random.default_rng(3)
    values = rng.normal(0.0, 0.5, size=(2000, 6))
    values[:20] = [[math.nan, 0.1, 0.2, 0.3, 0.4, 0.5], [math.inf, -math.inf, 0, 0, 0, 0]] * 10
    for b0, b1, w0, w1, r0, r1 in values.tolist():  # Python floats, as the ECU passes them
        with np.errstate(invalid="ignore"):  # inf * 0
            want = ctl(CornerEstimate(np.array([b0, b1]), np.array([w0, w1]), np.array([r0, r1]))).tolist()
        got = forces(b0, b1, w0, w1, r0, r1)
        assert all(type(f) is float for f in got)
        assert np.array_equal(got, want, equal_nan=True) and [math.copysign(1, v) for v in got] == \
            [math.copysign(1, v) for v in want]


def test_a_law_with_its_own_call_has_no_float_form():
    class Mine(type(make_law("skyhook"))):
        def __call__(self, est):
            return -est.body_vel

    assert float_law(Mine()) is None
    assert float_law(CheckedLaw(Mine(), "mine")) is None
    assert float_law(lambda est: est.body_vel) is None


def test_frozen_constructor_makes_the_same_objects():
    for cls, args in ((CommandFrame, (3, 4, 1.5, -2.5)), (CycleResult, (CommandFrame(1, 2, 0.0, 1.0), 1, True, None)),
                      (SensorFrame, (Axle.REAR, 5, 0.25, -3.0, None))):
        made, usual = frozen_constructor(cls)(*args), cls(*args)
        assert type(made) is cls and made == usual and hash(made) == hash(usual) and repr(made) == repr(usual)
        field = dataclasses.fields(cls)[0].name
        for obj in (made, usual):  # still frozen, as the usual one is
            with pytest.raises(dataclasses.FrozenInstanceError):
                setattr(obj, field, args[0])


@pytest.mark.parametrize("contract", ["secured", "plain"])
def test_the_sensor_decoder_gives_what_decode_gives(contract: str):
    codec = Codec(Contract.load_plain() if contract == "plain" else Contract.load())
    rng = np.random.default_rng(5)
    for axle in Axle:
        dec = codec.sensor_decoder(axle)
        good = codec.encode(SensorFrame(axle, 3, 0.5, -1.0, 12 if contract == "secured" else None))
        for _ in range(300):
            msg = codec.encode(SensorFrame(axle, 3, 0.5, -1.0, None))
            msg.data = bytearray(rng.integers(0, 256, len(good.data), dtype=np.uint8).tobytes())
            d = codec.decode(msg)
            assert dec(msg) == (d.frame, d.crc_ok, d.in_range)
        assert dec(good)[0] == codec.decode(good).frame
        short = codec.encode(SensorFrame(axle, 3, 0.5, -1.0, None))
        short.data = short.data[:-1]
        assert dec(short) is None  # decode judges it (a length error)


def _node_default_cores(codec: Codec) -> list[EcuCore]:
    """Two cores on issue 14's after configuration (EcuConfig(**AFTER_ECU): the velocity road model, the ride height
    every SENS_HEIGHT cycle, event steps), converged quickly (the periodic limit as the prior); the fast
    one's gate as :meth:`~ecu.steady.SteadyCycle.steady_ready` with no gain computation running (what
    the float path covers: the periodic phases, the height's wait, the hand-over of an event step)."""
    from hil_suspension.ecu.config import AFTER_ECU, EcuConfig
    from hil_suspension.ecu.steady import SteadyCycle

    cores = []
    for fast in (True, False):
        est = Estimator(dt=1e-3, steady_cycles=20, steady_tol=10.0, **EcuConfig(**AFTER_ECU).estimator_options())
        est.kf.P = est._gains(10).P_prior[0].copy()  # pylint: disable=protected-access
        if fast:
            est.steady_ready = lambda est=est: est._job is None and SteadyCycle.steady_ready(est)
        core = EcuCore(Codec(codec.contract), CheckedLaw(make_law("skyhook"), "skyhook"), est)
        core.steady_fast_path = fast
        cores.append(core)
    return cores


def test_the_fast_path_serves_the_periodic_steady_state_and_hands_event_steps_over():
    codec = Codec()
    period = round(codec.contract.cycle_time_s("SENS_HEIGHT") / codec.contract.cycle_time_s("SENS_FRONT"))
    assert period == 10
    frames = _schedule(codec, True)
    for k in range(0, CYCLES, period):
        if k != 100:
            frames[k].append(codec.encode(HeightFrame((k // period) & 0xF, 0.001 * math.sin(k / 50), -0.0005)))
    frames[400] = [frames[400][0], codec.encode(SensorFrame(Axle.REAR, 400 & 0xF, 0.0, 300.0, 400))]  # a bump
    fast, full = _node_default_cores(codec)
    took = 0
    for k, msgs in enumerate(frames):
        results = []
        for core in (fast, full):
            for msg in msgs:
                core.on_frame(msg)
            before = core.estimator.steady and core.estimator._sched is not None and core is fast
            results.append((core.cycle(), before))
        (a, periodic), (b, _) = results
        took += periodic and a.updated
        assert a == b, k
        assert np.array_equal(fast.estimator.x, full.estimator.x), k
        assert np.array_equal(fast.estimator.last_quantities, full.estimator.last_quantities), k
    assert took > 50, took  # cycles of the periodic steady state on the fast path
    assert fast.estimator.fades == full.estimator.fades >= 1
    assert fast.estimator.nis == full.estimator.nis and fast.report() == full.report()
