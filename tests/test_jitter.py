"""``hil jitter``: period statistics, counter gaps and bus load from exact timestamps and real log files."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

from hil_suspension.dbc import Axle, Codec, Contract, SensorFrame
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.runtime.canbits import exact_bits, fd_exact_bits, fd_worst_case_bits
from hil_suspension import cli
from hil_suspension.canlog.jitter import DbcInfo, LogFrames, analyze, bus_load, counter_gaps, interval_stats, read_frames
from hil_suspension.canlog.jitter_report import histogram_figure, report_lines

# -- pure functions on exact timestamps ------------------------------------------------------------


def test_interval_stats_on_a_schedule_with_one_late_and_one_missing_frame():
    # 1 ms cycle; frame 5 is 0.3 ms late, frame 9 is missing (a 2 ms interval)
    t = np.arange(12) * 1e-3
    t[5] += 0.3e-3
    t = np.delete(t, 9)
    s = interval_stats(t, cycle_s=1e-3)
    # intervals (ms): 1,1,1,1,1.3,0.7,1,1,2,1  -> sorted: 0.7, 1 x7, 1.3, 2
    assert s["count"] == 11 and s["cycle_ms"] == pytest.approx(1.0)
    assert s["min_ms"] == pytest.approx(0.7) and s["max_ms"] == pytest.approx(2.0)
    assert s["p50_ms"] == pytest.approx(1.0)
    assert s["mean_ms"] == pytest.approx(11 / 10)  # 11 ms over 10 intervals
    assert s["rate_error_pct"] == pytest.approx((1.0 / 1.1 - 1) * 100)
    assert s["late"] == 1  # only the 2 ms interval is > 1.5 ms
    assert s["missing"] == 1
    # cycle-to-cycle: |diff| of 1,1,1,1,1.3,0.7,1,1,2,1 = 0,0,0,.3,.6,.3,0,1,1
    assert s["jitter_max_ms"] == pytest.approx(1.0)
    assert s["jitter_p50_ms"] == pytest.approx(0.3)
    assert s["jitter_rms_ms"] == pytest.approx(np.sqrt((0.09 + 0.36 + 0.09 + 1 + 1) / 9))


def test_interval_stats_counts_several_missing_frames_in_one_gap():
    t = np.array([0.0, 10e-3, 50e-3, 60e-3])  # 10 ms cycle; 3 frames missing before 50 ms
    s = interval_stats(t, cycle_s=10e-3)
    assert s["missing"] == 3 and s["late"] == 1


def test_interval_stats_without_a_cycle_or_with_one_frame():
    s = interval_stats(np.array([0.0, 0.002, 0.005]))
    assert s["p50_ms"] == pytest.approx(2.5) and s["late"] is None and s["rate_error_pct"] is None
    one = interval_stats(np.array([1.0]), cycle_s=1e-3)
    assert one["count"] == 1 and one["p50_ms"] is None


def test_counter_gaps():
    c = np.r_[np.arange(16), [0, 1, 3, 3, 4, 9]]  # wraps 15 -> 0; 1 -> 3 loses one; 3, 3 repeats; 4 -> 9 loses 4
    g = counter_gaps(c, 16)
    assert g["frames"] == 22 and g["gaps"] == 2 and g["lost"] == 1 + 4 and g["repeated"] == 1
    assert g["in_order"] == 21 - 3


def test_bus_load_by_hand():
    t = np.array([0.0, 0.5e-3, 1.0e-3])  # span 1 ms = 500 bits at 500 kbit/s
    ids = np.array([1, 2, 1])
    worst = np.array([135, 115, 135])
    exact = np.array([120, 100, 110])
    b = bus_load(t, ids, worst, exact, 500_000)
    assert b["worst"] == pytest.approx(385 / 500) and b["exact"] == pytest.approx(330 / 500)
    assert b["per_id"][1]["worst"] == pytest.approx(270 / 500) and b["per_id"][2]["exact"] == pytest.approx(100 / 500)


# -- analysis of encoded frames --------------------------------------------------------------------


#: the two packaged contracts: the plain one (classical 6-byte sensor frames) and the secured default
#: (12-byte CAN FD sensor frames with bit-rate switch); the DBC path for DbcInfo.load (None: packaged default)
CONTRACTS = {"plain": packaged_dbc(PLAIN_DBC), "secured": None}


def _codec(contract: str) -> Codec:
    return Codec(Contract.load_plain() if contract == "plain" else Contract.load())


def _exact(m: can.Message) -> tuple[int, int]:
    """(all bits, data-phase bits) of one frame, exact stuffing."""
    if m.is_fd:
        f = fd_exact_bits(m.arbitration_id, bytes(m.data), m.is_extended_id, m.bitrate_switch)
        return f.total, f.data
    return exact_bits(m.arbitration_id, bytes(m.data), m.is_extended_id), 0


def _sensor_traffic(n: int = 40, drop: int | None = 17, foreign: bool = True,
                    contract: str = "plain", period: float = 1e-3) -> list[can.Message]:
    codec = _codec(contract)
    msgs = []
    for k in range(n):
        if k == drop:
            continue
        for axle, dt in ((Axle.FRONT, 0.0), (Axle.REAR, 100e-6)):
            m = codec.encode(SensorFrame(axle, k & 0xF, 0.1 * k, -0.2 * k))
            m.timestamp = 1000.0 + k * period + dt * period / 1e-3
            msgs.append(m)
    if foreign:
        for k in range(4):
            msgs.append(can.Message(timestamp=1000.0 + k * 7e-3, arbitration_id=0x1ABCDE, is_extended_id=True,
                                    data=b"\x01\x02"))
    msgs.sort(key=lambda m: m.timestamp)
    return msgs


@pytest.mark.parametrize("contract", ["plain", "secured"])
def test_analyze_finds_the_dropped_sample_in_period_and_counter(contract):
    msgs = _sensor_traffic(contract=contract)
    rep = analyze(LogFrames.from_messages(msgs), DbcInfo.load(CONTRACTS[contract]), 500_000)
    front = rep["ids"]["0x100"]
    assert front["name"] == "SENS_FRONT" and front["count"] == 39 and front["cycle_ms"] == pytest.approx(1.0)
    assert front["missing"] == 1 and front["late"] == 1
    cnt = front["counters"]["SENS_FRONT_CNT"]
    assert cnt["gaps"] == 1 and cnt["lost"] == 1 and cnt["repeated"] == 0 and cnt["modulo"] == 16
    foreign = rep["ids"]["0x001ABCDE"]
    assert foreign["name"] is None and foreign["extended"] and foreign["cycle_ms"] is None
    assert foreign["p50_ms"] == pytest.approx(7.0) and foreign["missing"] is None and foreign["counters"] == {}
    # bus load: exact bits summed frame by frame, over the span of the whole log; CAN FD data phases
    # (the secured sensor frames, bit-rate switch) at the default 2 Mbit/s data rate
    span = max(m.timestamp for m in msgs) - min(m.timestamp for m in msgs)
    bits = sum(_exact(m)[0] for m in msgs)
    data = sum(_exact(m)[1] for m in msgs)
    assert rep["bus_load"]["bits_exact"] == bits
    assert rep["bus_load"]["exact_pct"] == pytest.approx(
        100 * ((bits - data) / 500_000 + data / 2_000_000) / span)
    # worst case by hand: a classical 6-byte frame 115 bits, the 2-byte extended foreign frame 80 + 20;
    # a 12-byte CAN FD frame with BRS 32 nominal bits (SOF .. BRS, 3 stuff bits, ACK, EOF, IFS) and
    # 155 data-phase bits (ESI, DLC, 96 data bits, 26 stuff bits, stuff count, CRC-17, fixed stuff
    # bits, CRC delimiter)
    sensor_nominal, sensor_data = (115, 0) if contract == "plain" else (32, 155)
    assert rep["bus_load"]["bits_worst"] == 78 * (sensor_nominal + sensor_data) + 4 * (80 + 20)
    worst_s = (78 * sensor_nominal + 4 * (80 + 20)) / 500_000 + 78 * sensor_data / 2_000_000
    assert rep["bus_load"]["worst_pct"] == pytest.approx(100 * worst_s / span)
    assert rep["fd_frames"] == (0 if contract == "plain" else 78)


# -- real log files -------------------------------------------------------------------------------------

CANDUMP_L = """\
(1700000000.000000) can0 100#0F0A00000000
(1700000000.001000) can0 100#0F0A00000000
(1700000000.002000) can0 123#112233
(1700000000.002100) can0 12345678#1122334455667788
(1700000000.003000) can0 100#0F0A00000000
"""


def test_hand_written_candump_log_through_the_cli(tmp_path, capsys):
    log = tmp_path / "hand.log"
    log.write_text(CANDUMP_L)
    assert cli.main(["jitter", str(log), "--json", "--bitrate", "500000"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frames"] == 5
    # golden exact lengths from can-utils canframelen.c: 106, 72, 134 bits
    assert rep["bus_load"]["bits_exact"] == 3 * 106 + 72 + 134
    # epoch timestamps as float64 resolve about 0.2 us: the span is 3 ms to within 1e-4
    assert rep["bus_load"]["exact_pct"] == pytest.approx(100 * (3 * 106 + 72 + 134) / (500_000 * 3e-3), rel=1e-4)
    assert rep["ids"]["0x100"]["p50_ms"] == pytest.approx(1.5, abs=1e-3)  # intervals 1 and 2 ms
    assert rep["ids"]["0x100"]["missing"] == 1 and rep["ids"]["0x100"]["late"] == 1  # the 2 ms interval
    assert rep["ids"]["0x12345678"]["extended"] is True


@pytest.mark.parametrize("contract", ["plain", "secured"])
@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_logs_written_by_python_can_writers(tmp_path, suffix, contract):
    msgs = _sensor_traffic(n=30, drop=None, foreign=False, contract=contract)
    path = tmp_path / f"run{suffix}"
    with can.Logger(str(path)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    frames = read_frames(path)
    assert frames.t.size == len(msgs)
    rep = analyze(frames, DbcInfo.load(CONTRACTS[contract]), 1_000_000)
    front = rep["ids"]["0x100"]
    assert front["count"] == 30 and front["missing"] == 0 and front["counters"]["SENS_FRONT_CNT"]["gaps"] == 0
    assert front["p50_ms"] == pytest.approx(1.0, abs=2e-3)  # .asc keeps 4-6 decimals
    assert rep["fd_frames"] == sum(m.is_fd for m in msgs)  # the writers keep CAN FD and BRS
    assert rep["bus_load"]["bits_exact"] == sum(_exact(m)[0] for m in msgs)


def test_png_of_the_histograms(tmp_path, capsys):
    log = tmp_path / "hand.log"
    log.write_text(CANDUMP_L)
    png = tmp_path / "hist.png"
    assert cli.main(["jitter", str(log), "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "bus load at 500000 bit/s" in out and "(not in DBC)" in out


@pytest.mark.parametrize("content, name, needle", [
    (None, "missing.log", "no such file"),
    ("", "empty.log", "no CAN data frames"),
    ("hello", "x.unknownformat", "unknown log suffix"),
])
def test_bad_logs_give_one_error_line(tmp_path, capsys, content, name, needle):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    assert cli.main(["jitter", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0]


def test_a_log_cut_by_a_kill_is_analysed_up_to_its_last_complete_line(tmp_path, capsys):
    log = tmp_path / "killed.log"
    log.write_text("(0.000000) vcan0 100#00\n(0.001000) vcan0 100#01\n(0.002000) vcan0 100#02\n(0.0030")
    assert cli.main(["jitter", str(log), "--json"]) == 0
    assert '"frames": 3' in capsys.readouterr().out.replace("  ", " ")


def test_bad_bitrate_and_bad_dbc(tmp_path, capsys):
    log = tmp_path / "hand.log"
    log.write_text(CANDUMP_L)
    assert cli.main(["jitter", str(log), "--bitrate", "0"]) == 2
    assert cli.main(["jitter", str(log), "--dbc", str(tmp_path / "nope.dbc")]) == 2
    errs = capsys.readouterr().err.strip().splitlines()
    assert len(errs) == 2 and all(e.startswith("error: ") for e in errs)


def test_a_foreign_dbc_still_gives_cycle_times_and_counters(tmp_path):
    dbc = tmp_path / "other.dbc"
    dbc.write_text(_OTHER_DBC)
    info = DbcInfo.load(dbc)
    assert info.cycle_s[(0x123, False)] == pytest.approx(0.02)
    assert info.counters[(0x123, False)] == [("MY_CNT", 4, 2, "name ends in _CNT", None)]


_OTHER_DBC = """VERSION ""

