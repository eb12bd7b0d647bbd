"""hil campaign: oracles parsed safely, the matrix checked before anything runs, and a small campaign
through Dask that resumes where it stopped and equals the same runs done one by one, bit for bit."""

from __future__ import annotations

import builtins
import csv
import json

import pyarrow.parquet as pq
import pytest

from hil_suspension import Bench
from hil_suspension.campaign import CampaignError, from_dict, known_metrics, parse_oracle, run_campaign
from hil_suspension.campaign.oracle import run_metrics
from hil_suspension.campaign.store import write_table
from hil_suspension.cli import main

METRICS = known_metrics()


def test_oracles_compare_a_metric_with_a_number():
    o = parse_oracle("cycles_to_detection<=3", METRICS)
    assert (o.metric, o.op, o.value) == ("cycles_to_detection", "<=", 3.0)
    assert o.check({"cycles_to_detection": 3}) is True
    assert o.check({"cycles_to_detection": 4}) is False
    assert o.check({"cycles_to_detection": None}) is None  # a run without faults: not applicable
    assert o.check({"cycles_to_detection": None, "undetected_faults": 1}) is False  # never detected: fails
    assert parse_oracle("body_accel_rms_offline != 0", METRICS).check({"body_accel_rms_offline": float("nan")}) is False
    assert {"tire_deflection_rms_front", "body_accel_wk_rms", "fallbacks", "nis_mean"} <= set(METRICS)


def test_oracles_read_the_dtc_status_bits_at_the_end_of_the_run():
    # the run report's diag section: C1001 failed in the run and recovered (ISO 14229-1 D.2 bits 1, 2, 5),
    # C1002 confirmed and failing at the end (bits 0, 1, 2, 3, 5); every other DTC in its cleared state
    diag = {"dtcs": {"C1001-00": {"status": 0x26}, "C1002-00": {"status": 0x2F}}}
    m = run_metrics({"metrics": {}, "ecu": {"fallbacks": 0}, "plant": {"command_timeouts": 0}, "diag": diag})
    assert (m["dtc_C1001"], m["dtc_C1002"], m["dtc_C1003"]) == (0x26, 0x2F, 0)
    assert (m["dtc_pending_count"], m["dtc_confirmed_count"], m["dtc_failed_count"]) == (2, 1, 1)
    expect = {"dtc_pending_C1001 == 1": True, "dtc_failed_this_cycle_C1001 == 1": True, "dtc_failed_C1001 == 0": True,
              "dtc_confirmed_C1001 == 1": False, "dtc_confirmed_C1002 == 1": True, "dtc_failed_C1002 == 0": False,
              "dtc_pending_C1003 == 0": True, "dtc_failed_since_clear_C1003 != 0": False, "dtc_C1001 == 38": True,
              "dtc_confirmed_count == 0": False, "dtc_pending_count <= 2": True}
    assert {t: parse_oracle(t, METRICS).check(m) for t in expect} == expect
    old = run_metrics({"metrics": {}, "ecu": {"fallbacks": 0}, "plant": {"command_timeouts": 0}})  # no diag section
    assert parse_oracle("dtc_pending_C1001 == 0", METRICS).check(old) is None  # not applicable
    assert parse_oracle("dtc_confirmed_count == 0", METRICS).check(old) is None
    with pytest.raises(CampaignError, match="unknown metric 'dtc_pending_C1999'"):
        parse_oracle("dtc_pending_C1999 == 0", METRICS)
    with pytest.raises(CampaignError, match="expected METRIC OP NUMBER"):
        parse_oracle("dtc_C1001 & 0x04 != 0", METRICS)  # no bit arithmetic: a named bit instead


@pytest.mark.parametrize("text, why", [
    ("tyre_deflection < 0.007", "unknown metric 'tyre_deflection'"),
    ("__import__('os').system('true') < 1", "expected METRIC OP NUMBER"),
    ("fallbacks < 1 or True", "expected METRIC OP NUMBER"),
    ("fallbacks <= inf", "finite number"),
    ("fallbacks =< 2", "expected METRIC OP NUMBER"),
    ("fallbacks < 1e", "not a number"),
    (3, "expected a text"),
])
def test_a_bad_oracle_is_refused_with_its_reason(text, why):
    with pytest.raises(CampaignError, match=why.replace("(", r"\(").replace(")", r"\)")):
        parse_oracle(text, METRICS)


