"""The ECU's diagnostics as a lower-priority task: in real time they wait for the control cycle's
slack (``EcuNode._run_cycle(..., diag_until)``), at most ``MAX_DEFER_NS`` (20 ms); in lock-step
(no ``diag_until``) they are served in the cycle the request completes, as before."""

from __future__ import annotations

import can
import pytest

from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.ecu.config import EcuConfig
from hil_suspension.ecu.diag.ecu import MAX_DEFER_NS
from hil_suspension.ecu.node import EcuNode
from hil_suspension.runtime import BusConfig

PLAIN = str(packaged_dbc(PLAIN_DBC))


class Sent:
    """A bus that keeps what is sent."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        self.frames.append(msg)


def read_mode_request(node: EcuNode) -> can.Message:
    """ReadDataByIdentifier 0xFD00 (mode) as one padded single frame to the ECU's physical ID."""
    return can.Message(arbitration_id=node.diag.phys_id, data=bytes((0x03, 0x22, 0xFD, 0x00, 0xCC, 0xCC, 0xCC, 0xCC)),
                       is_extended_id=False)


def answers(node: EcuNode, bus: Sent) -> list[bytes]:
    return [bytes(m.data) for m in bus.frames if m.arbitration_id == node.diag.resp_id]


def test_a_request_waits_for_slack_and_is_served_within_the_deferral_limit(tmp_path):
    with EcuNode(EcuConfig(dbc=PLAIN, result=str(tmp_path / "ecu.npz")), BusConfig("virtual", "test-diag-defer")) as node:
        bus = Sent()
        now = [10_000_000_000]
        node.diag.clock = lambda: now[0]
        node.diag.on_frame(read_mode_request(node))
        step = MAX_DEFER_NS // 3 + 1_000_000  # cycles that overrun (7 ms each): the limit is a time, not a count
        for k in range(3):
            node._run_cycle(bus, 0, diag_until=0)  # the slack's end is long past: deferred
            assert answers(node, bus) == [], k
            now[0] += step
        assert node.diag.deferred == 3
        assert node.core.cycles == 3  # the control cycles ran, each with its command
        node._run_cycle(bus, 0, diag_until=0)  # 21 ms waited: served anyway
        (answer,) = answers(node, bus)
        assert answer[:4] == bytes((0x04, 0x62, 0xFD, 0x00))  # positive response, DID echoed, one data byte
        assert node.diag.report()["deferred_cycles"] == 3
        # nothing waiting: cycles without slack defer nothing and count nothing
        node._run_cycle(bus, 0, diag_until=0)
        assert node.diag.deferred == 3
        # the next request waits afresh (its wait starts when it came, not at the first one's)
        node.diag.on_frame(read_mode_request(node))
        now[0] += 10 * MAX_DEFER_NS
        node._run_cycle(bus, 0, diag_until=0)
        assert len(answers(node, bus)) == 1 and node.diag.deferred == 4
        now[0] += MAX_DEFER_NS - 1
        node._run_cycle(bus, 0, diag_until=0)
        assert len(answers(node, bus)) == 1 and node.diag.deferred == 5
        now[0] += 1
        node._run_cycle(bus, 0, diag_until=0)
        assert len(answers(node, bus)) == 2


def test_with_slack_or_in_lockstep_a_request_is_answered_in_its_cycle(tmp_path):
    with EcuNode(EcuConfig(dbc=PLAIN, result=str(tmp_path / "ecu.npz")), BusConfig("virtual", "test-diag-defer-2")) as node:
        for until in (None, 2 ** 62):  # lock-step; real time with the slack's end ahead
            bus = Sent()
            node.diag.on_frame(read_mode_request(node))
            node._run_cycle(bus, 0, diag_until=until)
            assert [a[:4] for a in answers(node, bus)] == [bytes((0x04, 0x62, 0xFD, 0x00))], until
        assert node.diag.deferred == 0


def test_real_time_loops_run_with_a_short_gil_switch_interval_and_restore_it():
    import sys

    from hil_suspension.runtime.node import REALTIME_SWITCH_S, realtime_switch_interval

    before = sys.getswitchinterval()
    with realtime_switch_interval():
        assert sys.getswitchinterval() == pytest.approx(REALTIME_SWITCH_S) and REALTIME_SWITCH_S < before
    assert sys.getswitchinterval() == before
    # two nodes in one process (threads), the first to enter leaving first: the interval still comes back
    first, second = realtime_switch_interval(), realtime_switch_interval()
    first.__enter__()
    second.__enter__()
    first.__exit__(None, None, None)
    assert sys.getswitchinterval() == pytest.approx(REALTIME_SWITCH_S)  # the second node still runs
    second.__exit__(None, None, None)
    assert sys.getswitchinterval() == before
