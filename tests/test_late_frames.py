"""Late sensor frames as estimator inputs: the sample stamp on the secured (CAN FD) contract, the
ECU's lateness from it, and a lock-step run with a constant delay.

The secured SENS_FRONT / SENS_REAR carry ``<MSG>_STAMP`` (bytes 6..7, the plant step modulo 65535,
65535 = SNA) inside the authentic PDU, so the E2E CRC and the SecOC MAC cover it; the plain
contract has no stamp, there a late set is used as a fresh one (undetectable).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil_suspension.cli import main as hil
from hil_suspension.dbc import Axle, Codec, Contract, FaultFlag, HeightFrame, SensorFrame
from hil_suspension.dbc.guard import SecOcGuard
from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law
from test_dbc import crc8h2f  # the independent bitwise CRC8H2F

pytestmark = pytest.mark.timeout(120)

SECURED, PLAIN = Codec(Contract.load()), Codec(Contract.load_plain())
TRUTH = ("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear")



@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "cantools"])
@pytest.mark.parametrize("step, wire", [(0, 0), (1234, 1234), (65534, 65534), (65535, 0), (70000, 4465), (None, 0xFFFF)])
def test_the_stamp_on_the_wire_both_ways(compiled: bool, step: int | None, wire: int) -> None:
    codec = Codec(SECURED.contract, compiled=compiled)
    msg = codec.encode(SensorFrame(Axle.REAR, 7, 0.5, -1.0, step))
    data = bytes(msg.data)
    assert msg.is_fd and msg.dlc == 12 and int.from_bytes(data[6:8], "little") == wire
    ids = SECURED.contract.data_id_list("SENS_REAR")
    assert data[0] == crc8h2f(data[1:8] + bytes([ids[7]]))  # the CRC covers bytes 1..7, the stamp included
    assert data[8:] == bytes(4)  # FV and MAC, unsigned until the node signs
    decoded = codec.decode(msg)
    assert decoded.crc_ok and decoded.in_range
    assert decoded.frame.stamp == (None if step is None else wire)
    flipped = bytearray(data)
    flipped[7] ^= 0x01
    assert not codec.decode(msg.__class__(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(flipped),
                                          is_fd=True, bitrate_switch=True)).crc_ok


def test_the_mac_covers_the_stamp_and_the_plain_contract_has_none(secoc_key: str) -> None:
    plant, ecu = SecOcGuard(SECURED.contract, "PLANT", secoc_key), SecOcGuard(SECURED.contract, "ECU", secoc_key)
    genuine = plant.sign(SECURED.encode(SensorFrame(Axle.FRONT, 2, 0.1, 0.2, 500)))
    forged = bytearray(genuine.data)
    forged[6] ^= 0x01  # another sample's stamp, the E2E CRC made right again
    forged[0] = crc8h2f(bytes(forged[1:8]) + bytes([SECURED.contract.data_id_list("SENS_FRONT")[2]]))
    fake = genuine.__class__(arbitration_id=genuine.arbitration_id, is_extended_id=False, data=bytes(forged),
                             is_fd=True, bitrate_switch=True)
    assert SECURED.decode(fake).crc_ok and ecu.verify(fake) == "secoc_bad_mac"
    assert ecu.verify(genuine) is None and SECURED.decode(genuine).frame.stamp == 500
    plain = PLAIN.encode(SensorFrame(Axle.FRONT, 2, 0.1, 0.2, 500))
    assert plain.dlc == 6 and not plain.is_fd and PLAIN.decode(plain).frame.stamp is None


def _core(codec: Codec) -> EcuCore:
    return EcuCore(Codec(codec.contract), make_law("skyhook", c_sky=2500.0), Estimator(dt=1e-3),
                   timeout_cycles=3, recover_cycles=3)


def _feed(core: EcuCore, codec: Codec, counter: int, stamp: int | None, accel=(0.2, -0.1, 1.5, -1.0)) -> None:
    for axle, body, wheel in ((Axle.FRONT, accel[0], accel[2]), (Axle.REAR, accel[1], accel[3])):
        core.on_frame(codec.encode(SensorFrame(axle, counter & 0xF, body, wheel, stamp)))


def test_lateness_unwraps_the_stamp_applies_late_sets_once_and_refuses_too_late_ones() -> None:
    core = _core(SECURED)
    first = 65530  # the plant's step count is ahead of the ECU's by 65530 and wraps 65534 -> 0 meanwhile
    counter = 0
    for k in range(12):
        if k != 10:  # the set of step 10 comes late
            _feed(core, SECURED, counter, first + k)
            counter += 1
        assert core.cycle().updated == (k != 10)
    assert core.late["applied"] == 0 and core.estimator.late_applied == 0  # timely across the wrap
    _feed(core, SECURED, counter, first + 10)  # at step 12: the set sampled 2 steps ago
    assert core.cycle().updated
    assert (core.late["applied"], core.max_lateness, core.estimator.late_applied) == (1, 2, 1)
    _feed(core, SECURED, counter + 1, first + 10)  # the same sample again (a new counter): never applied twice
    assert not core.cycle().updated and core.late["duplicate"] == 1
    updates = core.updates
    for j in range(14, 18):  # later than max_lag: not used, missing to the supervision
        _feed(core, SECURED, counter + j - 12, first + j - core.max_lag - 1)
        core.cycle()
    assert core.late["too_late"] == 4 and core.updates == updates
    assert core.faults & FaultFlag.SENSOR_TIMEOUT
    rep = core.report()["late_sets"]
    assert rep == {"stamped": True, "applied": 1, "too_late": 4, "duplicate": 1, "from_future": 0, "resync": 0, "max_lateness_steps": 2,
                   "max_lag_steps": core.max_lag, "heights_dropped": 0}


def test_on_the_plain_contract_a_late_set_is_used_as_fresh() -> None:
    core = _core(PLAIN)
    for k in range(10):
        _feed(core, PLAIN, k, k - 3)  # 3 steps late: the plain frames drop the stamp
        assert core.cycle().updated
    assert core.report()["late_sets"]["stamped"] is False and core.late["applied"] == 0


def _run(out: Path, duration: float, *extra: str) -> tuple[dict, float]:
    """A lock-step run with each sensor frame 3 steps late from 1 s on; its ECU report and the
    relative RMS error of the ECU's wheel-velocity estimates over 1.1..1.6 s against the plant's truth."""
    assert hil(["run", "--in-process", "--duration", str(duration), "--fault", "delay@1+2:3", "--no-png", "--json",
                "--out", str(out), *extra]) == 0
    ecu, plant = np.load(out / "ecu.npz"), np.load(out / "plant.npz")
    est, truth = ecu["estimate"][1100:1600], np.stack([plant[f"out_{n}"] for n in TRUTH], 1)[1100:1600]
    rel = np.sqrt(((est - truth) ** 2).mean(0) / (truth ** 2).mean(0))
    return json.loads(ecu["report"][()]), float(rel[2:].max())


def test_a_delayed_run_applies_the_late_sets_at_their_step(tmp_path: Path, capsys) -> None:
    # the road model fixed: a learnt model's change (twice in 3 s) starts a new history, and the sets
    # late across it are refused (3 each; test_model_switch.py: a late set across a new model is refused)
    rep, wheel_err = _run(tmp_path / "secured", 3.0, "--ecu-road-adapt-every", "0")
    late = rep["late_sets"]
    # steps 1000..1002 send nothing (the queue fills: SENSOR_TIMEOUT), then each step 1003..2999 the
    # set of 3 steps before: 1997 sets, each applied once at its own step, none too late
    assert (late["applied"], late["max_lateness_steps"], late["too_late"], late["duplicate"]) == (1997, 3, 0, 0)
    assert rep["updates"] == 3000 - 3 and rep["detected"] == {"sensor_timeout": 1}
    assert json.loads(capsys.readouterr().out)["ecu"]["late_sets"] == late
    plain, plain_err = _run(tmp_path / "plain", 1.6, "--no-secoc", "--ecu-road-adapt-every", "0")  # same road, shorter
    assert plain["late_sets"]["stamped"] is False and plain["updates"] == 1600 - 3
    # placed at their step, the late sets keep the wheel velocities within 10 % of the truth; used as
    # fresh (the plain contract cannot tell) the same frames give a 3-step-stale estimate
    assert wheel_err < 0.10 and wheel_err < 0.5 * plain_err



def _step(core: EcuCore, k: int, sample: int | None = None, heights: dict | None = None) -> None:
    """The frames of the plant's step ``sample`` (default ``k``) in its order, SENS_FRONT, SENS_HEIGHT
    (on the steps in ``heights``), SENS_REAR, arriving before the ECU's cycle of step ``k``."""
    j = k if sample is None else sample
    accel = (0.2 + 1e-3 * j, -0.1, 1.5, -1.0 - 1e-3 * j)
    core.on_frame(SECURED.encode(SensorFrame(Axle.FRONT, j & 0xF, accel[0], accel[2], j)))
    if heights and j in heights:
        core.on_frame(SECURED.encode(HeightFrame(list(heights).index(j), *heights[j])))
    core.on_frame(SECURED.encode(SensorFrame(Axle.REAR, j & 0xF, accel[1], accel[3], j)))


