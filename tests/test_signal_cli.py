"""The conditioning on the command line: its options, run.json's `conditioning`, report.md, the hints."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import signal_trials as st

from limbmodel.cli import main


def run(argv, capsys) -> tuple[int, str]:
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    return code, capsys.readouterr().err


def statuses(path: Path) -> list[str]:
    with open(path, newline="") as f:
        return [row["status"] for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def noisy_csv(tmp_path_factory) -> Path:
    return st.write_csv(st.noisy(st.demo(), 21), tmp_path_factory.mktemp("noisy") / "noisy.csv")


def test_lowpass_for_statics_is_recorded_in_run_json_and_report(noisy_csv, tmp_path, capsys):
    out = tmp_path / "out"
    code, err = run(["analyze", noisy_csv, "--out", out, "--lowpass-hz", "6", "--lowpass-loads-hz", "8",
                     "--report"], capsys)  # fmt: skip
    assert code == 1, err  # the demo's singular frames
    c = json.loads((out / "run.json").read_text())["conditioning"]
    assert c["cutoff_hz"]["r1x"] == c["cutoff_hz"]["theta11"] == 6.0 and c["cutoff_hz"]["Fdz"] == 8.0
    assert c["cutoffs_differ"] is True and c["counts"] == {"spikes": 0, "missing": 0, "interpolated": 0}
    assert c["spike_test"] == {"on": True, "threshold": 6.0} and c["r1z_spread_m"] == 0.0
    report = (out / "report.md").read_text()
    assert "## Signal conditioning" in report and "different cut-offs" in report
    assert "inputs r1x, r1y, θ11 6 Hz; loads F_d, T_d 8 Hz" in report
    assert "conditioning: low-pass 6/8 Hz; 0 spike samples" in err


def test_auto_records_each_channels_residual_analysis(noisy_csv, tmp_path, capsys):
    code, _ = run(["analyze", noisy_csv, "--out", tmp_path / "o", "--lowpass-hz", "auto", "--quiet"], capsys)
    c = json.loads((tmp_path / "o" / "run.json").read_text())["conditioning"]
    assert set(c["residual_analysis_hz"]) == {"r1x", "r1y", "theta11"}
    assert len(set(c["cutoff_hz"].values())) == 1 and c["cutoff_hz"]["r1x"] == max(c["residual_analysis_hz"].values())


def test_flags_reach_the_files_they_feed(tmp_path, capsys):
    trial = st.noisy(st.synthetic(), 3)
    x = st.channels(trial)
    x[100, 0] += 0.05  # r1x +50 mm
    x[200, 5] = 1000.0  # Fdz
    path = st.write_csv(st.with_channels(trial, x), tmp_path / "t.csv", blank=(300, "theta11_deg"))
    out = tmp_path / "out"
    code, err = run(["analyze", path, "--out", out], capsys)
    assert code == 1 and "3 frames have no valid result" in err
    assert "displacement: 598/600 frames ok (input_spike 1, missing_input 1), max closure residual " in err
    assert "nan" not in err
    assert "conditioning: unfiltered; 2 spike samples, 1 missing, 0 interpolated" in err
    disp, multi = statuses(out / "displacement.csv"), statuses(out / "forces_multi_actuator.csv")
    assert (disp[100], disp[200], disp[300]) == ("input_spike", "ok", "missing_input")
    assert (multi[100], multi[200], multi[300]) == ("input_spike", "input_spike", "missing_input")
    c = json.loads((out / "run.json").read_text())["conditioning"]
    assert c["spike_frames"] == {"r1x": [100], "Fdz": [200]} and c["missing_frames"] == {"theta11": [300]}
    code, _ = run(["analyze", path, "--out", out, "--overwrite", "--quiet", "--spikes", "off", "--fill-gaps", "1"],
                  capsys)  # fmt: skip
    disp = statuses(out / "displacement.csv")
    assert disp[100] == "ok" and disp[300] == "interpolated"


def test_an_empty_column_is_bad_input(tmp_path, capsys):
    trial = st.synthetic()
    path = st.write_csv(trial, tmp_path / "t.csv")
    lines = path.read_text().splitlines()
    k = lines[0].split(",").index("Tdy_Nm")
    cut = [lines[0]] + [",".join("" if i == k else c for i, c in enumerate(line.split(","))) for line in lines[1:]]
    path.write_text("\n".join(cut) + "\n")
    code, err = run(["analyze", path, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "column 'Tdy_Nm': every value of the column is missing" in err
    assert not (tmp_path / "o").exists()


def test_r1z_jitter_accepted_within_the_tolerance_refused_beyond_in_mm(tmp_path, capsys):
    trial = st.synthetic()
    r1 = np.array(trial.r1_m)
    r1[:, 2] = 0.004 + np.random.default_rng(1).uniform(-0.05e-3, 0.05e-3, len(trial))  # ±0.05 mm
    path = st.write_csv(dataclasses.replace(trial, r1_m=r1), tmp_path / "jitter.csv")
    code, err = run(["analyze", path, "--out", tmp_path / "o", "--quiet"], capsys)
    assert code == 0, err
    c = json.loads((tmp_path / "o" / "run.json").read_text())["conditioning"]
    assert c["r1z_m"] == pytest.approx(0.004, abs=0.05e-3) and 0.05e-3 < c["r1z_spread_m"] <= 0.1e-3
    code, err = run(["analyze", path, "--out", tmp_path / "o2", "--r1z-tolerance", "0.05"], capsys)
    assert code == 2 and "column 'r1z_mm'" in err and "mm over the trial" in err and "tolerance of 0.05 mm" in err
    assert "e-0" not in err  # in the column's own unit, not metres


def test_a_bad_cutoff_is_refused_before_the_displacement(noisy_csv, tmp_path, capsys):
    code, err = run(["analyze", noisy_csv, "--out", tmp_path / "o", "--lowpass-hz", "50"], capsys)
    assert code == 2 and "--lowpass-hz" in err and "Nyquist" in err and "displacement:" not in err
    code, err = run(["analyze", noisy_csv, "--out", tmp_path / "o", "--lowpass-hz", "fast"], capsys)
    assert code == 2 and "'auto' or 'none'" in err
    code, err = run(["analyze", noisy_csv, "--out", tmp_path / "o", "--spikes", "maybe"], capsys)
    assert code == 2 and "'on' or 'off'" in err


def test_dynamics_on_unfiltered_noisy_input_hints_the_acceleration_noise(noisy_csv, tmp_path, capsys):
    code, err = run(["analyze", noisy_csv, "--out", tmp_path / "o", "--dynamics", "--quiet"], capsys)
    assert "hint: --dynamics differentiates unfiltered inputs twice" in err and "--lowpass-hz auto" in err
    assert "m/s²" in err and "rad/s²" in err
    for quiet in (["--lowpass-hz", "none"], ["--lowpass-hz", "6"]):
        _, err = run(["analyze", noisy_csv, "--out", tmp_path / "o", "--overwrite", "--dynamics", "--quiet", *quiet],
                     capsys)  # fmt: skip
        assert "hint" not in err
    _, err = run(["demo", "--out", tmp_path / "demo", "--dynamics", "--quiet"], capsys)
    assert "hint" not in err  # clean input


def test_unit_slips_that_still_solve_are_hinted(tmp_path, capsys):
    trial = st.synthetic()
    path = st.write_csv(trial, tmp_path / "rad.csv", theta_unit="rad")
    text = path.read_text().replace("theta11_rad", "theta11_deg", 1)  # radians under a _deg header
    path.write_text(text)
    code, err = run(["analyze", path, "--out", tmp_path / "o", "--quiet"], capsys)
    assert "hint: theta11_deg values look like radians" in err and "did you mean theta11_rad?" in err
    metres = dataclasses.replace(trial, r1_m=trial.r1_m * 1e-3)  # metres written under _mm
    path = st.write_csv(metres, tmp_path / "m.csv")
    code, err = run(["analyze", path, "--out", tmp_path / "o2", "--quiet"], capsys)
    assert "did you mean r1x_m, r1y_m?" in err
    code, err = run(["analyze", st.write_csv(trial, tmp_path / "ok.csv"), "--out", tmp_path / "o3", "--quiet"],
                    capsys)  # fmt: skip
    assert code == 0 and "hint" not in err