NS_ :
\tBA_DEF_
\tBA_
\tBA_DEF_DEF_

BS_:

BU_: A

BO_ 291 MY_MSG: 2 A
 SG_ MY_CNT : 0|2@1+ (1,0) [0|3] "" Vector__XXX
 SG_ MY_VAL : 8|8@1+ (1,0) [0|255] "" Vector__XXX

BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 291 20;
"""


def test_a_can_fd_log_is_analysed_with_fd_lengths(tmp_path, capsys):
    from hil_suspension.runtime.canbits import fd_exact_bits

    # 11 CAN FD frames with BRS, 1 ms apart (8 bytes: worst case 32 nominal + 115 data-phase bits),
    # and 11 classical 8-byte frames (135 bits worst case), written as candump -L lines
    msgs = []
    for k in range(11):
        msgs.append(can.Message(timestamp=1.0 + k * 1e-3, arbitration_id=0x300, is_extended_id=False,
                                data=bytes([k, 0xAA, 0xBB, 0xCC, 0, 0, 0, 0]), is_fd=True, bitrate_switch=True))
        msgs.append(can.Message(timestamp=1.0 + k * 1e-3 + 0.5e-3, arbitration_id=0x301, is_extended_id=False,
                                data=bytes(8)))
    log = tmp_path / "fd.log"
    with can.Logger(str(log)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    assert "300##1" in log.read_text()  # candump -L CAN FD line, flags 1 = BRS
    assert cli.main(["jitter", str(log), "--json", "--bitrate", "500000", "--data-bitrate", "2000000"]) == 0
    rep = json.loads(capsys.readouterr().out)
    span = 10.5e-3
    assert rep["frames"] == 22 and rep["fd_frames"] == 11 and rep["data_bitrate"] == 2_000_000
    b = rep["bus_load"]
    assert b["bits_worst"] == 11 * 147 + 11 * 135 and b["data_bits_worst"] == 11 * 115
    assert b["worst_pct"] == pytest.approx(100 * 11 * (32 / 500_000 + 115 / 2_000_000 + 135 / 500_000) / span,
                                           rel=1e-6)
    fd = [fd_exact_bits(0x300, bytes(m.data)) for m in msgs if m.is_fd]
    assert b["bits_exact"] == sum(f.total for f in fd) + 11 * exact_bits(0x301, bytes(8))
    assert b["data_bits_exact"] == sum(f.data for f in fd)
    assert rep["ids"]["0x300"]["count"] == 11 and rep["ids"]["0x300"]["p50_ms"] == pytest.approx(1.0, abs=1e-3)
    assert rep["ids"]["0x300"]["load_worst_pct"] == pytest.approx(
        100 * 11 * (32 / 500_000 + 115 / 2_000_000) / span, rel=1e-6)
    # a faster data phase shrinks only the FD share
    assert cli.main(["jitter", str(log), "--json", "--data-bitrate", "4000000"]) == 0
    fast = json.loads(capsys.readouterr().out)
    assert fast["ids"]["0x301"]["load_worst_pct"] == pytest.approx(rep["ids"]["0x301"]["load_worst_pct"])
    assert fast["ids"]["0x300"]["load_worst_pct"] < rep["ids"]["0x300"]["load_worst_pct"]
    assert cli.main(["jitter", str(log)]) == 0
    assert "11 CAN FD frames, data phase at 2000000 bit/s" in capsys.readouterr().out
    assert cli.main(["jitter", str(log), "--data-bitrate", "0"]) == 2
    assert capsys.readouterr().err.strip() == "error: --data-bitrate must be > 0 bit/s; got 0"


def test_a_classical_log_report_has_no_fd_keys(tmp_path, capsys):
    log = tmp_path / "hand.log"
    log.write_text(CANDUMP_L)
    assert cli.main(["jitter", str(log), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["fd_frames"] == 0 and "data_bitrate" not in rep and "data_bits_worst" not in rep["bus_load"]


# -- issue 15: strict DBC, named and multiplexed counters, invalid frames, stamps, plots, output --------


def _dbc(tmp_path, text: str, name: str = "other.dbc"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _log(tmp_path, lines: list[str], name: str = "x.log"):
    path = tmp_path / name
    path.write_text("".join(f"{line}\n" for line in lines))
    return path


def _write(path, msgs: list[can.Message]):
    """``msgs`` through python-can's writer for the suffix of ``path``."""
    with can.Logger(str(path)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    return path


def _err(capsys) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


_HEADER = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n'


def test_a_dbc_cantools_rejects_strictly_is_one_error_line_as_in_decode(tmp_path, capsys):
    dbc = _dbc(tmp_path, _HEADER + 'BO_ 291 MY_MSG: 2 A\n SG_ MY_CNT : 0|4@1+ (1,0) [0|15] "" Vector__XXX\n'
                         ' SG_ MY_VAL : 2|8@1+ (1,0) [0|255] "" Vector__XXX\n')
    log = _log(tmp_path, ["(0.000000) can0 123#0100", "(0.010000) can0 123#0200"])
    assert cli.main(["jitter", str(log), "--dbc", str(dbc)]) == 2
    err = _err(capsys)
    assert len(err) == 1 and err[0].startswith(f"error: malformed DBC {dbc}: ") and "overlapping" in err[0]
    assert cli.main(["decode", str(log), "--dbc", str(dbc)]) == 2
    assert _err(capsys) == err  # the same loader as hil decode


_COUNTER_DBC = _HEADER + """BO_ 291 MY_MSG: 2 A
 SG_ Counter : 0|3@1+ (1,0) [0|7] "" Vector__XXX
 SG_ MY_VAL : 8|8@1+ (1,0) [0|255] "" Vector__XXX

BO_ 292 OTHER: 1 A
 SG_ Counter : 0|3@1+ (1,0) [0|7] "" Vector__XXX
"""


def test_a_counter_named_on_the_command_line(tmp_path, capsys):
    dbc = _dbc(tmp_path, _COUNTER_DBC)
    values = [0, 1, 2, 4, 5, 6, 7, 0, 1]  # one lost between 2 and 4, wraps 7 -> 0 (3 bits: modulo 8)
    log = _log(tmp_path, [f"({k * 0.01:.6f}) can0 123#{v:02X}00" for k, v in enumerate(values)])
    assert cli.main(["jitter", str(log), "--dbc", str(dbc), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ids"]["0x123"]["counters"] == {}  # not *_CNT: unseen by default
    for named in ("Counter", "MY_MSG.Counter"):
        assert cli.main(["jitter", str(log), "--dbc", str(dbc), "--json", "--counter", named]) == 0
        c = json.loads(capsys.readouterr().out)["ids"]["0x123"]["counters"]["Counter"]
        assert (c["frames"], c["gaps"], c["lost"], c["modulo"], c["bits"]) == (9, 1, 1, 8, 3)
        assert c["source"] == "named by --counter"
    assert cli.main(["jitter", str(log), "--dbc", str(dbc), "--counter", "Counter"]) == 0
    out = capsys.readouterr().out
    assert "  counter Counter of 0x123 (named by --counter, 3 bit, modulo 8): 9 frames, 1 gaps, 1 frames lost" in out
    assert "1 lost by the alive counters" in out.splitlines()[0]


@pytest.mark.parametrize("named, message", [
    ("Nope", "error: --counter Nope: no signal 'Nope' in {dbc}; choose from Counter, MY_VAL"),
    ("NOPE.Counter", "error: --counter NOPE.Counter: no message 'NOPE' in {dbc}; choose from MY_MSG, OTHER"),
    ("OTHER.MY_VAL", "error: --counter OTHER.MY_VAL: no signal 'MY_VAL' in message OTHER; choose from Counter"),
])
def test_an_unknown_counter_is_one_error_line_naming_the_choices(tmp_path, capsys, named, message):
    dbc = _dbc(tmp_path, _COUNTER_DBC)
    log = _log(tmp_path, ["(0.000000) can0 123#0000"])
    assert cli.main(["jitter", str(log), "--dbc", str(dbc), "--counter", named]) == 2
    assert _err(capsys) == [message.format(dbc=dbc)]


_MUX_DBC = _HEADER + """BO_ 291 MUX_MSG: 8 A
 SG_ MUX M : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ A_CNT m0 : 8|4@1+ (1,0) [0|15] "" Vector__XXX
 SG_ B_VAL m1 : 8|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ C_CNT m2 : 8|4@1+ (1,0) [0|15] "" Vector__XXX
"""


def test_a_multiplexed_counter_counts_where_its_multiplexer_selects_it(tmp_path, capsys):
    dbc = _dbc(tmp_path, _MUX_DBC)
    # pages 0 and 1 alternate; A_CNT (page 0) goes 1, 2, 4: one lost; C_CNT (page 2) never sent
    frames = ["0001", "0105", "0002", "0106", "0004"]
    log = _log(tmp_path, [f"({k * 0.01:.6f}) can0 123#{f}000000000000" for k, f in enumerate(frames)])
    assert cli.main(["jitter", str(log), "--dbc", str(dbc), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    a = rep["ids"]["0x123"]["counters"]["A_CNT"]
    assert (a["frames"], a["gaps"], a["lost"], a["not_selected"]) == (3, 1, 1, 2)
    assert a["multiplexer"] == {"signal": "MUX", "values": [0]}
    assert rep["ids"]["0x123"]["counters"]["C_CNT"]["frames"] == 0
    assert "counter C_CNT of 0x123 not checked: MUX never selects it (needs 2)" in rep["notes"]
    assert cli.main(["jitter", str(log), "--dbc", str(dbc)]) == 0
    assert "counter A_CNT of 0x123 (name ends in _CNT, 4 bit, modulo 16, counted where MUX = 0): 3 frames" in \
        capsys.readouterr().out


def test_frames_that_cannot_be_can_frames_are_skipped_and_named(tmp_path, capsys):
    msgs = [can.Message(timestamp=10.0 + k * 1e-3, arbitration_id=0x123, is_extended_id=False, data=bytes([k]))
            for k in range(6)]
    msgs.insert(3, can.Message(timestamp=10.0025, arbitration_id=0x4444444, is_extended_id=False, data=bytes(8),
                               check=False))  # as in python-can's own BLF samples
    path = _write(tmp_path / "odd.blf", msgs)
    assert cli.main(["jitter", str(path), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frames"] == 6 and rep["skipped_frames"] == 1 and rep["ids"]["0x123"]["count"] == 6
    why = "CAN ID 0x4444444 does not fit in 11 bits and the frame is not marked extended"
    stamp = list(can.LogReader(str(path)))[3].timestamp  # as the BLF stores it
    assert rep["skipped"] == [{"frame": 4, "time_s": pytest.approx(stamp), "id": "0x4444444", "reason": why}]
    assert cli.main(["jitter", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith(", 1 invalid frame skipped")
    assert lines[1] == f"  skipped 1 frame that cannot be CAN frames: frame 4 at {stamp:.6f} s, ID 0x4444444: {why}"
    only = _write(tmp_path / "only.blf", msgs[3:4])
    assert cli.main(["jitter", str(only)]) == 2
    assert _err(capsys) == [f"error: log {only} holds no CAN data frames: it holds only 1 frame that cannot be "
                            f"CAN frames: frame 1 at {list(can.LogReader(str(only)))[0].timestamp:.6f} s, "
                            f"ID 0x4444444: {why}"]


def test_a_can_fd_csv_log_without_fd_flags_is_analysed_as_can_fd(tmp_path, capsys):
    msgs = [can.Message(timestamp=1 + k * 1e-3, arbitration_id=0x300, is_extended_id=False, data=bytes(12), is_fd=True)
            for k in range(5)]
    assert cli.main(["jitter", str(_write(tmp_path / "fd.csv", msgs)), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frames"] == 5 and rep["fd_frames"] == 5 and rep["ids"]["0x300"]["p50_ms"] == pytest.approx(1.0)
    assert rep["bus_load"]["bits_worst"] == 5 * fd_worst_case_bits(12, brs=False).total
    assert rep["notes"] == ["5 frames carry more than 8 data bytes without a CAN FD flag (the log format keeps "
                            "none): counted as CAN FD without bit-rate switch"]


def test_stamps_faster_than_the_cycles_with_counters_in_order_are_not_real_time(capsys):
    # a lock-step run faster than real time, stamped by the wall clock: 4 times the DBC rate, nothing lost
    fast = analyze(LogFrames.from_messages(_sensor_traffic(n=200, drop=None, foreign=False, period=0.25e-3)),
                   DbcInfo.load(CONTRACTS["plain"]), 500_000)
    why = fast["stamps_not_real_time"]
    assert why.startswith("the stamps are not real time: the frames would need ")
    assert "0x100 SENS_FRONT comes every 0.250 ms (median) against its 1 ms cycle while its counter SENS_FRONT_CNT " \
           "lost no frame (and 1 more ID)" in why
    assert fast["ids"]["0x100"]["counters"]["SENS_FRONT_CNT"]["lost"] == 0 and fast["bus_load"]["exact_pct"] > 100
    assert fast["notes"][0] == why and fast["summary"].endswith(", the stamps are not real time")
    lines = report_lines(fast, "fast.log")
    assert lines[1] == f"  {why}" and "\n" not in why
    real = analyze(LogFrames.from_messages(_sensor_traffic(n=200, drop=None, foreign=False)),
                   DbcInfo.load(CONTRACTS["plain"]), 500_000)
    assert real["stamps_not_real_time"] is None and real["notes"] == []


def test_a_bus_load_above_100_percent_alone_says_the_stamps_are_not_real_time():
    # 8-byte frames (about 120 bits) every 100 us: 50 bits at 500 kbit/s fit in that time
    msgs = [can.Message(timestamp=k * 100e-6, arbitration_id=0x123, data=bytes(8)) for k in range(50)]
    rep = analyze(LogFrames.from_messages(msgs), DbcInfo.load(None), 500_000)
    assert rep["stamps_not_real_time"] == (
        f"the stamps are not real time: the frames would need {rep['bus_load']['exact_pct']:.1f} % of a 500000 bit/s "
        "bus (exact stuffing); its periods, missing frames and bus load are not the bus's (a lock-step run "
        "stamped by the wall clock, a replay too fast, or a faster bus?)")
    for k, m in enumerate(msgs):  # the same frames on two buses: the sum of two loads says nothing
        m.channel = f"can{k % 2}"
    two = analyze(LogFrames.from_messages(msgs), DbcInfo.load(None), 500_000)
    assert two["stamps_not_real_time"] is None
    assert two["notes"] == ["the log holds 2 channels (can0, can1), analysed as one bus"]


def test_late_frames_that_the_counters_show_were_not_lost(capsys):
    slow = analyze(LogFrames.from_messages(_sensor_traffic(n=50, drop=None, foreign=False, period=2e-3)),
                   DbcInfo.load(CONTRACTS["plain"]), 500_000)
    assert slow["ids"]["0x100"]["missing"] == 49 and slow["stamps_not_real_time"] is None
    assert slow["notes"] == ["frames missing by the cycle times while the counters lost none (0x100 49, 0x101 49): "
                             "they came late, none was lost"]


def test_histogram_tick_labels_are_plain_milliseconds(tmp_path):
    # equal 100 ms intervals in epoch seconds: float rounding leaves them 1e-4 ms apart, which matplotlib's
    # default formatter shows as -0.00010 ... with an offset of +1e2
    log = _log(tmp_path, [f"({1700000000 + k * 0.1:.6f}) can0 123#00" for k in range(50)]
               + [f"({1700000000 + k * 2e-3:.6f}) can0 300#{k % 16:02X}" for k in range(200)])
    fig = histogram_figure(read_frames(log), DbcInfo.load(None))
    fig.canvas.draw()
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["0x123 (not in DBC)", "0x300 ECU_STATUS"]
    for ax in axes:
        assert ax.xaxis.get_offset_text().get_text() == "" and ax.yaxis.get_offset_text().get_text() == ""
        for label in [*ax.get_xticklabels(), *ax.get_yticklabels()]:
            text = label.get_text().replace("\u2212", "-")
            assert text and "e" not in text and "$" not in text, text
            float(text)
        assert ax.get_xlabel() == "interval, ms"
    xs = [float(t.get_text()) for t in axes[0].get_xticklabels()]
    assert min(xs) > 99 and max(xs) < 101  # around the 100 ms interval, in ms


def test_the_text_report_starts_with_a_summary_and_has_units_on_every_column(tmp_path, capsys):
    log = _log(tmp_path, CANDUMP_L.splitlines())
    assert cli.main(["jitter", str(log)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == (f"hil jitter {log}: 5 frames of 3 IDs over 0.003 s, bus load 39.33 % with worst-case "
                        "stuffing at 500000 bit/s, 1 frame missing by the DBC cycle times, 0 lost by the alive "
                        "counters")
    header, units = lines[2].split(), lines[3].split()
    assert units == ["frames", "ms", "ms", "ms", "ms", "ms", "ms", "%", "frames", "frames", "%"]
    assert header[-1] == "wc/ex" and "frames" in header
    assert cli.main(["jitter", str(log), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["summary"] == lines[0].split(": ", 1)[1]
