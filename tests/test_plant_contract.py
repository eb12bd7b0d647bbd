"""The plant obeys the DBC: a command frame that is not what the contract says is rejected,
counted by reason and never applied (the force is the last valid command's, zero after the
command timeout); the actuators' default limit is the DBC's FORCE_F/FORCE_R range.

A lock-step :class:`PlantNode` on python-can's ``virtual`` bus is given its answers in advance
(the first frame on ACT_CMD's ID after a step's frames is that step's answer), so nothing
waits and nothing sleeps.

The hand-made command frames (golden wire shapes: short, FD on a classical ID, remote, bad
CRC) are those of the plain contract (``suspension-plain.dbc``, classical CAN, E2E only). On the
secured default contract the same plant is sent forged ACT_CMD frames (wrong MAC, a replayed
genuine frame, a classical frame on the FD ID, a remote frame) ahead of the ECU's signed
answers: SecOC refuses them first, so none is a step's answer and none is applied.
"""

from __future__ import annotations

import uuid
from importlib import resources
from pathlib import Path

import can
import numpy as np
import pytest

from hil_suspension.dbc import Codec, CommandFrame, Contract, EcuMode, FaultFlag, StatusFrame, protect
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.dbc.guard import SecOcGuard
from hil_suspension.dbc.secoc import generate_key_file
from hil_suspension.plant.actuator import FORCE_SIGNALS, Actuator, wire_bounds
from hil_suspension.plant.node import PlantConfig, PlantNode
from hil_suspension.plant.params import ParameterError
from hil_suspension.runtime import BusConfig, StopFlag

pytestmark = [pytest.mark.timeout(60), pytest.mark.usefixtures("no_leaked_threads")]

#: the plain contract: the hand-made frames below are classical CAN frames of its wire format
CODEC = Codec(Contract.load_plain())
PLAIN = str(packaged_dbc(PLAIN_DBC))
CMD = CODEC.contract.message("ACT_CMD")
CMD_ID = CODEC.contract.frame_id("ACT_CMD")
DT = CODEC.contract.cycle_time_s("SENS_FRONT")


# -- frames an ECU could send ------------------------------------------------------------------


def valid(counter: int, step: int, front: float, rear: float) -> can.Message:
    return CODEC.encode(CommandFrame(counter, step & 0xF, front, rear))


def out_of_range(counter: int, step: int, front: float, rear: float) -> can.Message:
    # beyond the DBC's +-10 000 N the Codec saturates: encode with cantools unchecked (the raw
    # 16-bit field reaches +-16 383.5 N) and protect it with the DBC's DataIDs, as a faulty ECU would
    data = CMD.encode({"ACT_CMD_CRC": 0, "ACT_CMD_CNT": counter, "ACT_CMD_SENS_CNT": step & 0xF,
                       "FORCE_F": front, "FORCE_R": rear}, scaling=True, strict=False)
    data = protect(data, CODEC.contract.data_id_list("ACT_CMD"))
    return can.Message(arbitration_id=CMD_ID, is_extended_id=False, data=data)


def short(counter: int, step: int, front: float, rear: float) -> can.Message:
    data = bytes(valid(counter, step, front, rear).data)[:-1]
    return can.Message(arbitration_id=CMD_ID, is_extended_id=False, dlc=len(data), data=data)


def fd(counter: int, step: int, front: float, rear: float) -> can.Message:
    msg = valid(counter, step, front, rear)
    return can.Message(arbitration_id=CMD_ID, is_extended_id=False, is_fd=True, data=bytes(msg.data))


def remote(counter: int, step: int, front: float, rear: float) -> can.Message:
    return can.Message(arbitration_id=CMD_ID, is_extended_id=False, is_remote_frame=True, dlc=CMD.length)


def bad_crc(counter: int, step: int, front: float, rear: float) -> can.Message:
    data = bytearray(valid(counter, step, front, rear).data)
    data[0] ^= 0xFF
    return can.Message(arbitration_id=CMD_ID, is_extended_id=False, data=bytes(data))


