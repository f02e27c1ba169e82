"""run.json: every analyze/demo result folder says what made it (limbmodel/io/run_record.py).

Checked against independent readings: the trial's SHA-256 from hashlib over the file's bytes, the
options from parsing the same argv with the CLI's parser (defaults included), the counts from
the written CSVs' status columns read with the csv module.
"""

from __future__ import annotations

import csv
import hashlib
import json
import time
from collections import Counter
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest
from test_cli import COL, DEMO, rows, run, write_trial

import limbmodel
from limbmodel.cli import get_argument_parser
from limbmodel.io.files import is_result_file
from limbmodel.io.run_record import analysis_options, json_value, options_record
from limbmodel.io.trial import read_trial
from limbmodel.model.subject import read_subject
from limbmodel.names import DEFAULT_ACTUATORS, DEFAULT_SINGULAR_COND, PAPER_S1_M


def csv_status_counts(path: Path) -> dict:
    """frames / ok / flagged / flagged_by_status of a result CSV, read independently."""
    with path.open(encoding="utf-8", newline="") as f:
        statuses = Counter(r["status"] for r in csv.DictReader(f))
    ok = statuses.pop("ok", 0)
    n_flagged = sum(statuses.values())
    return {"frames": ok + n_flagged, "ok": ok, "flagged": n_flagged, "flagged_by_status": dict(statuses)}


def assert_record_matches_folder(out: Path, record: dict, trial_path: Path, argv: list[str]) -> None:
    """The record's SHA-256, options, counts and file list against the folder and the command."""
    assert record["trial"]["sha256"] == hashlib.sha256(trial_path.read_bytes()).hexdigest()
    assert record["trial"]["path"] == str(trial_path)
    assert record["command_line"] == ["limbmodel", *map(str, argv)]
    assert record["options"] == options_record(get_argument_parser().parse_args([str(a) for a in argv]))
    csvs = sorted(p for p in out.glob("*.csv"))
    assert csvs and sorted(record["results"]) == sorted(p.stem for p in csvs)
    for p in csvs:
        assert record["results"][p.stem] == csv_status_counts(p), p.name
        assert record["trial"]["frames"] == record["results"][p.stem]["frames"]
    assert record["files"] == sorted(p.name for p in out.iterdir())


def test_analyze_writes_run_json_matching_trial_options_and_csvs(tmp_path: Path, capsys) -> None:
    data = rows(40)
    for r in data[10:13]:  # three unreachable frames: flagged in every analysis
        r[COL["r1x_mm"]] = "900"
    trial = write_trial(tmp_path / "trial.csv", data)
    out = tmp_path / "out"
    argv = ["analyze", trial, "--out", out, "--quiet", "--spikes", "off"]  # on, they would be input_spike
    before = datetime.now(timezone.utc).replace(microsecond=0)
    t0 = time.perf_counter()
    assert run(argv, capsys).code == 1
    elapsed = time.perf_counter() - t0
    record = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert_record_matches_folder(out, record, trial, argv)
    opts = record["options"]  # the defaults, spelled out
    assert opts["s1"] == PAPER_S1_M and opts["singular_cond"] == DEFAULT_SINGULAR_COND
    assert opts["actuators"] == list(DEFAULT_ACTUATORS) and opts["load_scale"] == [1.0] and opts["weights"] is None
    assert opts["out"] == str(out) and opts["trial"] == str(trial) and opts["subject"] is None
    disp = record["results"]["displacement"]
    assert disp["ok"] == 37 and disp["flagged_by_status"] == {"unreachable": 3}
    assert record["results"]["forces_multi_actuator"]["flagged"] == 3
    import numpy
    import pinocchio
    import proxsuite

    assert record["versions"] == {
        "limbmodel": limbmodel.__version__, "pinocchio": pinocchio.__version__,
        "proxsuite": proxsuite.__version__, "numpy": numpy.__version__,
    }  # fmt: skip
    assert record["limbmodel_version"] == limbmodel.__version__
    started = datetime.fromisoformat(record["started_utc"])
    assert started.utcoffset() == timedelta(0)
    assert before <= started <= datetime.now(timezone.utc)
    assert 0 < record["wall_s"] <= elapsed
    assert record["subject"]["source"] == "paper" and record["subject"]["sha256"] is None
    assert record["subject"]["body_mass_kg"] == 75.0


