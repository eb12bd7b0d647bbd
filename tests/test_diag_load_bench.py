"""hil bench diag-load's pieces, without timing anything: the rounds interleave, the ratio and the verdict
come from the rounds' recorded lateness, the lock-step comparison finds a difference, the tester counts
what it sent (the benchmark itself is run by hand, on the host and with --vm)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import udsoncan

from hil_suspension.benchmarks import diag_load
from hil_suspension.benchmarks.diag_load import (TARGET_RATIO, DiagLoadBenchError, DiagTester, bench_diag_load,
                                                 compare_lockstep, round_plan, timing_summary)
from hil_suspension.benchmarks.uds import BitCompare
from hil_suspension.cli import main


def _report(p50_us: float, p99_us: float) -> SimpleNamespace:
    data = {"ecu": {"cycles": 1500, "loop": {"missed": 2, "overruns": 1}}}
    return SimpleNamespace(timing={"ecu_lateness": {"count": 1000, "dropped": 0, "p50_us": p50_us, "p99_us": p99_us,
                                                    "p99_9_us": 2 * p99_us, "max_us": 3 * p99_us}},
                           to_dict=lambda: data)


def test_rounds_interleave_and_the_verdict_comes_from_their_lateness():
    assert round_plan(3) == ["A", "B", "A", "B", "A", "B"]
    p99 = iter([100.0, 104.0, 120.0, 126.0, 80.0, 92.0])  # B/A per pair: 1.04, 1.05, 1.15
    seen = []

    def fake_run(scenario, bus, out, traffic, contract):
        seen.append((out.name, traffic, scenario.plant.mode, scenario.plant.duration))
        tester = None if traffic is None else {"sent": 7, "answered": 6, "negative": 1, "unanswered": 0}
        return _report(10.0 if traffic is None else 11.0, next(p99)), tester

    report, lines = bench_diag_load(rounds=3, duration=1.5, rate=5.0, lockstep_duration=0.0, run=fake_run)
    assert [s[0] for s in seen] == ["rt-00-A", "rt-01-B", "rt-02-A", "rt-03-B", "rt-04-A", "rt-05-B"]
    assert [s[1] for s in seen] == [None, {"rate": 5.0, "tester_present_s": 2.0}] * 3
    assert {(s[2], s[3]) for s in seen} == {("realtime", 1.5)}
    t = report["timing"]
    assert t["pair_p99_ratios"] == pytest.approx([1.04, 1.05, 1.15])
    assert t["pooled_p99_ratio"] == pytest.approx(322.0 / 300.0) and t["pooled_p50_ratio"] == pytest.approx(1.1)
    assert t["pair_ratio_min"] == pytest.approx(1.04) and t["pair_ratio_max"] == pytest.approx(1.15)
    assert t["a_p99_spread"] == pytest.approx(1.5) and t["pass"] and report["pass"]
    assert report["requests_answered"] == 18 and report["lockstep"] is None
    assert {(r["lateness"]["cycles"], r["lateness"]["missed"]) for r in report["rounds"]} == {(1500, 2)}
    assert t["missed_periods"] == {"A": 6, "B": 6}
    assert "PASS" in lines[-1] and any("1.04, 1.05, 1.15" in line for line in lines)


def test_the_nodes_real_time_priority_reaches_every_round_and_the_grant_is_reported():
    seen = []

    def fake_run(scenario, bus, out, traffic, contract):
        seen.append((scenario.plant.rt.priority, scenario.ecu.rt.priority))
        rep = _report(10.0, 100.0)
        data = {**rep.to_dict(), "rt": {n: {"granted": {"policy": "FIFO", "priority": 50}} for n in ("plant", "ecu")}}
        rep.to_dict = lambda: data
        return rep, None if traffic is None else {"sent": 1, "answered": 1, "negative": 0, "unanswered": 0}

    report, lines = bench_diag_load(rounds=1, duration=1.0, lockstep_duration=0.0, rt_priority=50, run=fake_run)
    assert seen == [(50, 50)] * 2 and report["rt_priority"] == 50
    assert [r["rt"] for r in report["rounds"]] == [{"plant": "FIFO 50", "ecu": "FIFO 50"}] * 2
    assert "nodes' scheduling: ecu FIFO 50, plant FIFO 50" in lines[0]


def test_the_pooled_ratio_above_the_target_is_a_miss():
    rounds = [{"kind": k, "lateness": {"p50_us": 10.0, "p99_us": v}} for k, v in (("A", 100.0), ("B", 111.0))]
    assert timing_summary(rounds)["pooled_p99_ratio"] == pytest.approx(1.11) and 1.11 > TARGET_RATIO
    assert not timing_summary(rounds)["pass"] and timing_summary(rounds, target=1.2)["pass"]
    with pytest.raises(DiagLoadBenchError, match="at least one A"):
        timing_summary(rounds[:1])


def _run(force: float = 10.0, frame: bytes = b"\x01\x02", metric: float = 0.25) -> dict:
    forces = [np.array([force, -force]).tobytes(), np.array([0.0, 1.0]).tobytes()]
    return {"metrics": {"body_accel_rms": metric, "tire_deflection_rms_front": 1e-3},
            "commands": [b"\x00\x00", frame, b"\x03\x04"], "forces": forces}


def test_the_lockstep_comparison_finds_any_difference():
    same = compare_lockstep(_run(), _run())
    assert same["bit_for_bit"] and same["metrics_compared"] == 2 and same["command_frames"] == (3, 3)
    ulp = compare_lockstep(_run(), _run(metric=np.nextafter(0.25, 1.0)))
    assert not ulp["bit_for_bit"] and ulp["metrics_differing"] == ["body_accel_rms"]
    frame = compare_lockstep(_run(), _run(frame=b"\x01\x03"))
    assert not frame["bit_for_bit"] and frame["command_frames_differing"] == 1
    assert frame["first_differing_command_frame"] == 1
    force = compare_lockstep(_run(), _run(force=np.nextafter(10.0, 0.0)))
    assert not force["bit_for_bit"] and force["first_differing_force_record"] == 0
    shorter = _run()
    shorter["commands"] = shorter["commands"][:2]
    assert not compare_lockstep(_run(), shorter)["bit_for_bit"]  # a frame missing is a difference too
    check = BitCompare()
    assert not check.compare((0.0, 1.0), (-0.0, 1.0)) and check.compare(float("nan"), float("nan"))
    assert (check.compared, check.mismatches, check.first) == (2, 1, 0)


def test_the_tester_counts_answers_negative_answers_and_time_outs():
    tester = DiagTester(lambda: None)
    negative = udsoncan.Response(udsoncan.services.TesterPresent, code=0x22)

    def refused(cl):
        raise udsoncan.exceptions.NegativeResponseException(negative)

    def silent(cl):
        raise udsoncan.exceptions.TimeoutException("no answer")

    for send in (lambda cl: None, lambda cl: None, refused, silent):
        tester._send(None, "0x3E", send)
    stats = tester.stats()
    assert (stats["sent"], stats["answered"], stats["negative"], stats["unanswered"]) == (4, 2, 1, 1)
    assert stats["round_trip"] is not None and stats["unanswered_by_request"] == {"0x3E": 1}
    assert diag_load.REQUESTS and len({name for name, _ in diag_load.REQUESTS}) == len(diag_load.REQUESTS)


def test_a_bad_rate_is_one_error_line(capsys):
    assert main(["bench", "diag-load", "--rate", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --rate must be more than 0 and at most 500 requests/s, got 0.0"]


@pytest.mark.parametrize("key", sorted(diag_load.LIMITS))
def test_every_numeric_flag_is_checked_before_anything_runs(key, capsys):
    flag = "--" + key.replace("_", "-")
    assert main(["bench", "diag-load", flag, "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {flag} must be ")
