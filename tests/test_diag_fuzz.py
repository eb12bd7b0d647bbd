"""A small fuzz of UDS requests over ISO-TP (the 100 000-request run is ``hil bench uds-fuzz``), and
the fuzz's rule checker itself against hand-written answers (so a checker that accepts anything fails)."""

from __future__ import annotations

from hil_suspension.benchmarks.uds import fuzz_uds, violations_of


def test_small_fuzz_breaks_no_rule_and_leaves_the_loop_bit_for_bit():
    r = fuzz_uds(120, seed=7, idle_cycles=20)
    assert r["violations"] == {} and r["command_mismatches"] == 0, r["examples"]
    assert r["multi_frame"] > 0 and r["outcomes"]["positive"] > 0 and r["outcomes"]["none"] > 0
    assert {"nrc_0x11", "nrc_0x12", "nrc_0x13", "nrc_0x7F"} <= set(r["outcomes"])


def test_rule_checker_flags_wrong_answers():
    assert violations_of(b"\x85\x01", None, False, 1) == ["no NRC 0x11 for an unsupported service"]
    assert violations_of(b"\x85\x01", None, True, 1) == []
    assert violations_of(b"\x22\x12\x34", b"\x7f\x22\x31", True, 1) == ["NRC 0x31 sent to a functional request"]
    assert violations_of(b"\x27\x01", b"\x67\x01\x00\x00\x00\x01", False, 1) == [
        "positive response where an NRC is prescribed"]
    assert violations_of(b"\x3e\x80", b"\x7e\x00", False, 1) == [
        "positive response despite suppressPosRspMsgIndicationBit"]
    assert violations_of(b"\x10\x03\x00", b"\x7f\x10\x12", False, 1) == ["NRC 0x12 where 0x13 is prescribed"]
    assert violations_of(b"\x3e\x00", b"\x7f\x3e\x35", False, 1) == ["NRC 0x35 not listed for service 0x3E"]
    assert violations_of(b"\x22\xfd\x00", b"\x62\xfd\x00\x01", False, 1) == []
