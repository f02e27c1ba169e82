"""The Python API a new user meets: the demo trial, write_results, to_dataframe, short reprs, actuator strings."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from test_cli import DEMO, rows, write_trial

import limbmodel
from limbmodel.errors import InvalidParameterError, MissingDependencyError, ResultsExistError
from limbmodel.io.writers import DISPLACEMENT_COORDINATES
from limbmodel.physics.kinematics import validate_coordinate_set

pd = pytest.importorskip("pandas")


@pytest.fixture(scope="module")
def analysis(tmp_path_factory) -> limbmodel.TrialAnalysis:
    path = write_trial(tmp_path_factory.mktemp("api") / "slice.csv", rows(40))
    trial = limbmodel.read_trial(path)
    return limbmodel.analyze(trial, load_scales=(1.0, 1.5))


def test_demo_trial_path_is_the_bundled_file():
    path = limbmodel.demo_trial_path()
    assert path == DEMO and path.name == "paper_like_trial.csv" and path.parent.name == "data"
    assert len(limbmodel.read_trial(path)) == 889


def _assert_frame_equals_csv(frame: pd.DataFrame, path: Path) -> None:
    """Same column names and order; strings equal; numbers equal to the file's printed precision."""
    csv = pd.read_csv(path, keep_default_na=False, na_values=["nan"], dtype={"status": str, "singular": str})
    assert list(frame.columns) == list(csv.columns)
    assert len(frame) == len(csv)
    for name in csv.columns:
        if name == "status":
            assert frame[name].tolist() == csv[name].tolist()
        elif name == "singular":
            assert frame[name].dtype == bool and frame[name].tolist() == (csv[name] == "true").tolist()
        else:
            a, b = frame[name].to_numpy(float), csv[name].to_numpy(float)
            np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
            np.testing.assert_allclose(a, b, rtol=1e-3 if name in _SCIENTIFIC else 0, atol=6e-10, err_msg=name)


_SCIENTIFIC = {"closure_residual", "closure_cond", "cond", "cond_si", "objective", "primal_residual", "dual_residual"}


def test_to_dataframe_equals_the_written_csv_files(analysis, tmp_path):
    out = tmp_path / "out"
    paths = limbmodel.write_results(analysis, out)
    assert sorted(p.name for p in paths) == sorted(
        ["displacement.csv", "forces_three_actuator.csv", "forces_three_actuator_k1.5.csv",
         "forces_multi_actuator.csv", "forces_multi_actuator_k1.5.csv"]
    )  # fmt: skip
    _assert_frame_equals_csv(analysis.motion.to_dataframe(), out / "displacement.csv")
    _assert_frame_equals_csv(analysis.three[1.0].to_dataframe(), out / "forces_three_actuator.csv")
    _assert_frame_equals_csv(analysis.three[1.5].to_dataframe(), out / "forces_three_actuator_k1.5.csv")
    _assert_frame_equals_csv(analysis.multi[1.5].to_dataframe(), out / "forces_multi_actuator_k1.5.csv")
    whole = analysis.to_dataframe()
    assert list(dict.fromkeys(whole.columns.get_level_values(0))) == [p.stem for p in paths]
    for p in paths:
        _assert_frame_equals_csv(whole[p.stem], p)


def test_dataframe_units_are_the_files(analysis):
    df = analysis.motion.to_dataframe()
    assert [c for c in df.columns if c.endswith(("_deg", "_mm"))] == [
        f"{c}_{'mm' if c == 'hD' else 'deg'}" for c in DISPLACEMENT_COORDINATES
    ]
    np.testing.assert_allclose(df["theta4_deg"], np.rad2deg(analysis.motion["theta4"]), rtol=0, atol=0)
    np.testing.assert_allclose(df["hD_mm"], analysis.motion["hD"] * 1e3, rtol=0, atol=0)
    three = analysis.three[1.0].to_dataframe()
    np.testing.assert_array_equal(three["F32x_N"], analysis.three[1.0].wrenches.force_N["32"][:, 0])


def test_rates_to_dataframe_has_velocity_and_acceleration_columns(analysis):
    limb = limbmodel.load().at_r1z(analysis.trial.r1z_m)
    rates = limbmodel.solve_rates(limb, analysis.motion)
    df = rates.to_dataframe()
    assert list(df.columns[:2]) == ["t_s", "theta1_deg_s"] and "theta1_deg_s2" in df and "hD_mm_s2" in df
    assert list(df.columns).count("t_s") == 1 and list(df.columns).count("status") == 1
    np.testing.assert_array_equal(df["theta4_deg_s2"], np.rad2deg(rates["theta4"][1]))
    assert "frames" in repr(rates) and len(repr(rates)) < 200