#: per step: how its answer is made, the forces it carries, whether its counter is taken
#: (the E2E check saw a right CRC: valid and out-of-range frames), the reason it is rejected
STEPS = [
    (valid, 800.0, -600.0, None),
    (out_of_range, 16383.5, -600.0, "out_of_range"),  # the 16 383.5 N: held at 800 N
    (valid, 1000.0, 500.5, None),
    (short, 4000.0, 4000.0, "bad_length"),
    (fd, 4000.0, 4000.0, "fd_frame"),
    (remote, 0.0, 0.0, "remote"),                     # 3rd rejected answer in a row: zero force
    (out_of_range, 0.0, -16384.0, "out_of_range"),
    (valid, -200.0, 300.0, None),
    (bad_crc, 4000.0, 4000.0, "wrong_crc"),
    (fd, 4000.0, 4000.0, "fd_frame"),
    (valid, 9999.5, -10000.0, None),                  # the DBC's range itself is valid
    (valid, 10.0, 20.0, None),
]


def answers() -> tuple[list[list[can.Message]], np.ndarray, dict[str, int]]:
    """Per step the frames the ECU sends, the force the valid ones alone give, the rejections."""
    frames, expected, rejected = [], np.zeros((2, len(STEPS))), {}
    counter, u, since = 0, np.zeros(2), 0
    for k, (make, front, rear, reason) in enumerate(STEPS):
        # an FD status frame ahead of the answer: rejected, and not the step's answer
        status = CODEC.encode(StatusFrame(k & 0xF, EcuMode.ACTIVE, FaultFlag.NONE, 0, 0))
        extra = [can.Message(arbitration_id=status.arbitration_id, is_extended_id=False, is_fd=True,
                             data=bytes(status.data))] if k == 3 else []
        frames.append([*extra, make(counter, k, front, rear)])
        rejected.update({"fd_frame": rejected.get("fd_frame", 0) + 1} if extra else {})
        if make in (valid, out_of_range):
            counter = (counter + 1) & 0xF
        if reason is None:
            u, since = np.array([front, rear]), 0
        else:
            rejected[reason] = rejected.get(reason, 0) + 1
            since += 1
            if since >= PlantConfig().command_timeout:
                u = np.zeros(2)
        expected[:, k] = u
    return frames, expected, rejected


def run_lockstep(frames: list[list[can.Message]], result: Path, **config) -> PlantNode:
    """A lock-step plant of ``len(frames)`` steps given ``frames`` as its answers, run to the end
    (on the plain contract unless ``config`` names another ``dbc``)."""
    config.setdefault("dbc", PLAIN)
    channel = f"plant-contract-{uuid.uuid4().hex[:8]}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    try:
        node = PlantNode(PlantConfig(duration=len(frames) * DT, lockstep_timeout=1.0, result=str(result), **config),
                         BusConfig("virtual", channel), bus=plant_bus)
        for step in frames:  # queued before the plant starts: each step reads its own answer
            for msg in step:
                ecu_bus.send(msg)
        with node:
            node.run(StopFlag())
    finally:
        ecu_bus.shutdown()
        plant_bus.shutdown()
    return node


# -- the command path ---------------------------------------------------------------------------


def test_no_rejected_command_is_applied_and_each_is_counted_by_reason(tmp_path: Path):
    frames, expected, rejected = answers()
    node = run_lockstep(frames, tmp_path / "plant.npz")
    assert node.core.k == len(STEPS)  # every rejected answer still ended its step's wait
    result = np.load(tmp_path / "plant.npz")
    np.testing.assert_array_equal(result["force"], expected)
    assert not np.any(np.abs(result["force"]) > 10000.0)
    report = node.report()
    assert report["rejected"] == rejected
    assert rejected == {"out_of_range": 2, "bad_length": 1, "fd_frame": 3, "remote": 1, "wrong_crc": 1}
    valid_steps = [reason is None for *_, reason in STEPS]
    np.testing.assert_array_equal(result["command_fresh"], valid_steps)
    assert report["commands"] == sum(valid_steps)
    assert report["command_timeouts"] == 1
    assert report["force_range"] == ((-10000.0, 10000.0), (-10000.0, 10000.0))


