"""Rough edges a new user meets first (issue 15, the part done so far): a corrupt BLF log is one
error line in every log-reading command, a law in the working folder is found, and the run's first
line and metric table read as text with units."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import can
import pytest

from hil_suspension.bench.report import law_text, metric_unit
from hil_suspension.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def corrupt_blfs(tmp_path_factory) -> list[Path]:
    tmp = tmp_path_factory.mktemp("blf")
    good = tmp / "good.blf"
    with can.Logger(str(good)) as writer:
        for i in range(200):
            writer.on_message_received(can.Message(arbitration_id=0x123, data=bytes([i % 256] * 8), timestamp=i * 1e-3))
    damaged = bytearray(good.read_bytes())
    for i in range(200, len(damaged), 7):  # the compressed container's bytes
        damaged[i] ^= 0xFF
    (tmp / "damaged.blf").write_bytes(bytes(damaged))
    (tmp / "garbage.blf").write_bytes(b"LOGG" + bytes(range(256)) * 2)
    return [tmp / "damaged.blf", tmp / "garbage.blf"]


@pytest.mark.parametrize("command", [["decode"], ["jitter"], ["plot"], ["replay", "-i", "virtual", "-c", "x", "--fast"]])
def test_a_corrupt_blf_is_one_error_line_in_every_log_command(corrupt_blfs, command, capsys, tmp_path):
    for path in corrupt_blfs:
        argv = [command[0], str(path), *command[1:]]
        if command[0] == "plot":
            argv += ["--out", str(tmp_path / "x.png")]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: malformed log {path}"), err


def test_a_law_in_the_working_folder_is_found_without_pythonpath(tmp_path, monkeypatch, capsys):
    shutil.copy(ROOT / "examples" / "user_tests" / "my_law.py", tmp_path / "folder_law.py")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("sys.path", [p for p in __import__("sys").path if p not in ("", os.getcwd())])
    assert main(["run", "--in-process", "--duration", "0.05", "--law", "folder_law:BlendedHook",
                 "--out", str(tmp_path / "out")]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert "law folder_law:BlendedHook" in first
    assert main(["run", "--in-process", "--duration", "0.05", "--law", "no_such_law:X", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: cannot import control law module 'no_such_law': No module named 'no_such_law'"]


def test_the_law_reads_as_text_and_every_metric_has_its_unit():
    assert law_text({"law": "skyhook", "c_sky": 2500.0, "semi_active": False, "f_max": None}) == \
        "skyhook (c_sky 2500, semi_active False)"
    assert law_text({"law": "firmware:x.so", "sha256": "0123456789abcdef" * 4}) == "firmware:x.so (sha256 0123456789ab)"
    units = {name: metric_unit(name) for name in (
        "body_accel_rms", "body_accel_wk_rms_front", "pitch_accel_rms", "tire_deflection_rms_rear",
        "dynamic_tire_load_ratio_front", "susp_travel_rms_front")}
    assert units == {"body_accel_rms": "m/s2", "body_accel_wk_rms_front": "m/s2", "pitch_accel_rms": "rad/s2",
                     "tire_deflection_rms_rear": "m", "dynamic_tire_load_ratio_front": "1",
                     "susp_travel_rms_front": "m"}


def test_decode_reads_candump_lines_from_standard_input(monkeypatch, capsys):
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO("(1.000000) vcan0 7F0#0100020003000400\n"
                                                 "(1.001000) vcan0 7F0#0500060007000800\n"))
    assert main(["decode", "-", "--messages", "PLANT_TRUTH_F"]) == 0
    captured = capsys.readouterr()
    rows = captured.out.splitlines()[1:]
    assert len(rows) == 2 and "TRUTH_BODY_VEL_F=0.0001" in rows[0] and "TRUTH_BODY_VEL_F=0.0005" in rows[1]
    assert "2 frames, 2 shown" in captured.err


@pytest.mark.parametrize("text, says", [
    ("  vcan0  100   [6]  01 02 03 04 05 06\n", "line 1 is not a candump -L line"),
    ("", "holds no CAN frames"),
])
def test_a_plain_candump_or_an_empty_log_is_one_error_line(tmp_path, capsys, text, says):
    log = tmp_path / "x.log"
    log.write_text(text)
    assert main(["decode", str(log)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert captured.out == "" and len(err) == 1 and err[0].startswith("error: ") and says in err[0], err