@pytest.mark.parametrize("data, why", [
    ({"matrix": {"road.speed": [10.0, -5.0]}}, r"run 2 \(road.speed=-5.0\)"),
    ({"matrix": {"road.spec": []}}, "non-empty list"),
    ({"matrix": {"wheel.size": [1]}}, "not a scenario section"),
    ({"base": {"bus": {"in_process": True}}}, "the campaign chooses the bus"),
    ({"base": {"mode": "realtime"}}, "lock-step only"),
    ({"matrix": {"road.spec": ["paper", "paper"]}}, "same scenario as run 1"),
    ({"matrix": {"road.seed": list(range(1000)), "road.speed": list(range(1, 1000))}}, "more than 100000"),
    ({"oracle": ["fallbacks < 1"]}, "unknown keys"),
    ({"scenario": "no-such-scenario"}, "no shipped scenario"),
])
def test_a_bad_campaign_is_one_error_before_anything_runs(data, why):
    with pytest.raises(CampaignError, match=why):
        from_dict({"base": {"duration": 0.1}, **data})


def test_the_command_line_says_a_bad_oracle_in_one_line(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text('oracles = ["tire_deflection_rms_front < 0.007", "comfort < 1"]\n[matrix]\n"road.seed" = [1, 2]\n')
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "oracle 2 'comfort < 1': unknown metric 'comfort'" in err[0]
    assert not (tmp_path / "out").exists()


def test_the_table_is_csv_without_pyarrow(tmp_path, monkeypatch):
    real_import = builtins.__import__

    def no_pyarrow(name, *args, **kwargs):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    rows = [{"run": 1, "status": "pass", "x": 0.125}, {"run": 2, "status": "fail", "x": 3.5, "error": None}]
    path = write_table(rows, tmp_path)
    assert path.name == "campaign.csv"
    with path.open() as f:
        back = list(csv.DictReader(f))
    assert [(r["run"], r["status"], float(r["x"])) for r in back] == [("1", "pass", 0.125), ("2", "fail", 3.5)]


class _StopAfter:
    """A stop flag raised once ``n`` runs have arrived (counted by the progress bar's updates)."""

    def __init__(self, n):
        self.n, self.seen, self.reason = n, 0, "test"

    def __call__(self, **kwargs):
        return self

    def update(self, k):
        self.seen += k

    def close(self):
        pass

    def __bool__(self):
        return self.seen >= self.n


def test_a_campaign_on_dask_resumes_and_equals_the_runs_done_one_by_one(tmp_path):
    campaign = from_dict({
        "scenario": "paper-iwm-groundhook",
        "base": {"duration": 0.1},
        "oracles": ["fallbacks < 1", "tire_deflection_rms_front < 0.05", "dtc_pending_count == 0"],
        "matrix": {"faults": [[], [{"kind": "silent", "start": 0.05, "duration": 0.02}],
                              [{"kind": "crc", "start": 0.05, "duration": 0.02}]]},
    }, "test")
    out = tmp_path / "campaign"
    stop = _StopAfter(1)
    first = run_campaign(campaign, out, serial=True, progress=stop, stop=stop)  # stopped after its first run
    assert first["summary"]["done"] == 1 and first["summary"]["missing"] == 2
    assert first["summary"]["session"]["stopped"] == "test"
    second = run_campaign(campaign, out, workers=1)  # the two runs still missing, on a LocalCluster
    s = second["summary"]
    assert (s["session"]["resumed"], s["session"]["ran"], s["done"], s["missing"]) == (1, 2, 3, 0)
    assert "LocalCluster of 1 worker" in s["session"]["where"]
    rows = {r["run"]: r for r in second["rows"]}
    assert [rows[i]["status"] for i in (1, 2, 3)] == ["pass", "fail", "fail"]  # the faults make a fallback
    assert rows[1]["folder"] is None and not (out / "runs" / rows[1]["hash"]).exists()
    for i in (2, 3):  # a failing run keeps its log and report
        assert (out / "runs" / rows[i]["hash"] / "run.log").stat().st_size > 0
        assert (out / "runs" / rows[i]["hash"] / "report.json").is_file()
        assert rows[i]["cycles_to_detection"] <= 3 and rows[i]["fallbacks"] >= 1
    # the fault memory at each run's end (ISO 14229-1 D.2): failed in the run, pending, recovered
    assert (rows[1]["dtc_pending_count"], rows[2]["dtc_C1001"], rows[3]["dtc_C1002"]) == (0, 0x26, 0x26)
    for run in campaign.runs[1:]:  # the Dask runs against the same scenarios run one by one here
        report = Bench(run.scenario, bus="inprocess", out=tmp_path / "serial" / run.key).run()
        assert {k: rows[run.index + 1][k] for k in report.metrics} == report.metrics  # bit for bit
    table = pq.read_table(second["files"]["table"]).to_pylist()
    assert [r["hash"] for r in table] == [r.key for r in campaign.runs]
    assert table[1]["tire_deflection_rms_front"] == rows[2]["tire_deflection_rms_front"]
    saved = json.loads((out / "campaign.json").read_text())
    assert saved["summary"]["fail"] == 2 and saved["oracles"][0] == "fallbacks < 1"
    assert (out / "oracles.png").stat().st_size > 0
