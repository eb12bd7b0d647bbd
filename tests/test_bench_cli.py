"""hil bench, sweep, paper and replay as a user meets them: every numeric flag checked up front (one
error line naming the flag and its range, exit 2), a replay that does not fit its emulated bit rate
refused, a sweep's value count limited, and each --json holding the numbers printed."""

from __future__ import annotations

import json
import re

import can
import numpy as np
import pytest

from hil_suspension.benchmarks import attack, busload, compute, latency, loop, secoc
from hil_suspension.benchmarks import ecu as ecu_bench
from hil_suspension.benchmarks.common import BenchArgumentError, Limit
from hil_suspension.canlog.replay import ReplayConfigError, check_fits, plan_replay
from hil_suspension.cli import main
from hil_suspension.sim import sweep

# (bench, flag, its limit): every numeric flag of every benchmark
FLAGS = [
    *(("offline", f"--{k.replace('_', '-')}", lim) for k, lim in compute.OFFLINE_LIMITS.items()),
    ("ecu", "--cycles", ecu_bench.ECU_LIMITS["cycles"]),
    *(("loop", f"--{k.replace('_', '-')}", lim) for k, lim in loop.LIMITS.items()),
    *(("latency", f"--{k.replace('_', '-')}", lim) for k, lim in latency.LIMITS.items()),
    *(("busload", f"--{k.replace('_', '-')}", lim) for k, lim in busload.LIMITS.items()),
    ("secoc", "--frames", secoc.LIMITS["n"]), ("secoc", "--forgeries", secoc.LIMITS["forgeries"]),
    ("attack", "--frames", attack.LIMITS["frames"]), ("attack", "--duration", attack.LIMITS["duration"]),
]


def _bad_values(limit: Limit) -> list[str]:
    bad = ["-1", "1e12" if not limit.whole else "1000000000000"]
    if limit.low > 0 or limit.above:
        bad.append("0")
    if not limit.whole:
        bad += ["nan", "inf"]
    return bad


def one_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    assert captured.out == "" and len(err) == 1, captured
    return err[0]


@pytest.mark.parametrize("bench,flag,limit", FLAGS, ids=[f"{b} {f}" for b, f, _ in FLAGS])
def test_every_numeric_bench_flag_is_checked_before_the_benchmark_runs(capsys, bench, flag, limit):
    for value in _bad_values(limit):
        err = one_error(capsys, ["bench", bench, flag, value])
        assert err == f"error: {flag} must be {limit.describe()}, got {float(value) if not limit.whole else int(value)!r}"
        if limit.unit:
            assert limit.unit in err


def test_a_whole_number_flag_given_nan_is_the_parsers_one_line(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", "loop", "--rounds", "nan"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == (
        "error: hil bench loop: argument --rounds: invalid int value: 'nan' (see hil bench loop --help)\n")


def test_the_ranges_read_as_words_with_their_units():
    assert ecu_bench.ECU_LIMITS["cycles"].describe() == "a whole number from 1000 to 200000 cycles"
    assert compute.OFFLINE_LIMITS["ivp_slice"].describe() == "more than 0 and at most 3600 s"
    assert busload.LIMITS["gap_ms"].describe() == "from 0.01 to 1000 ms"


def test_cross_checks_of_the_loop_and_offline_benchmarks(capsys):
    assert one_error(capsys, ["bench", "loop", "--spin-us", "1000"]) == (
        "error: --spin-us must be below --period-us (1000 us), got 1000 us")
    assert one_error(capsys, ["bench", "loop", "--loops", "1000000"]) == (
        "error: --rounds 4 x 2 x --loops 1000000 x --period-us 1000 us is 8000 s of wake-ups; at most 3600 s")
    assert one_error(capsys, ["bench", "loop", "--cpu", "4095"]).startswith(
        "error: --cpu 4095 is not a CPU this process may run on; choose from [")
    assert one_error(capsys, ["bench", "offline", "--duration", "3600", "--dt", "0.0001"]) == (
        "error: --duration 3600 s at --dt 0.0001 s is 36000000 steps; allowed: 2 to 4000000 (each step's "
        "outputs are kept in memory)")