def _passive() -> EcuCore:  # no force: the two filters predict alike whatever they estimated
    return EcuCore(Codec(SECURED.contract), make_law("passive"), Estimator(dt=1e-3), timeout_cycles=3, recover_cycles=3)


def test_a_late_sets_ride_height_is_applied_at_its_own_step_with_it() -> None:
    # from step 10 on every set (and the height sent within step 10's) comes one step late, after the
    # ECU's cycle of its step: each goes to its own step, the height with it, so the filter is the one
    # that got them in time
    heights = {0: (1e-3, -2e-3), 5: (2e-3, 1e-3), 10: (-1e-3, 3e-3)}
    timely, late = _passive(), _passive()
    for k in range(14):
        if k < 13:
            _step(timely, k, heights=heights)
        if k < 10:
            _step(late, k, heights=heights)
        elif k > 10:
            _step(late, k, sample=k - 1, heights=heights)
        timely.cycle()
        late.cycle()
    assert (late.late["applied"], late.max_lateness, late.heights_dropped) == (3, 1, 0)
    assert late.estimator.late_applied == 3 and late.updates == timely.updates == 13
    np.testing.assert_allclose(late.estimator.x, timely.estimator.x, rtol=1e-9, atol=1e-15)


def test_a_height_whose_set_is_superseded_is_dropped_not_applied_with_the_next() -> None:
    heights = {5: (1e-3, -2e-3)}
    core, plain = _passive(), _passive()
    for k in range(8):
        for c in (core, plain):
            if k == 5:  # the ECU slept: step 5's set, its height and step 6's set wait in the queue
                _step(c, k, heights=heights if c is core else None)
                _step(c, k, sample=6)
                c.skip(1)
            elif k != 6:
                _step(c, k)
            if k != 6:
                c.cycle()
    assert core.heights_dropped == 1 and plain.heights_dropped == 0
    np.testing.assert_array_equal(core.estimator.x, plain.estimator.x)  # as if the height had never come


def test_a_set_timelier_than_the_reference_moves_it_only_when_the_loop_is_on_time() -> None:
    # a real-time loop past a quarter of its period (a late wake-up, a long drain) can find the plant's next
    # step's set: used as the current one, the reference kept; moving the reference there made every later
    # set "one step late" (rolled back and replayed at the wrong step: 18.5 % wheel-velocity error in 60 s)
    late, on_time = _passive(), _passive()
    for core, flag in ((late, True), (on_time, False)):
        for k in range(5):
            _step(core, k, sample=k + 100)
            core.cycle()
        core.woke_late = flag
        _step(core, 5, sample=106)  # the plant's next step's set, in this cycle
        assert core.cycle().updated
        core.woke_late = False
        assert not core.cycle().updated  # step 6: its set was taken early
        _step(core, 7, sample=107)  # the plant's next set, as usual
        assert core.cycle().updated
    assert late._age_base == -100 and late.late["applied"] == 0  # timely again
    assert on_time._age_base == -101 and on_time.late["applied"] == 1  # one step late against the moved one
