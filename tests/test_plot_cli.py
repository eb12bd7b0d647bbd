"""``hil plot``: the time window, the time axis, the one summary line, one-line errors."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

import hil_suspension.canlog.plot as plot_mod
from hil_suspension.cli import main as hil
from hil_suspension.dbc import Axle, Codec, SensorFrame

pytestmark = pytest.mark.timeout(60)

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def log(tmp_path):
    """A log of 30 steps: SENS_FRONT and SENS_REAR every 1 ms from t = 100 s."""
    codec = Codec()
    path = tmp_path / "p.log"
    with can.Logger(str(path)) as w:
        for k in range(30):
            for axle in (Axle.FRONT, Axle.REAR):
                m = codec.encode(SensorFrame(axle, k & 0xF, 0.01 * k, -0.02 * k))
                m.timestamp = 100.0 + 0.001 * k
                w.on_message_received(m)
    return path


@pytest.fixture
def run_dir(tmp_path):
    steps, k = 200, np.arange(200)
    arrays = {f"out_{n}": np.sin(0.01 * k * (j + 1)) for j, n in enumerate(
        ("body_accel", "pitch_accel", "body_accel_front", "body_accel_rear", "tire_deflection_front",
         "tire_deflection_rear", "susp_deflection_front", "susp_deflection_rear"))}
    np.savez(tmp_path / "plant.npz", report=json.dumps({"dt": 0.002, "vehicle": "iwm", "road": "bump", "mode": "lockstep"}),
             force=np.vstack([k * 1.0, -k * 2.0]), **arrays)
    assert steps == len(k)
    return tmp_path


def one_line(capsys, argv: list[str]) -> str:
    capsys.readouterr()
    assert hil(argv) == 0
    cap = capsys.readouterr()
    assert cap.err == ""
    lines = cap.out.splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def one_error(capsys, argv: list[str]) -> str:
    capsys.readouterr()
    try:
        rc = hil(argv)
    except SystemExit as exc:  # a flag argparse refuses
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_plot_log_prints_the_png_and_what_it_shows(log, capsys):
    line = one_line(capsys, ["plot", str(log), "--signals", "BODY_ACC_F,WHEEL_ACC_R"])
    png = log.with_suffix(".png")
    assert line == f"hil plot: {png}: 2 signals from 60 frames, time from first frame 0.000 s to 0.029 s (0.029 s)"
    assert png.read_bytes()[:8] == PNG


def test_plot_log_window_keeps_the_frames_in_it(log, tmp_path, capsys):
    out = tmp_path / "w" / "win.png"
    line = one_line(capsys, ["plot", str(log), "--signals", "BODY_ACC_F", "--start", "0.010", "--end", "0.0195",
                             "--out", str(out)])
    assert line == f"hil plot: {out}: 1 signal from 10 frames, time from first frame 0.010 s to 0.019 s (0.009 s)"
    assert out.read_bytes()[:8] == PNG


def test_plot_log_series_window_values(log):
    from hil_suspension.canlog.logio import load_database

    t, y, unit = plot_mod.log_series(log, load_database(), "BODY_ACC_F", window=plot_mod.Window.check(0.005, 0.0075))[
        "BODY_ACC_F"]
    assert np.allclose(t, [0.005, 0.006, 0.007], atol=1e-9)
    assert np.allclose(y, [0.05, 0.06, 0.07]) and unit == "m/s2"


def test_plot_time_axis_says_what_the_stamps_are(log, run_dir, monkeypatch, tmp_path):
    labels = []
    real_save = plot_mod.save_figure

    def save(fig, out, dpi):
        labels.append(fig.axes[-1].get_xlabel())
        real_save(fig, out, dpi)

    monkeypatch.setattr(plot_mod, "save_figure", save)
    assert hil(["plot", str(log)]) == 0
    assert hil(["plot", "--run", str(run_dir)]) == 0
    assert labels == ["time from first frame (s)", "simulated time (s)"]


def test_plot_run_accepts_the_window(run_dir, capsys):
    line = one_line(capsys, ["plot", "--run", str(run_dir), "--start", "0.1", "--end", "0.2"])
    assert line == (f"hil plot: {run_dir / 'response.png'}: 10 signals from 51 steps, "
                    "simulated time 0.100 s to 0.200 s (0.100 s)")
    assert (run_dir / "response.png").read_bytes()[:8] == PNG


@pytest.mark.parametrize("extra, text", [
    (["--start", "0.02", "--end", "0.01"], "error: the time window is empty: --end 0.01 s is not after --start 0.02 s"),
    (["--start", "0.01", "--end", "0.01"], "error: the time window is empty: --end 0.01 s is not after --start 0.01 s"),
    (["--start", "5"], "error: nothing to plot: no frame of {log} carrying a signal with a unit in the window "
                       "5 s to the end (the log spans 0 s to 0.029 s from its first frame)"),
    (["--signals", "BODY_ACC_F", "--start", "0.0101", "--end", "0.0109"],
     "error: nothing to plot: no frame of {log} carrying BODY_ACC_F in the window 0.0101 s to 0.0109 s "
     "(the log spans 0 s to 0.029 s from its first frame)"),
    (["--start", "-1"], "error: hil plot: argument --start: expected seconds >= 0, got -1"),
    (["--end", "soon"], "error: hil plot: argument --end: expected seconds (a number), got 'soon'"),
])
def test_plot_log_bad_window_is_one_error_line(log, capsys, extra, text):
    err = one_error(capsys, ["plot", str(log), *extra])
    assert err.startswith(text.format(log=log)), err
    assert not log.with_suffix(".png").exists()


def test_plot_run_bad_window_or_log_options_are_one_error_line(run_dir, capsys):
    npz = run_dir / "plant.npz"
    assert one_error(capsys, ["plot", "--run", str(run_dir), "--start", "1"]) == (
        f"error: nothing to plot: no step of {npz} in the window 1 s to the end "
        "(simulated time; the run spans 0 s to 0.398 s)")
    assert one_error(capsys, ["plot", "--run", str(run_dir), "--signals", "BODY_ACC_F"]) == (
        "error: --dbc and --signals select a log's signals; --run DIR plots the run's vehicle response")
    assert one_error(capsys, ["plot"]) == "error: give either a LOG or --run DIR"
    assert not (run_dir / "response.png").exists()


def test_plot_help_is_plain_text(capsys):
    with pytest.raises(SystemExit):
        hil(["plot", "--help"])
    text = capsys.readouterr().out
    assert "--start S" in text and "--end S" in text
    for markup in ("``", ":func:", ":class:", ":mod:"):
        assert markup not in text
