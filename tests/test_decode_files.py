"""``hil decode`` on databases and logs from other tools (issue 15): value tables by name, 29-bit
IDs, databases without messages or signals, KCD/SYM/ARXML, compressed logs, every frame counted,
error and remote frames, the CSV's frame columns, CAN FD mismatches, truncated logs."""

from __future__ import annotations

import csv
import gzip
import io
from pathlib import Path

import can
import cantools
import pytest

from hil_suspension.canlog.logio import Database, Decoder, load_database, read_log
from hil_suspension.cli import main

# STATE_MSG has a value table; EXT_BIG and EXT_LOW are 29-bit (EXT_LOW below 0x800); NO_SIG has
# no signal; FD_MSG is CAN FD.
DBC = '''VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 291 STATE_MSG: 2 A
 SG_ State : 0|8@1+ (1,0) [0|2] "" B
 SG_ Level : 8|8@1+ (0.5,0) [0|127.5] "%" B

BO_ 2175651311 EXT_BIG: 2 A
 SG_ Speed : 0|16@1+ (0.1,0) [0|6553.5] "km/h" B

BO_ 2147484758 EXT_LOW: 1 A
 SG_ Temp : 0|8@1- (1,0) [-128|127] "degC" B

BO_ 768 NO_SIG: 2 A

BO_ 512 FD_MSG: 12 A
 SG_ Big : 0|16@1+ (1,0) [0|65535] "" B

BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","StandardCAN_FD","ExtendedCAN_FD";
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "VFrameFormat" BO_ 512 2;
VAL_ 291 State 0 "Off" 1 "On" 2 "Fault" ;
'''


def _msg(can_id: int, data: bytes = b"", t: float = 0.0, **kw) -> can.Message:
    kw.setdefault("is_extended_id", False)
    return can.Message(arbitration_id=can_id, data=data, timestamp=t, channel="can0", **kw)


#: one frame of each kind, in log order, with what ``hil decode`` shows for it
FRAMES = [
    (_msg(0x123, b"\x01\x10"), "STATE_MSG", "State=On Level=8"),
    (_msg(0x1ADCDEF, b"\x10\x00", is_extended_id=True), "EXT_BIG", "Speed=1.6"),
    (_msg(0x456, b"\xfe", is_extended_id=True), "EXT_LOW", "Temp=-2"),
    (_msg(0x300, b"\xaa\xbb"), "NO_SIG", "raw AA BB (no signal in the DBC)"),
    (_msg(0x123, is_remote_frame=True, dlc=2), "STATE_MSG", "remote request (RTR)"),  # candump -L keeps no DLC
    (_msg(0, is_error_frame=True, dlc=0), "(error frame)", "error frame"),
    (_msg(0x123, b"\x01\x10", is_fd=True), "STATE_MSG", "not decoded: CAN FD frame, the DBC's message is classic CAN"),
    (_msg(0x200, bytes(8)), "FD_MSG", "not decoded: classic CAN frame, the DBC's message is CAN FD"),
    (_msg(0x200, bytes(range(12)), is_fd=True), "FD_MSG", "Big=256"),
    (_msg(0x7A5, b"\xde\xad"), "?", "raw DE AD"),
]


@pytest.fixture
def dbc(tmp_path) -> Path:
    path = tmp_path / "mix.dbc"
    path.write_text(DBC)
    return path