def test_the_same_valid_commands_alone_give_the_same_forces(tmp_path: Path):
    # the same run with each malformed answer replaced by a well-formed one that repeats the
    # previous counter (rejected by E2E as repeated, as before this issue): the valid commands
    # alone give the same forces and the same physics
    frames, expected, _ = answers()
    node = run_lockstep(frames, tmp_path / "a.npz")
    counter, clean = 0, []
    for k, (make, front, rear, reason) in enumerate(STEPS):
        if reason is None:
            clean.append([valid(counter, k, front, rear)])
            counter = (counter + 1) & 0xF
        else:
            clean.append([valid((counter - 1) & 0xF, k, 4000.0, 4000.0)])
    other = run_lockstep(clean, tmp_path / "b.npz")
    np.testing.assert_array_equal(node.core.forces, other.core.forces)
    np.testing.assert_array_equal(node.core.records, other.core.records)
    np.testing.assert_array_equal(other.core.forces, expected)
    assert set(other.report()["rejected"]) == {"repeated"}


def test_realtime_command_path_rejects_the_same_frames():
    node = PlantNode(PlantConfig(duration=0.01, mode="realtime", dbc=PLAIN),
                     BusConfig("virtual", "plant-contract-unused"))
    assert node._command(valid(0, 0, 800.0, -600.0)) == CommandFrame(0, 0, 800.0, -600.0)
    for make, reason in ((out_of_range, "out_of_range"), (short, "bad_length"), (fd, "fd_frame"),
                         (remote, "remote"), (bad_crc, "wrong_crc")):
        assert node._command(make(1, 1, 12000.0, 0.0)) is None
        assert node.rejected[reason] >= 1, reason
    assert node._command(valid(2, 2, 100.0, 100.0)) is not None  # out_of_range took counter 1
    extended = can.Message(arbitration_id=CMD_ID, is_extended_id=True, data=bytes(valid(3, 3, 0.0, 0.0).data))
    assert node._command(extended) is None and node.rejected["unknown_id"] == 1


# -- the secured contract: forged commands are never a step's answer ----------------------------

SECURED = Codec()  # the packaged default: ACT_CMD is a 12-byte CAN FD frame, SecOC-authenticated
assert SECURED.contract.secured and SECURED.contract.frame_id("ACT_CMD") == CMD_ID


def wrong_mac(msg: can.Message) -> can.Message:
    """A signed frame with one bit of its truncated MAC flipped (its FV is fresh)."""
    layout = SECURED.contract.secoc("ACT_CMD")
    data = bytearray(msg.data)
    data[layout.secured_end - 1] ^= 0x01
    return can.Message(arbitration_id=CMD_ID, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(data))


def classical(msg: can.Message) -> can.Message:
    """The same signed bytes as a classical frame on the FD message's ID."""
    return can.Message(arbitration_id=CMD_ID, is_extended_id=False, is_fd=False, dlc=8, data=bytes(msg.data)[:8])


def fd_remote(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=CMD_ID, is_extended_id=False, is_remote_frame=True, dlc=8)


#: per step the forged frames sent ahead of the ECU's genuine, valid answer: ``mac`` (a wrong MAC on
#: a frame carrying other forces), ``replay`` (the previous step's genuine frame again),
#: ``classical`` (a signed frame sent as classical CAN), ``remote``; each with its SecOC reason
FORGED = {"mac": "secoc_bad_mac", "replay": "secoc_replayed", "classical": "secoc_bad_length",
          "remote": "secoc_bad_length"}
SECURED_STEPS = [
    ((), 800.0, -600.0),
    (("mac",), 1000.0, 500.5),
    (("replay",), -200.0, 300.0),
    (("classical",), 9999.5, -10000.0),
    (("remote",), 10.0, 20.0),
    (("mac", "replay", "classical", "remote"), -3000.0, 2500.0),
    (("replay", "replay", "mac", "mac"), 0.0, 0.0),  # also two forged frames more than the steps around
    ((), 1234.5, -4321.0),
]