def test_the_library_checks_its_arguments_by_their_own_names():
    with pytest.raises(BenchArgumentError, match=r"^cycles must be a whole number from 1000 to 200000 cycles, got 0$"):
        ecu_bench.bench_ecu(cycles=0)
    with pytest.raises(BenchArgumentError, match=r"^n must be a whole number from 1 to 1000000 frames, got -1$"):
        secoc.bench_secoc(n=-1)
    with pytest.raises(BenchArgumentError, match=r"^ivp_slice must be more than 0 and at most 3600 s, got -1$"):
        compute.bench_offline(ivp_slice=-1)


def test_bench_secoc_json_holds_the_numbers_printed(capsys):
    assert main(["bench", "secoc", "--frames", "50", "--forgeries", "50"]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0].startswith("hil bench secoc: SecOC 24-bit MAC") and text[0].endswith("50 frames")
    assert main(["bench", "secoc", "--frames", "50", "--forgeries", "50", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["bench"] == "secoc" and rep["frames"] == 50 and rep["forgeries"] == 50
    assert f"accepted {rep['forged_accepted']} of 50" in text[3]


def test_bench_ecu_smallest_size_json_holds_the_numbers_printed(capsys):
    assert main(["bench", "ecu", "--cycles", "1000", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["bench"] == "ecu" and rep["overall"]["cycles"] == 800  # after 200 warm-up cycles
    assert rep["target_p99_us"]["measured"] == rep[rep["target_p99_us"]["phase"]]["p99_us"]


# -- replay ------------------------------------------------------------------------------------------------------


@pytest.fixture
def log3(tmp_path):
    path = tmp_path / "three.log"
    path.write_text("(1.000) vcan0 100#0000000000000000\n(1.001) vcan0 101#0000000000000000\n(1.002) vcan0 102#00\n")
    return path


def test_replay_refuses_a_log_that_does_not_fit_the_emulated_bit_rate(capsys, log3):
    err = one_error(capsys, ["replay", str(log3), "-i", "virtual", "-c", "h4-fit", "--emulate-bitrate", "1"])
    # 135 + 135 + 65 worst-case bits in the replay's 3 ms (its span and one mean interval)
    assert err == ("error: the log's 3 frames need 11166666.7 % of 1 bit/s at speed 1 (335.000 s of worst-case "
                   "transmission time in 0.003 s): they do not fit; emulate at least 111667 bit/s, or replay at "
                   "a lower speed")
    assert "need 111.7 % of 200000 bit/s at speed 2 " in one_error(capsys, ["replay", str(log3), "-i", "virtual", "--speed", "2",
                                                "--emulate-bitrate", "200000"])


def test_the_fit_check_scales_with_speed_and_passes(log3):
    slow = check_fits(plan_replay(log3, 0.5), 200_000)
    assert slow["min_bitrate"] == 55834 and slow["load"] == pytest.approx(335 / 200_000 / 0.006)
    with pytest.raises(ReplayConfigError, match="need 111.7 % of 100000 bit/s at speed 1 "):
        check_fits(plan_replay(log3), 100_000)


@pytest.mark.parametrize("flags,message", [
    (["--speed", "0"], "error: --speed must be > 0, got 0.0"),
    (["--speed", "-1"], "error: --speed must be > 0, got -1.0"),
    (["--speed", "nan"], "error: --speed must be a finite number, got nan"),
    (["--speed", "inf"], "error: --speed must be a finite number, got inf"),
    (["--loop", "0"], "error: --loop must be >= 1, got 0"),
    (["--loop", "10000000"], "error: replay loop count 10000000 x 3 frames is 30000000 frames; at most 10000000 "
                             "are planned at once (the plan is kept in memory)"),
])
def test_replay_speed_and_loop_are_checked(capsys, log3, flags, message):
    assert one_error(capsys, ["replay", str(log3), "-i", "virtual", *flags]) == message


def test_replay_json_holds_the_numbers_printed(capsys, log3):
    with can.Bus(interface="virtual", channel="h4-json", ignore_config=True):
        assert main(["replay", str(log3), "-i", "virtual", "-c", "h4-json", "--fast", "--emulate-bitrate",
                     "500000"]) == 0
        line = capsys.readouterr().out
        assert main(["replay", str(log3), "-i", "virtual", "-c", "h4-json", "--emulate-bitrate", "500000",
                     "--json"]) == 0
        rep = json.loads(capsys.readouterr().out)
    assert line.startswith("hil replay: 3 of 3 frames in ")
    assert rep["sent"] == rep["planned"] == 3 and rep["reason"] == "done" and not rep["fast"]
    assert rep["emulated_load_pct"] == pytest.approx(100 * 335 / 500_000 / 0.003)


def test_replay_progress_is_called_once_a_frame():
    from hil_suspension.canlog.replay import play, schedule
    from hil_suspension.runtime import FakeClock

    msgs = [can.Message(timestamp=t, arbitration_id=0x100) for t in (0.0, 0.5, 1.0)]
    ticks = []
    stats = play(schedule(msgs), lambda m: None, FakeClock(), progress=ticks.append)
    assert stats.sent == 3 and ticks == [1, 1, 1]


# -- sweep -------------------------------------------------------------------------------------------------------


def test_sweep_value_count_is_limited_by_the_batch_memory(capsys, tmp_path):
    limit = sweep.max_values("quarter", ("normal", "iwm"))
    assert limit == sweep.MAX_BATCH_BYTES // (2 * sweep.scenario_bytes("quarter")) - 1 and 1000 < limit < 3000
    err = one_error(capsys, ["sweep", "--values", "0:8000:100000000", "--out", str(tmp_path)])
    assert err == (f"error: --values 0:8000:100000000: 100000000 values is more than a quarter-car sweep takes "
                   f"({limit}): the 2 variant(s) of a batch are simulated together, about 0.3 MB a value and "
                   f"variant, and a batch is kept under 1 GiB; sweep fewer values or in parts")
    with pytest.raises(sweep.SweepError, match=r"^gain values: 5000 values is more than a half-car sweep"):
        sweep.sweep(list(range(5000)), model="half")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("spec,message", [
    ("8000:0:5", "start 8000 is above stop 0; give the range from low to high, 0:8000:5"),
    ("5:5:3", "start and stop are both 5, a step of 0; give one value as 5, or a range from low to high"),
    ("0:8000:1", "a range needs count >= 2 (its two ends); give one value as 0"),
])
def test_sweep_reversed_and_empty_ranges(capsys, tmp_path, spec, message):
    assert one_error(capsys, ["sweep", "--values", spec, "--out", str(tmp_path)]) == f"error: --values {spec}: {message}"


def test_sweep_and_paper_refuse_runs_too_long_to_hold(capsys, tmp_path):
    assert one_error(capsys, ["sweep", "--duration", "1e6", "--out", str(tmp_path)]) == (
        "error: duration 1e+06 s at dt 0.001 s is 1000000000 steps; at most 10000000 (10000 s at this dt): "
        "every step of the road is kept in memory")
    assert "at most 500000 (500 s at this dt): every case's outputs" in one_error(
        capsys, ["paper", "--duration", "501", "--out", str(tmp_path)])


def test_sweep_json_holds_the_numbers_printed(capsys, tmp_path):
    argv = ["sweep", "--values", "0,4000", "--road", "paper", "--duration", "0.3", "--out", str(tmp_path)]
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert main(argv + ["--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert lines[0] == ("hil sweep: groundhook c_grd over 2 values from 0 to 4000, quarter car (normal, iwm) on "
                        "1 road(s), 0.3 s each at dt 1 ms and 20 m/s: 0 of 4 loops unstable (not simulated)")
    passive = rep["roads"]["paper"]["variants"]["normal"]["passive"]["metrics"]
    assert f"tire_deflection_rms {passive['tire_deflection_rms'] * 1e3:.3f} mm" in lines[1]
    assert rep["files"]["png"].endswith(".png") and rep["values"] == [0.0, 4000.0]


def test_paper_json_and_first_line(capsys, tmp_path):
    argv = ["paper", "--road", "paper", "--duration", "0.3", "--window", "0.1", "--out", str(tmp_path)]
    assert main(argv) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert main(argv + ["--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    held = sum(c["holds"] for c in rep["claims"])
    ranged = sum("gain_range" in c for c in rep["claims"])
    transient = sum("judged_on_transient" in c for c in rep["claims"])
    assert (ranged, transient) == (4, 2)  # the two sky-hook claims per model; ground-hook at the paper's half-car gain
    assert re.fullmatch(rf"hil paper: {held} of {len(rep['claims'])} claims of the paper hold \({ranged} judged by "
                        rf"gain range, {transient} on a transient\); 9 cases \(quarter "
                        r"and half car\) on 1 road\(s\) \(paper\), 0.3 s each at dt 1 ms and 20 m/s", first)
    assert len(rep["figures"]) == 7 and all((tmp_path / f).is_file() for f in rep["figures"])


def test_bench_help_has_the_ranges_and_no_developer_notes():
    import argparse

    from hil_suspension.cli import build_parser

    bench = next(a for a in build_parser("bench")._actions if isinstance(a, argparse._SubParsersAction)).choices["bench"]
    subs = next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction)).choices
    text = " ".join(subs["ecu"].format_help().split())
    assert "a whole number from 1000 to 200000 cycles (default 20000)" in text
    assert "dict entry" not in bench.format_help()


def test_replay_refuses_frames_at_one_instant_that_take_long_to_send(tmp_path, capsys):
    # the first frames of a lock-step run's log share one stamp: no schedule, but 3 frames at 1 bit/s take minutes
    log = tmp_path / "instant.log"
    log.write_text("(5.0) vcan0 100#0000000000000000\n(5.0) vcan0 101#0000000000000000\n(5.0) vcan0 102#00\n")
    err = one_error(capsys, ["replay", str(log), "-i", "virtual", "--emulate-bitrate", "1"])
    assert err == ("error: the log's 3 frames are all stamped at one instant; at 1 bit/s they take 335.000 s to send "
                   "back to back (at most 1 s is replayed so): emulate a higher bit rate")
    assert check_fits(plan_replay(log), 500_000)["load"] is None  # 0.7 ms back to back: played


def test_busload_compare_is_exact_in_total_and_allows_a_frame_across_each_interval_edge():
    # five intervals of canbusload; our frames in log order: two senders on two CPUs can reach the two
    # sockets in different orders, so one frame of 100 bits and one of 120 swap sides of an edge
    t = np.arange(20) * 0.25
    bits = np.array([100, 120] * 10)
    rows = [{"frames": 4, "bits": int(bits[4 * k:4 * k + 4].sum()), "payload": 0, "percent": 0} for k in range(5)]
    assert busload.compare(rows, t, bits, 500_000)["bits_identical"]
    swapped = [dict(r) for r in rows]
    swapped[1]["bits"] += 20  # canbusload saw the 120-bit frame of interval 2 in interval 1 ...
    swapped[2]["bits"] -= 20  # ... and the 100-bit one of interval 1 in interval 2
    c = busload.compare(swapped, t, bits, 500_000)
    assert not c["bits_identical"] and c["bits_within_edge_frames"]
    assert c["total_bits_ours"] == c["total_bits_canbusload"]
    wrong = [dict(r) for r in rows]
    wrong[2]["bits"] += 300  # more than a frame at each edge: a real difference
    assert not busload.compare(wrong, t, bits, 500_000)["bits_within_edge_frames"]
