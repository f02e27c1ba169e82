"""Trials with other inputs than the robot's (issue 17 item 10, docs/guide/trials.md): any 3 of the 15 coordinates
as the input columns, found by the reader, named with ``--inputs`` where the file is ambiguous, conditioned alike."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from limbmodel.cli import main
from limbmodel.errors import InvalidParameterError, ShapeError, TrialFormatError
from limbmodel.io.demo import demo_trial_path
from limbmodel.io.trial import Trial, read_trial, unit_hints
from limbmodel.pipeline import analyze


@pytest.fixture(scope="module")
def robot():
    """The demo trial and its analysis with the robot's inputs (r1x, r1y, theta11)."""
    trial = read_trial(demo_trial_path())
    return trial, analyze(trial)


def _columns(robot, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    trial, _ = robot
    loads = {f"Fd{a}_N": trial.Fd_N[:, i] for i, a in enumerate("xyz")}
    loads |= {f"Td{a}_Nm": trial.Td7_Nm[:, i] for i, a in enumerate("xyz")}
    return {"t_s": trial.t_s, **inputs, "r1z_mm": trial.r1_m[:, 2] * 1e3, **loads}


def _write(path: Path, columns: dict[str, np.ndarray]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        w.writerows([repr(float(v)) for v in row] for row in zip(*columns.values(), strict=True))
    return path


def _goniometer(robot, **extra: np.ndarray) -> dict[str, np.ndarray]:
    """theta7_deg, r1x_mm, r1y_mm taken from the robot-input motion (plus ``extra`` columns)."""
    m = robot[1].motion
    return _columns(robot, {"theta7_deg": np.degrees(m["theta7"]), "r1x_mm": m["r1x"] * 1e3,
                            "r1y_mm": m["r1y"] * 1e3, **extra})  # fmt: skip


def test_other_inputs_give_the_robot_input_motion_and_forces(robot, tmp_path):
    _, ref = robot
    trial = read_trial(_write(tmp_path / "elbow.csv", _goniometer(robot)))
    assert trial.input_names == ("theta7", "r1x", "r1y")
    assert trial.units["theta7"] == "deg" and np.isnan(trial.theta11_rad).all()
    res = analyze(trial)
    assert res.motion.locked == ("theta7", "r1x", "r1y")
    assert (res.motion.status == ref.motion.status).all() and ref.motion.ok.all()
    assert np.abs(res.motion.q - ref.motion.q).max() < 1e-7  # measured 6e-9 (closure tolerance 1e-10)
    assert np.abs(res.motion["theta11"] - robot[0].theta11_rad).max() < 1e-7
    for k in ref.three:
        a, b = ref.three[k], res.three[k]
        assert (a.status == b.status).all()
        ok = a.status == "ok"  # singular frames amplify the 1e-9 differences in q
        for j in a.wrenches.joints:
            assert np.abs(a.wrenches.force_N[j][ok] - b.wrenches.force_N[j][ok]).max() < 1e-5
        for j in ref.multi[k].wrenches.joints:
            assert np.abs(ref.multi[k].wrenches.force_N[j] - res.multi[k].wrenches.force_N[j]).max() < 1e-6
    assert res.conditioning.to_json()["inputs"] == ["theta7", "r1x", "r1y"]
    assert set(res.conditioning.cutoff_hz) == {"theta7", "r1x", "r1y", "Fdx", "Fdy", "Fdz", "Tdx", "Tdy", "Tdz"}


def test_a_robot_file_with_other_coordinate_columns_is_still_the_robot_s(robot, tmp_path):
    """r1x, r1y and θ11 all there: the robot's inputs, the other coordinate columns ignored (as before 0.4);
    --inputs picks another set."""
    m = robot[1].motion
    path = _write(tmp_path / "both.csv", _goniometer(robot, theta11_deg=np.degrees(m["theta11"])))
    robot_trial = read_trial(path)
    assert robot_trial.input_names == ("r1x", "r1y", "theta11") and robot_trial.input_values is None
    assert read_trial(path, inputs="r1x,r1y,theta11").input_names == ("r1x", "r1y", "theta11")  # in any order
    assert read_trial(path, inputs=("theta7", "r1x", "r1y")).input_names == ("theta7", "r1x", "r1y")


def _ambiguous(robot, tmp_path: Path, name: str = "both.csv") -> Path:
    """theta7, r1x, r1y and hD: more than 3 coordinate columns, not the robot's."""
    return _write(tmp_path / name, _goniometer(robot, hD_mm=robot[1].motion["hD"] * 1e3))


def test_an_ambiguous_file_names_inputs_and_reads_with_it(robot, tmp_path):
    path = _ambiguous(robot, tmp_path)
    with pytest.raises(TrialFormatError, match="ambiguous inputs") as e:
        read_trial(path)
    assert "--inputs" in str(e.value) and "theta7_deg" in str(e.value) and "hD_mm" in str(e.value)
    assert read_trial(path, inputs=("theta7", "r1x", "r1y")).input_names == ("theta7", "r1x", "r1y")
    out = tmp_path / "out"
    assert main(["analyze", str(path), "--out", str(out), "--quiet"]) == 2
    # exit 1: the demo's 14 three-actuator singular frames, as with the robot's inputs
    assert main(["analyze", str(path), "--out", str(out), "--quiet", "--inputs", "theta7,r1x,r1y"]) == 1
    with open(out / "displacement.csv") as f:
        rows = list(csv.DictReader(f))
    theta11 = np.array([float(r["theta11_deg"]) for r in rows])
    assert np.abs(theta11 - np.degrees(robot[0].theta11_rad)).max() < 1e-5
    assert json.loads((out / "run.json").read_text())["conditioning"]["inputs"] == ["theta7", "r1x", "r1y"]


def test_bad_input_sets_are_refused_clearly(robot, tmp_path):
    m = robot[1].motion
    path = _write(tmp_path / "elbow.csv", _goniometer(robot))
    with pytest.raises(TrialFormatError, match="missing input column theta11_deg"):
        read_trial(path, inputs="r1x,r1y,theta11")
    with pytest.raises(TrialFormatError, match="3 distinct coordinates"):
        read_trial(path, inputs="theta7,theta7,r1x")
    with pytest.raises(TrialFormatError, match="theta99"):
        read_trial(path, inputs="theta99,r1x,r1y")
    two = _columns(robot, {"theta7_deg": np.degrees(m["theta7"]), "r1x_mm": m["r1x"] * 1e3})
    with pytest.raises(TrialFormatError, match="too few input columns.*theta7_deg, r1x_mm.*hD_mm"):
        read_trial(_write(tmp_path / "two.csv", two))
    # theta1, theta5, theta6 locked leave the closure a free motion: refused before any frame is solved
    free = _columns(robot, {f"theta{i}_deg": np.degrees(m[f"theta{i}"]) for i in (1, 5, 6)})
    trial = read_trial(_write(tmp_path / "free.csv", free))
    with pytest.raises(InvalidParameterError, match="do not determine the mechanism.*sets that do") as e:
        analyze(trial)
    assert "theta1,theta5," in str(e.value) or "theta5,theta6" in str(e.value)
    assert main(["analyze", str(tmp_path / "free.csv"), "--out", str(tmp_path / "o"), "--quiet"]) == 2


def test_a_spike_in_an_angle_input_is_flagged(robot, tmp_path):
    columns = _goniometer(robot)
    columns["theta7_deg"] = columns["theta7_deg"].copy()
    columns["theta7_deg"][300] += 20.0
    res = analyze(read_trial(_write(tmp_path / "spike.csv", columns)))
    assert res.conditioning.spikes["theta7"].tolist() == [300]
    assert sum(v.size for v in res.conditioning.spikes.values()) == 1
    assert res.motion.status[300] == "input_spike" and np.isnan(res.motion.q[300]).all()
    others = np.arange(len(res.motion)) != 300
    assert (res.motion.status[others] == "ok").all()
    assert np.abs(res.motion.q[others] - robot[1].motion.q[others]).max() < 1e-7


def test_an_angle_input_in_radians_under_deg_is_hinted(robot, tmp_path):
    columns = _goniometer(robot)
    columns["theta7_deg"] = np.radians(columns["theta7_deg"])  # radians under a _deg header
    trial = read_trial(_write(tmp_path / "slip.csv", columns))
    hints = unit_hints(trial)
    assert any("theta7_deg values look like radians" in h and "did you mean theta7_rad?" in h for h in hints)
    assert unit_hints(read_trial(_write(tmp_path / "right.csv", _goniometer(robot)))) == []
    metres = _goniometer(robot)
    metres["r1x_mm"], metres["r1y_mm"] = metres["r1x_mm"] * 1e-3, metres["r1y_mm"] * 1e-3
    hints = unit_hints(read_trial(_write(tmp_path / "metres.csv", metres)))
    assert any("did you mean r1x_m, r1y_m?" in h for h in hints)


@pytest.mark.parametrize("jobs", ["1", pytest.param("2", marks=pytest.mark.slow)])
def test_batch_reads_its_trials_with_inputs(robot, tmp_path, jobs):
    trials = [str(_ambiguous(robot, tmp_path, f"{name}.csv")) for name in ("a", "b")]
    out = tmp_path / "batch"
    assert main(["batch", *trials, "--out", str(out), "--jobs", jobs, "--quiet"]) == 2  # each file is ambiguous
    out = tmp_path / "batch_inputs"
    assert main(["batch", *trials, "--out", str(out), "--jobs", jobs, "--quiet", "--inputs", "theta7,r1x,r1y"]) == 1
    for name in ("a", "b"):
        record = json.loads((out / name / "run.json").read_text())
        assert record["conditioning"]["inputs"] == ["theta7", "r1x", "r1y"]


def test_view_reads_other_inputs(robot, tmp_path):
    pytest.importorskip("meshcat")
    path = _ambiguous(robot, tmp_path)
    html = tmp_path / "view.html"
    argv = ["view", str(path), "--html", str(html), "--max-frames", "50", "--quiet"]
    assert main(argv) == 2 and not html.exists()  # ambiguous without --inputs
    assert main([*argv, "--inputs", "theta7,r1x,r1y"]) == 0 and html.stat().st_size > 0


def test_other_inputs_filtered_dynamic_report_and_opensim(robot, tmp_path):
    path = _write(tmp_path / "elbow.csv", _goniometer(robot))
    res = analyze(read_trial(path), dynamics=True, lowpass_hz=6.0)
    assert res.rates.lowpass_hz == 6.0 and res.conditioning.cutoff_hz["theta7"] == 6.0
    assert res.motion.ok.all() and (res.rates.status[5:-5] == "ok").all()
    out = tmp_path / "out"
    assert main(["analyze", str(path), "--out", str(out), "--quiet", "--report", "--lowpass-hz", "6"]) == 1
    assert "inputs theta7, r1x, r1y 6 Hz" in (out / "report.md").read_text()
    assert main(["export-opensim", str(path), "--out", str(tmp_path / "osim")]) == 0
    with open(tmp_path / "osim" / "motion.mot") as f:
        lines = f.read().splitlines()
    assert len(lines) > len(robot[0])  # every frame solved and written, after the header


def test_an_in_memory_trial_with_other_inputs(robot):
    trial, ref = robot
    m = ref.motion
    values = np.column_stack([m["theta7"], m["r1x"], m["r1y"]])
    nan = np.full(len(trial), np.nan)
    r1 = np.column_stack([nan, nan, trial.r1_m[:, 2]])
    other = Trial(None, trial.t_s, r1, nan, trial.Fd_N, trial.Td7_Nm, input_names=("theta7", "r1x", "r1y"),
                  input_values=values)  # fmt: skip
    assert "inputs theta7, r1x, r1y" in repr(other)
    assert np.abs(analyze(other).motion.q - m.q).max() < 1e-7
    with pytest.raises(ShapeError, match="input_values"):  # names without their values
        analyze(dataclasses.replace(other, input_values=None))
    with pytest.raises(ShapeError, match="input_values"):
        analyze(dataclasses.replace(other, input_values=values[:, :2]))


def test_view_draws_the_solved_wrist_path_when_frames_fail(robot, tmp_path):
    pytest.importorskip("meshcat")
    columns = _goniometer(robot)
    columns["theta7_deg"] = columns["theta7_deg"].copy()
    columns["theta7_deg"][100:103] = 150.0  # an impossible elbow: those frames do not solve
    html = tmp_path / "view.html"
    argv = ["view", str(_write(tmp_path / "bad.csv", columns)), "--html", str(html), "--max-frames", "50", "--quiet"]
    assert main(argv) == 1 and html.stat().st_size > 0