def secured_answers(key: str, forged: bool) -> tuple[list[list[can.Message]], np.ndarray, dict[str, int]]:
    """Per step the frames on ACT_CMD's ID (the ECU's signed answer last; with ``forged``, the
    forged frames ahead of it), the forces the valid answers give and the rejections expected."""
    ecu = SecOcGuard(SECURED.contract, "ECU", key)  # the ECU's signer: its own freshness store
    frames, expected, rejected = [], np.zeros((2, len(SECURED_STEPS))), {}
    previous = None
    for k, (kinds, front, rear) in enumerate(SECURED_STEPS):
        step = []
        for kind in kinds if forged else ():
            if kind == "mac":  # genuinely signed (a fresh FV), then the MAC broken: forces 4 kN
                step.append(wrong_mac(ecu.sign(SECURED.encode(CommandFrame(k & 0xF, k & 0xF, 4000.0, 4000.0)))))
            elif kind == "replay":  # the step before's genuine answer, byte for byte
                assert previous is not None
                step.append(previous)
            elif kind == "classical":
                step.append(classical(ecu.sign(SECURED.encode(CommandFrame(k & 0xF, k & 0xF, 4000.0, 4000.0)))))
            else:
                step.append(fd_remote(None))
            rejected[FORGED[kind]] = rejected.get(FORGED[kind], 0) + 1
        previous = ecu.sign(SECURED.encode(CommandFrame(k & 0xF, k & 0xF, front, rear)))
        frames.append([*step, previous])
        expected[:, k] = front, rear
    return frames, expected, rejected


def test_secured_forged_commands_are_never_the_steps_answer_and_each_is_counted(tmp_path: Path, secoc_key: str):
    frames, expected, rejected = secured_answers(secoc_key, forged=True)
    assert rejected == {"secoc_bad_mac": 4, "secoc_replayed": 4, "secoc_bad_length": 4}
    assert all(m.is_fd and m.dlc == 12 and len(m.data) == 12 for step in frames for m in step[-1:])
    node = run_lockstep(frames, tmp_path / "plant.npz", dbc=None, secoc_key=secoc_key)
    assert node.guard is not None and node.core.k == len(SECURED_STEPS)
    result = np.load(tmp_path / "plant.npz")
    # each step ran on its own genuine answer: none of the forged frames was taken or applied
    np.testing.assert_array_equal(result["command_fresh"], [True] * len(SECURED_STEPS))
    np.testing.assert_array_equal(result["force"], expected)
    report = node.report()
    assert report["rejected"] == rejected  # only SecOC: no forged frame reached the E2E check
    assert report["commands"] == len(SECURED_STEPS) and report["command_timeouts"] == 0
    # the same genuine answers alone (another key pair): the same forces and the same physics
    other = run_lockstep(secured_answers(str(generate_key_file(tmp_path / "other.key")), forged=False)[0],
                         tmp_path / "b.npz", dbc=None, secoc_key=str(tmp_path / "other.key"))
    assert other.report()["rejected"] == {}
    np.testing.assert_array_equal(node.core.forces, other.core.forces)
    np.testing.assert_array_equal(node.core.records, other.core.records)
    np.testing.assert_array_equal(other.core.forces, expected)


def test_secured_realtime_command_path_refuses_the_same_forged_frames(secoc_key: str):
    node = PlantNode(PlantConfig(duration=0.01, mode="realtime", secoc_key=secoc_key),
                     BusConfig("virtual", "plant-contract-unused"))
    ecu = SecOcGuard(SECURED.contract, "ECU", secoc_key)
    genuine = ecu.sign(SECURED.encode(CommandFrame(0, 0, 800.0, -600.0)))
    assert node._command(genuine) == CommandFrame(0, 0, 800.0, -600.0)
    forged = [(wrong_mac(ecu.sign(SECURED.encode(CommandFrame(1, 1, 4000.0, 4000.0)))), "secoc_bad_mac"),
              (genuine, "secoc_replayed"),
              (classical(ecu.sign(SECURED.encode(CommandFrame(1, 1, 4000.0, 4000.0)))), "secoc_bad_length"),
              (fd_remote(None), "secoc_bad_length")]
    for msg, reason in forged:
        before = node.rejected.get(reason, 0)
        assert node._command(msg) is None
        assert node.rejected[reason] == before + 1, reason
    # no forged frame moved the E2E state: the next genuine command (counter 1) is taken
    assert node._command(ecu.sign(SECURED.encode(CommandFrame(1, 1, 100.0, 100.0)))) == CommandFrame(1, 1, 100.0, 100.0)
    assert set(node.rejected) == {"secoc_bad_mac", "secoc_replayed", "secoc_bad_length"}


# -- the default force limit ----------------------------------------------------------------------