def test_to_dataframe_without_pandas_says_how_to_install(analysis, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now raises ImportError
    for obj in (analysis.motion, analysis.three[1.0], analysis.multi[1.0], analysis):
        with pytest.raises(MissingDependencyError, match=r"pip install pandas") as info:
            obj.to_dataframe()
        assert isinstance(info.value, limbmodel.LimbModelError)


def test_reprs_are_short_and_say_what_is_inside(analysis):
    three = analysis.three[1.0]
    assert repr(three).startswith("ThreeActuatorResult(40 frames, actuators theta1, theta2, theta3, k = 1")
    assert f"ok {int((three.status == 'ok').sum())}" in repr(three)
    assert repr(analysis.multi[1.5]).startswith("MultiActuatorResult(40 frames, k = 1.5; ok ")
    assert repr(analysis.motion).startswith("Motion(40 frames, t = ") and "locked r1x, r1y, theta11" in repr(
        analysis.motion
    )
    text = repr(analysis)
    assert text.splitlines()[0] == f"TrialAnalysis({analysis.trial!r}, k = 1, 1.5)" and len(text.splitlines()) == 6
    assert len(text) < 1200  # not a dump of arrays
    assert repr(three.wrenches) == "JointWrenches(40 frames, joints 12, 32, 42, 43, 13; N, N·m, frame 0)"


def test_repr_counts_statuses_most_frequent_first():
    from limbmodel.status import status_counts

    assert status_counts(["ok", "singular", "ok", "no_convergence", "singular", "ok"]) == (
        "ok 3, singular 2, no_convergence 1"
    )


def test_limb_model_repr_shows_subject_and_size():
    limb = limbmodel.load()
    text = repr(limb)
    p = limb.params
    assert text.startswith("LimbModel(subject 75 kg: humerus 2.1 kg, ")
    assert f"{p.segment_lengths_m['radius'] * 1e3:.4g} mm" in text
    assert "nq 15" in text and "2 loop closures" in text


@pytest.mark.parametrize("text", ["theta4,theta7,r1x", " theta4 , theta7,r1x "])
def test_actuators_as_a_comma_string(text):
    assert validate_coordinate_set(text, "actuators") == ("theta4", "theta7", "r1x")


def test_actuator_string_gives_the_same_analysis_as_the_tuple(analysis):
    a = limbmodel.analyze(analysis.trial, actuators="theta4,theta7,r1x")
    b = limbmodel.analyze(analysis.trial, actuators=("theta4", "theta7", "r1x"))
    assert a.three[1.0].actuators == ("theta4", "theta7", "r1x")
    np.testing.assert_array_equal(a.three[1.0].efforts, b.three[1.0].efforts)


@pytest.mark.parametrize(
    ("text", "error", "needle"),
    [("theta1", InvalidParameterError, "3 distinct"), ("theta1,theta1,theta2", InvalidParameterError, "3 distinct"),
     ("theta1,theta2,thetaX", limbmodel.UnknownCoordinateError, "thetaX")],
)  # fmt: skip
def test_bad_actuator_strings(text, error, needle):
    with pytest.raises(error, match=needle):
        validate_coordinate_set(text, "actuators")


def test_duplicate_load_scales_are_refused(analysis):
    with pytest.raises(InvalidParameterError, match="distinct"):
        limbmodel.analyze(analysis.trial, load_scales=(1.0, 1.0))


def test_write_results_is_all_or_nothing(analysis, tmp_path, monkeypatch):
    out = tmp_path / "out"
    limbmodel.write_results(analysis, out)
    (out / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(ResultsExistError, match="--overwrite"):
        limbmodel.write_results(analysis, out)
    import limbmodel.io.writers as writers

    def broken(path, result):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(writers, "write_multi_actuator", broken)
    with pytest.raises(OSError, match="No space"):
        limbmodel.write_results(analysis, out, overwrite=True)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging directory left beside it
    monkeypatch.undo()
    single = limbmodel.analyze(analysis.trial)
    paths = limbmodel.write_results(single, out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == sorted([p.name for p in paths] + ["notes.txt"])


@pytest.mark.slow
def test_write_results_with_report(analysis, tmp_path):
    pytest.importorskip("matplotlib")
    paths = limbmodel.write_results(analysis, tmp_path / "out", report=True)
    names = {p.name for p in paths}
    assert {"report.md", "fig15_three_F42.png", "forces_multi_actuator_k1.5.csv"} <= names
    assert all(p.is_file() for p in paths)


def test_pandas_is_imported_only_by_to_dataframe():
    import subprocess

    code = (
        "import sys, limbmodel, limbmodel.cli, limbmodel.pipeline, limbmodel.io.dataframes, limbmodel.report.markdown\n"
        "t = limbmodel.read_trial(limbmodel.demo_trial_path())\n"
        "sys.exit(int('pandas' in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