def test_run_json_records_every_given_option_and_the_subject(tmp_path: Path, capsys) -> None:
    trial = write_trial(tmp_path / "t.csv", rows(20))
    subject = tmp_path / "tall.toml"
    subject.write_text("mass_kg = 90.0\nupper_arm_scale = 1.1\n", encoding="utf-8")
    out = tmp_path / "out"
    argv = [
        "analyze", trial, "--out", out, "--quiet", "--load-scale", "1.5", "--actuators", "theta1,theta2,theta4",
        "--s1", "0.02", "--weights", "1,2,3,4,5", "--bound", "T32x_Nm=-50:50", "--subject", subject,
    ]  # fmt: skip
    assert run(argv, capsys).code == 0
    record = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert_record_matches_folder(out, record, trial, argv)
    opts = record["options"]
    assert opts["load_scale"] == [1.5] and opts["s1"] == 0.02 and opts["weights"] == [1, 2, 3, 4, 5]
    assert opts["actuators"] == ["theta1", "theta2", "theta4"] and opts["bound"] == [["T32x_Nm", [-50.0, 50.0]]]
    assert sorted(record["results"]) == ["displacement", "forces_multi_actuator_k1.5", "forces_three_actuator_k1.5"]
    params = read_subject(subject)
    s = record["subject"]
    assert s["source"] == "file" and s["path"] == str(subject)
    assert s["sha256"] == hashlib.sha256(subject.read_bytes()).hexdigest()
    assert s["body_mass_kg"] == 90.0
    assert s["segment_masses_kg"] == {"humerus": params.m2_kg, "radius": params.m3_kg, "ulna": params.m4_kg}
    assert s["segment_lengths_m"] == params.segment_lengths_m


def test_demo_run_json(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    argv = ["demo", "--out", out, "--quiet"]
    assert run(argv, capsys).code == 0
    record = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert_record_matches_folder(out, record, DEMO, argv)
    assert len(record["results"]) == 7 and record["trial"]["frames"] == 889
    three = record["results"]["forces_three_actuator_k2"]
    assert three["flagged_by_status"] == {"singular": three["flagged"]} and three["flagged"] > 0
    assert "report.md" in record["files"] and "fig14_displacement.png" in record["files"]


def test_bad_input_writes_no_run_json(tmp_path: Path, capsys) -> None:
    data = rows(5)
    data[2][COL["t_s"]] = "x"
    out = tmp_path / "out"
    assert run(["analyze", write_trial(tmp_path / "bad.csv", data), "--out", out], capsys).code == 2
    assert not out.exists()


def test_overwrite_replaces_run_json_with_the_new_trial(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    first = write_trial(tmp_path / "a.csv", rows(8))
    second = write_trial(tmp_path / "b.csv", rows(9, start=3))
    assert run(["analyze", first, "--out", out, "--quiet"], capsys).code == 0
    assert run(["analyze", second, "--out", out, "--quiet", "--overwrite"], capsys).code == 0
    record = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert record["trial"]["sha256"] == hashlib.sha256(second.read_bytes()).hexdigest()
    assert record["trial"]["frames"] == 9 and record["options"]["overwrite"] is True


@pytest.mark.parametrize("content", [b"\xef\xbb\xbf", b""], ids=["bom", "no-bom"])
def test_read_trial_digest_is_the_bytes_read(content: bytes, tmp_path: Path) -> None:
    text = DEMO.read_bytes().replace(b"\n", b"\r\n")[:20000]
    text = content + text[: text.rindex(b"\r\n") + 2]
    path = tmp_path / "t.csv"
    path.write_bytes(text)
    digest = hashlib.sha256()
    trial = read_trial(path, digest=digest)
    assert digest.hexdigest() == hashlib.sha256(text).hexdigest() and len(trial) > 10


def test_json_value_and_analysis_options() -> None:
    assert json_value((Path("a"), np.float64(1.5), float("nan"), {1: (2,)})) == ["a", 1.5, "nan", {"1": [2]}]
    opts = {"out": "x", "quiet": True, "jobs": 2, "trials": ["a"], "s1": 0.01, "lowpass_hz": 6.0}
    assert analysis_options(opts) == {"s1": 0.01, "lowpass_hz": 6.0}  # an option added later counts by default
    assert is_result_file("run.json")