def small_dbc(tmp_path: Path, front: str, rear: str, source: str = PLAIN_DBC) -> Path:
    """A packaged DBC (the plain one unless ``source``) with other FORCE_F / FORCE_R ranges (``"-2500|2500"``)."""
    text = resources.files("hil_suspension.dbc").joinpath(source).read_text()
    for sig, rng in zip(FORCE_SIGNALS, (front, rear)):
        line = next(line for line in text.splitlines() if line.strip().startswith(f"SG_ {sig} "))
        text = text.replace(line, line.replace("[-10000|10000]", f"[{rng}]"))
    path = tmp_path / "small.dbc"
    path.write_text(text)
    return path


@pytest.mark.parametrize("source", [PLAIN_DBC, "suspension.dbc"])
def test_default_force_limit_is_the_dbc_range(tmp_path: Path, secoc_key: str, source: str):
    assert PlantConfig().force_limit is None
    # the packaged default (secured: it needs the key) and the plain contract: the same range
    packaged = PlantNode(PlantConfig(duration=0.01, secoc_key=secoc_key), BusConfig("virtual", "plant-contract-unused"))
    assert packaged.core.actuator.range() == tuple(CODEC.contract.signal_range(s) for s in FORCE_SIGNALS)
    plain = PlantNode(PlantConfig(duration=0.01, dbc=PLAIN), BusConfig("virtual", "plant-contract-unused"))
    assert plain.core.actuator.range() == packaged.core.actuator.range() == ((-10000.0, 10000.0),) * 2
    dbc = small_dbc(tmp_path, "-2500|2500", "-2000|3000", source)
    contract = Contract.load(dbc)
    assert contract.secured == (source != PLAIN_DBC)
    assert wire_bounds(contract) == ((-2500.0, 2500.0), (-2000.0, 3000.0))
    key = secoc_key if contract.secured else None
    node = PlantNode(PlantConfig(duration=0.01, dbc=str(dbc), secoc_key=key),
                     BusConfig("virtual", "plant-contract-unused"))
    act = node.core.actuator
    assert act.limit is None and act.range() == ((-2500.0, 2500.0), (-2000.0, 3000.0))
    np.testing.assert_array_equal(act.clip(np.array([9000.0, -9000.0])), [2500.0, -2000.0])
    np.testing.assert_array_equal(act.clip(np.array([-9000.0, 9000.0])), [-2500.0, 3000.0])


def test_an_explicit_force_limit_stays_and_the_tighter_side_wins(tmp_path: Path):
    dbc = str(small_dbc(tmp_path, "-2500|2500", "-2000|3000"))
    config = PlantConfig(force_limit=2200.0, dbc=dbc)
    act = config.actuator(Contract.load(dbc))
    assert config.force_limit == 2200.0 and act.limit == 2200.0
    assert act.range() == ((-2200.0, 2200.0), (-2000.0, 2200.0))
    # a limit above the wire's range: the DBC's range wins (the wire cannot carry more)
    wide = PlantConfig(force_limit=20000.0).actuator(CODEC.contract)
    assert wide.limit == 20000.0 and wide.range() == ((-10000.0, 10000.0), (-10000.0, 10000.0))


def test_actuator_bounds_are_checked():
    assert Actuator().range() is None and not Actuator().saturates
    assert Actuator(limit=3000.0).range() == ((-3000.0, 3000.0),)
    with pytest.raises(ParameterError, match="low <= high"):
        Actuator(bounds=((10.0, -10.0), (-1.0, 1.0)))
    with pytest.raises(ParameterError, match="leaves no force"):
        Actuator(limit=50.0, bounds=((100.0, 200.0), (100.0, 200.0)))


def test_a_command_inside_a_small_dbc_range_is_applied_outside_rejected(tmp_path: Path):
    dbc = small_dbc(tmp_path, "-2500|2500", "-2500|2500")
    frames = [[valid(0, 0, 2000.0, -2500.0)], [valid(1, 1, 3000.0, 0.0)], [valid(2, 2, 1.5, 2.5)]]
    node = run_lockstep(frames, tmp_path / "plant.npz", dbc=str(dbc))
    np.testing.assert_array_equal(node.core.forces, [[2000.0, 2000.0, 1.5], [-2500.0, -2500.0, 2.5]])
    assert node.report()["rejected"] == {"out_of_range": 1}