def write_log(path: Path, msgs: list[can.Message]) -> Path:
    for i, m in enumerate(msgs):
        m.timestamp = 1.0 + 0.1 * i
    if path.suffix == ".gz":
        inner = path.with_suffix("")
        write_log(inner, msgs)
        path.write_bytes(gzip.compress(inner.read_bytes()))
        return path
    with can.Logger(str(path)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    return path


@pytest.fixture
def log(tmp_path) -> Path:
    return write_log(tmp_path / "mix.log", [m for m, _, _ in FRAMES])


def run(capsys, *argv: str) -> tuple[int, list[str], list[str]]:
    capsys.readouterr()
    status = main(["decode", *argv])
    captured = capsys.readouterr()
    return status, captured.out.splitlines(), captured.err.splitlines()


def csv_of(capsys, *argv: str) -> list[dict[str, str]]:
    status, out, _ = run(capsys, *argv, "--csv")
    assert status == 0
    return list(csv.DictReader(io.StringIO("\n".join(out) + "\n")))


def test_every_kind_of_frame_has_its_row_and_every_frame_is_counted(dbc, log, capsys):
    status, out, err = run(capsys, str(log), "--dbc", str(dbc), "--unknown", "raw")
    assert status == 0
    rows = out[1:]
    assert len(rows) == len(FRAMES)
    for row, (_, name, text) in zip(rows, FRAMES):
        assert row.split()[2] == name.split()[0] and row.endswith(text), (row, name, text)
    assert err == ["hil decode: 10 frames, 10 shown; 1 with IDs not in the DBC (shown raw): 0x7A5 x1; "
                   "1 error frame; 1 remote request (RTR); not decoded as their DBC message: CAN FD frame, the "
                   "DBC's message is classic CAN 1, classic CAN frame, the DBC's message is CAN FD 1"]


def test_frames_not_selected_and_unknown_ids_skipped_are_counted_too(dbc, log, capsys):
    status, out, err = run(capsys, str(log), "--dbc", str(dbc), "--messages", "NO_SIG,EXT_LOW")
    assert status == 0 and [r.split()[2] for r in out[1:]] == ["EXT_LOW", "NO_SIG"]
    # 2 shown + 7 not selected (the error frame too: names were given) + 1 unknown skipped = 10
    assert err[-1].startswith("hil decode: 10 frames, 2 shown, 7 not selected (--messages/--signals); "
                              "1 with IDs not in the DBC (skipped): 0x7A5 x1; 1 error frame"), err


def test_value_tables_by_name_unless_no_decode_choices(dbc, log, capsys):
    assert run(capsys, str(log), "--dbc", str(dbc), "--messages", "STATE_MSG")[1][1].endswith("State=On Level=8")
    assert run(capsys, str(log), "--dbc", str(dbc), "--messages", "STATE_MSG",
               "--no-decode-choices")[1][1].endswith("State=1 Level=8")
    assert csv_of(capsys, str(log), "--dbc", str(dbc))[0]["State"] == "On"
    assert csv_of(capsys, str(log), "--dbc", str(dbc), "--no-decode-choices")[0]["State"] == "1"
    # the library's default stays numbers (hil plot plots them); hil log --decode asks for names
    database = load_database(dbc)
    assert Decoder(database).decode(FRAMES[0][0]).signals["State"] == 1
    assert Decoder(database, decode_choices=True).decode(FRAMES[0][0]).signals["State"] == "On"


def test_29_bit_ids_have_8_digits_and_the_columns_stay_aligned(dbc, log, capsys):
    out = run(capsys, str(log), "--dbc", str(dbc), "--unknown", "raw")[1]
    ids = [row.split()[1] for row in out[1:]]
    assert ids[:3] == ["0x123", "0x01ADCDEF", "0x00000456"] and ids[-1] == "0x7A5"
    columns = {line.index(" " + line.split()[2 if i else 3] + " ") for i, line in enumerate(out)}
    assert len(columns) == 1, out  # the message column starts at the same place in every line
    rows = csv_of(capsys, str(log), "--dbc", str(dbc))
    assert [(r["id"], r["extended"]) for r in rows[1:3]] == [("0x01ADCDEF", "1"), ("0x00000456", "1")]
    other = write_log(log.parent / "ext.log", [_msg(0x55, b"\x01", is_extended_id=True)])
    assert run(capsys, str(other), "--dbc", str(dbc))[2][-1].endswith("(skipped): 0x00000055 x1")


def test_the_csv_has_the_frame_columns(dbc, log, capsys):
    rows = csv_of(capsys, str(log), "--dbc", str(dbc), "--unknown", "raw")
    assert list(rows[0])[:11] == ["timestamp", "channel", "id", "extended", "fd", "remote", "error_frame",
                                  "message", "e2e", "error", "raw"]
    flags = [(r["extended"], r["fd"], r["remote"], r["error_frame"]) for r in rows]
    assert flags[4] == ("0", "0", "1", "0") and rows[4]["message"] == "STATE_MSG" and rows[4]["error"] == ""
    assert flags[5][3] == "1" and rows[5]["message"] == ""
    assert flags[8] == ("0", "1", "0", "0") and rows[8]["Big"] == "256" and rows[8]["raw"] == ""
    assert rows[3]["message"] == "NO_SIG" and rows[3]["raw"] == "AABB"
    assert rows[7]["error"] == "classic CAN frame, the DBC's message is CAN FD" and rows[7]["Big"] == ""


def test_a_log_format_without_the_fd_flag_still_decodes_fd_messages(dbc, tmp_path, capsys):
    # python-can's CSV keeps no FD flag: a 12-byte frame is CAN FD anyway, an 8-byte one cannot be told
    path = write_log(tmp_path / "x.csv", [_msg(0x200, bytes(range(12)), is_fd=True), _msg(0x123, bytes(12))])
    rows = csv_of(capsys, str(path), "--dbc", str(dbc))
    assert rows[0]["Big"] == "256"
    assert rows[1]["error"] == "CAN FD frame, the DBC's message is classic CAN"


@pytest.mark.parametrize("text, note", [
    ('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n', "defines no message: every frame is an ID not in it"),
    ('VERSION ""\n\nBU_: A\n\nBO_ 291 STATE_MSG: 2 A\n\nBO_ 768 NO_SIG: 2 A\n',
     "defines no signal: its messages' frames are shown raw"),
])
def test_a_database_without_messages_or_signals_decodes_with_a_note(text, note, log, tmp_path, capsys):
    path = tmp_path / "empty.dbc"
    path.write_text(text)
    status, out, err = run(capsys, str(log), "--dbc", str(path))
    assert status == 0 and err[0] == f"note: the database {path} {note}" + (
        " (--unknown raw shows them)" if "no message" in note else "")
    assert err[1].startswith("hil decode: 10 frames, ")
    if "no signal" in note:
        assert out[1].split()[2] == "STATE_MSG" and out[1].endswith("raw 01 10 (no signal in the DBC)")
    # only names that match nothing are an error
    for flag in ("--messages", "--signals"):
        status, out, err = run(capsys, str(log), "--dbc", str(path), flag, "NOPE")
        assert status == 2 and out == [] and len(err) == 1 and f"unknown {flag[2:-1]} 'NOPE'" in err[0], err


def test_a_dbc_signal_line_cantools_skips_is_an_error(log, tmp_path, capsys):
    path = tmp_path / "bad.dbc"
    path.write_text("BO_ 256 SENS_FRONT: 6 PLANT\n SG_ nonsense\n")  # cantools drops the line quietly
    status, out, err = run(capsys, str(log), "--dbc", str(path))
    assert status == 2 and out == [] and err == [
        f"error: malformed DBC {path}: line 2 is not a signal definition cantools can read: 'SG_ nonsense'"]


@pytest.mark.parametrize("suffix", [".kcd", ".sym"])
def test_kcd_and_sym_databases_decode_as_their_dbc(suffix, dbc, log, tmp_path, capsys):
    other = tmp_path / f"mix{suffix}"
    cantools.database.dump_file(cantools.database.load_file(str(dbc)), str(other))
    assert isinstance(load_database(other), Database) and load_database(other).codec is None
    want = run(capsys, str(log), "--dbc", str(dbc), "--messages", "STATE_MSG,EXT_BIG,EXT_LOW")[1]
    assert run(capsys, str(log), "--dbc", str(other), "--messages", "STATE_MSG,EXT_BIG,EXT_LOW")[1] == want


def test_arxml_databases_are_read_as_arxml(log, tmp_path, capsys):
    empty = tmp_path / "empty.arxml"
    empty.write_text('<?xml version="1.0" encoding="UTF-8"?>\n'
                     '<AUTOSAR xmlns="http://autosar.org/schema/r4.0"><AR-PACKAGES></AR-PACKAGES></AUTOSAR>\n')
    status, _, err = run(capsys, str(log), "--dbc", str(empty))
    assert status == 0 and err[0].startswith(f"note: the database {empty} defines no message")
    for name, text, says in [("bad.arxml", "<AUTOSAR><oops\n", "malformed ARXML database"),
                             ("bad.kcd", "<NetworkDefinition><oops\n", "malformed KCD database"),
                             ("gone.sym", None, "cannot read SYM database")]:
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        status, out, err = run(capsys, str(log), "--dbc", str(path))
        assert status == 2 and len(err) == 1 and err[0].startswith(f"error: {says} {path}"), err


@pytest.mark.parametrize("suffix", [".asc.gz", ".log.gz", ".csv.gz", ".blf.gz"])
def test_compressed_logs_decode_as_the_uncompressed(suffix, dbc, tmp_path, capsys):
    msgs = [m for m, _, _ in FRAMES[:4]]
    plain = write_log(tmp_path / f"x{suffix[:-3]}", msgs)
    packed = write_log(tmp_path / f"y{suffix}", msgs)
    want = run(capsys, str(plain), "--dbc", str(dbc))
    assert want[0] == 0 and len(want[1]) == 5
    assert run(capsys, str(packed), "--dbc", str(dbc)) == want


def test_a_truncated_log_shows_what_it_holds_then_a_warning(dbc, tmp_path, capsys):
    msgs = [_msg(0x123, bytes([1, i])) for i in range(100)]
    for suffix in (".blf", ".log", ".asc"):
        path = write_log(tmp_path / f"whole{suffix}", [m for m in msgs])
        cut = tmp_path / f"cut{suffix}"
        cut.write_bytes(path.read_bytes()[: path.stat().st_size * 6 // 10])
        whole = run(capsys, str(path), "--dbc", str(dbc))
        status, out, err = run(capsys, str(cut), "--dbc", str(dbc))
        assert status == 0 and 1 < len(out) < len(whole[1]) and out == whole[1][: len(out)], suffix
        assert err[0].startswith(f"hil decode: {len(out) - 1} frames, {len(out) - 1} shown"), err
        assert len(err) == 2 and err[1].startswith(f"warning: log {cut} is truncated: ") and err[1].endswith(
            f"the {len(out) - 1} frames before the cut were read"), err


def test_a_message_longer_than_8_bytes_is_can_fd_whatever_its_dbc_says(tmp_path):
    # cantools' variable_dlc.dbc: a 10-byte message in a DBC without CAN FD attributes
    dbc = tmp_path / "long.dbc"
    dbc.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 512 LONG: 10 A\n'
                   ' SG_ Tail : 64|16@1+ (1,0) [0|65535] "" A\n')
    db = load_database(dbc)
    row = Decoder(db).decode(_msg(0x200, bytes(8) + b"\x34\x12", is_fd=True))
    assert row.kind == "data" and row.signals == {"Tail": 0x1234}
    classic = Decoder(db).decode(_msg(0x200, bytes(8)))  # 8 bytes without the FD flag: not this message's frame
    assert classic.kind == "mismatch"


def test_vectors_independent_signals_message_is_no_malformed_signal_line(tmp_path):
    # cantools' issue_62.dbc: signals sent in no message sit under Vector's pseudo message, which
    # cantools drops; they are no unreadable SG_ line, while one under a real message still is
    text = ('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n'
            'BO_ 3221225472 VECTOR__INDEPENDENT_SIG_MSG: 0 Vector__XXX\n'
            ' SG_ Members : 0|8@1+ (1,0) [0|0] "" Vector__XXX\n')
    good = tmp_path / "independent.dbc"
    good.write_text(text)
    assert load_database(good).db.messages == []
    bad = tmp_path / "bad.dbc"
    bad.write_text(text + '\nBO_ 256 REAL: 1 A\n SG_ nonsense\n')
    with pytest.raises(ValueError, match=r"line 13 is not a signal definition cantools can read: 'SG_ nonsense'"):
        load_database(bad)


@pytest.mark.parametrize("suffix", [".trc", ".csv", ".asc"])
def test_a_last_line_without_newline_from_another_tool_is_still_read(tmp_path, suffix):
    # python-can's own test logs (test_CanMessage_V2_1.trc, ...) end without a newline: every frame
    # can.LogReader reads is read, and no warning; cut inside that line, it is a truncated log
    path = tmp_path / f"no_newline{suffix}"
    with can.Logger(str(path)) as writer:
        for k in range(3):
            writer.on_message_received(_msg(0x123, bytes([k, 8]), t=100.0 + k))
    text = path.read_text().rstrip("\n")
    if suffix == ".asc":  # its last line is "End TriggerBlock": end with the last frame instead
        text = text.rsplit("\n", 1)[0].rstrip("\n") + "\nEnd TriggerBlock"
    path.write_text(text)
    warnings: list[str] = []
    assert len(list(read_log(path, warnings.append))) == len(list(can.LogReader(str(path)))) == 3
    assert warnings == []


def test_a_candump_last_line_without_newline_is_a_cut_recording(tmp_path):
    path = tmp_path / "cut.log"
    path.write_text("(1.000000) vcan0 123#0108\n(2.000000) vcan0 123#01")
    warnings: list[str] = []
    assert [m.data for m in read_log(path, warnings.append)] == [bytearray(b"\x01\x08")]
    assert warnings == [f"log {path} is truncated: its last line (2) ends without a newline, so it was left out; "
                        "the 1 frames before the cut were read"]
