"""What the console and the API report (issue 15 §7, issue 20): progress times in a unit that suits them, a
summary that counts failed frames by status and takes the closure residual over the solved ones, no Python
warnings under --quiet (none at all on normal input), and to_dataframe() with the rates of a dynamic run."""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import limbmodel
from limbmodel import cli

DEMO_LINES = limbmodel.demo_trial_path().read_text(encoding="utf-8").splitlines()
COLUMNS = DEMO_LINES[0].split(",")


def _trial_file(tmp_path: Path, rows: int = 40, unreachable: tuple[int, ...] = (), name: str = "t.csv") -> Path:
    """The demo trial's first ``rows`` rows; the rows in ``unreachable`` (0-based) get r1x = 2 m."""
    lines = [DEMO_LINES[0]]
    for i, line in enumerate(DEMO_LINES[1 : rows + 1]):
        fields = line.split(",")
        if i in unreachable:
            fields[COLUMNS.index("r1x_mm")] = "2000"
        lines.append(",".join(fields))
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


# --- progress times ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("seconds", "text"),
    [(0.0, "0 µs"), (3.2e-6, "3.2 µs"), (4.56e-4, "456 µs"), (9.996e-4, "1 ms"), (0.0123, "12.3 ms"),
     (0.9994, "999 ms"), (1.0, "1 s"), (2.345, "2.35 s"), (125.4, "125 s"), (4000.2, "4000 s")],
)  # fmt: skip
def test_durations_have_a_unit_that_suits_them(seconds, text):
    assert cli.format_duration(seconds) == text


class _Clock:
    """A perf_counter that advances only when told: progress times without sleeping."""

    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_stage_is_timed_from_its_start(monkeypatch):
    """A stage with a single call at its end (889 frames of force analyses in one chunk) used to say '0 ms'."""
    clock = _Clock()
    monkeypatch.setattr(cli.time, "perf_counter", clock)
    stream = io.StringIO()
    progress = cli.StderrProgress(stream)
    progress("displacement", 0, 889)
    clock.now += 0.0421
    progress("displacement", 889, 889)
    clock.now += 0.002  # between the stages
    progress("three- and multi-actuator k=1", 0, 889)
    clock.now += 0.0057
    progress("three- and multi-actuator k=1", 889, 889)
    clock.now += 0.003
    progress("animation", 10, 10)  # no start call: timed from the previous stage's end
    assert stream.getvalue().splitlines() == [
        "displacement: 889 frames in 42.1 ms",
        "three- and multi-actuator k=1: 889 frames in 5.7 ms",
        "animation: 10 frames in 3 ms",
    ]


def test_analyze_reports_every_stage_with_a_nonzero_time(tmp_path, capsys):
    assert cli.main(["analyze", str(_trial_file(tmp_path)), "--out", str(tmp_path / "o")]) == cli.EXIT_OK
    timings = re.findall(r"^(.*): 40 frames in ([0-9.]+) (µs|ms|s)$", capsys.readouterr().err, re.MULTILINE)
    assert [stage for stage, _, _ in timings] == ["displacement", "three- and multi-actuator k=1"]
    assert all(float(value) > 0 for _, value, _ in timings)


def test_analysis_announces_each_stage_before_it_runs(tmp_path):
    calls: list[tuple[str, int, int]] = []
    trial = limbmodel.read_trial(_trial_file(tmp_path, rows=8))
    limbmodel.analyze(trial, load_scales=(1.0, 2.0), progress=lambda *call: calls.append(call))
    starts = [stage for stage, done, _ in calls if done == 0]
    assert starts == ["displacement", "three- and multi-actuator k=1", "three- and multi-actuator k=2"]
    assert calls[0] == ("displacement", 0, 8) and calls[-1] == ("three- and multi-actuator k=2", 8, 8)


# --- the summary -------------------------------------------------------------------------------


def test_summary_takes_the_residual_over_solved_frames_and_counts_the_failed(tmp_path, capsys):
    """One unreachable frame: no 'max closure residual nan'; each analysis counts the failed frames by status."""
    path = _trial_file(tmp_path, rows=12, unreachable=(4,))
    assert cli.main(["analyze", str(path), "--out", str(tmp_path / "o")]) == cli.EXIT_FRAMES_FAILED
    err = capsys.readouterr().err
    assert "nan" not in err
    line = next(x for x in err.splitlines() if x.startswith("displacement: 11/12"))
    assert line.startswith("displacement: 11/12 frames ok (unreachable 1), max closure residual ")
    assert line.endswith(" over the 11 solved frames")
    assert float(line.split("residual ")[1].split()[0]) < 1e-10
    assert "three-actuator k=1: 11/12 frames ok (unreachable 1)" in err
    assert "multi-actuator k=1: 11/12 frames ok (unreachable 1)" in err


def test_summary_of_unreachable_wrists_counts_them(tmp_path, capsys):
    path = _trial_file(tmp_path, rows=6, unreachable=tuple(range(6)))
    assert cli.main(["analyze", str(path), "--out", str(tmp_path / "o")]) == cli.EXIT_FRAMES_FAILED
    err = capsys.readouterr().err
    assert "displacement: 0/6 frames ok (unreachable 6)\n" in err and "residual" not in err
    assert "multi-actuator k=1: 0/6 frames ok (unreachable 6)" in err


def test_dynamic_summary_counts_rates_statuses(tmp_path, capsys):
    """Frame 2 unreachable: frames 0-1 are too short a run to differentiate. (The spike test is off: it would
    flag the 2 m jump of r1x as a spike before the displacement could call the wrist unreachable.)"""
    path = _trial_file(tmp_path, rows=14, unreachable=(2,))
    argv = ["analyze", str(path), "--out", str(tmp_path / "o"), "--dynamics", "--spikes", "off"]
    assert cli.main(argv) == cli.EXIT_FRAMES_FAILED
    err = capsys.readouterr().err
    assert "rates: 11/14 frames ok (short_run 2, unreachable 1); force analyses are dynamic" in err


def test_summary_of_a_clean_run_says_nothing_more(tmp_path, capsys):
    assert cli.main(["analyze", str(_trial_file(tmp_path, rows=6)), "--out", str(tmp_path / "o")]) == cli.EXIT_OK
    err = capsys.readouterr().err
    assert re.search(r"^displacement: 6/6 frames ok, max closure residual \d\.\de-\d\d$", err, re.MULTILINE)
    assert "multi-actuator k=1: 6/6 frames ok\n" in err


# --- warnings ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_normal_runs_raise_no_warning(tmp_path, capsys):
    """Static and dynamic, with figures and the report, and an unreachable frame: any warning fails the run."""
    path = _trial_file(tmp_path, rows=60, unreachable=(30,))
    for extra in ([], ["--dynamics"]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out = tmp_path / f"o{len(extra)}"
            code = cli.main(["analyze", str(path), "--out", str(out), "--report", *extra])
        err = capsys.readouterr().err
        assert code == cli.EXIT_FRAMES_FAILED, err
        assert "warning" not in err.lower()


def test_report_of_a_trial_with_no_solved_frame_raises_no_warning(tmp_path):
    from limbmodel.report.markdown import render_report

    trial = limbmodel.read_trial(_trial_file(tmp_path, rows=6, unreachable=tuple(range(6))))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report = render_report(limbmodel.analyze(trial))
    assert "max cond nan, min cond nan" in report


def _warning_analysis(monkeypatch) -> None:
    """analyze() that also emits a NumPy RuntimeWarning, as an absurd input can."""
    import limbmodel.pipeline

    real = limbmodel.pipeline.analyze

    def analyze(*args, **kwargs):
        np.float64(1e308) * np.float64(10.0)  # RuntimeWarning: overflow encountered in scalar multiply
        return real(*args, **kwargs)

    monkeypatch.setattr(limbmodel.pipeline, "analyze", analyze)


def test_quiet_silences_python_warnings(tmp_path, capsys, monkeypatch):
    _warning_analysis(monkeypatch)
    path = _trial_file(tmp_path, rows=5)
    assert cli.main(["analyze", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == cli.EXIT_OK
    assert capsys.readouterr().err == ""
    with warnings.catch_warnings(record=True) as caught:  # the caller's filters are back after main()
        warnings.simplefilter("always")
        np.float64(1e308) * np.float64(10.0)
    assert len(caught) == 1


def test_warnings_without_quiet_are_one_line_each(tmp_path, capsys, monkeypatch):
    _warning_analysis(monkeypatch)
    path = _trial_file(tmp_path, rows=5)
    assert cli.main(["analyze", str(path), "--out", str(tmp_path / "o")]) == cli.EXIT_OK
    err = capsys.readouterr().err
    assert "limbmodel: warning: RuntimeWarning: overflow encountered" in err
    assert "site-packages" not in err and "Traceback" not in err


@pytest.mark.slow
def test_absurd_load_under_quiet_prints_no_warning(tmp_path, capsys):
    """Fdx = 1e200 on one frame, with figures: NumPy overflows in the figures; --quiet keeps stderr clean."""
    lines = _trial_file(tmp_path, rows=12).read_text().splitlines()
    fields = lines[5].split(",")
    fields[COLUMNS.index("Fdx_N")] = "1e200"
    lines[5] = ",".join(fields)
    path = tmp_path / "absurd.csv"
    path.write_text("\n".join(lines) + "\n")
    code = cli.main(["analyze", str(path), "--out", str(tmp_path / "o"), "--report", "--quiet"])
    err = capsys.readouterr().err
    assert "warning" not in err.lower() and "Traceback" not in err
    assert code in (cli.EXIT_OK, cli.EXIT_FRAMES_FAILED)


@pytest.mark.slow
def test_batch_workers_inherit_quiet(tmp_path, capfd):
    """A local pool's forked workers run under the --quiet filter too: no warning from the absurd trials (capfd:
    the workers write to file descriptor 2)."""
    trials = []
    for name in ("a.csv", "b.csv"):
        lines = _trial_file(tmp_path, rows=12, name=name).read_text().splitlines()
        fields = lines[5].split(",")
        fields[COLUMNS.index("Fdx_N")] = "1e200"
        lines[5] = ",".join(fields)
        (tmp_path / name).write_text("\n".join(lines) + "\n")
        trials.append(str(tmp_path / name))
    code = cli.main(["batch", *trials, "--out", str(tmp_path / "o"), "--report", "--quiet", "--jobs", "2"])
    err = capfd.readouterr().err
    assert "warning" not in err.lower() and "Traceback" not in err
    assert code in (cli.EXIT_OK, cli.EXIT_FRAMES_FAILED)


# --- to_dataframe ------------------------------------------------------------------------------


def test_dynamic_to_dataframe_has_the_rates_files(tmp_path):
    """Issue 15 §7: to_dataframe() of a dynamic analysis has velocities.csv's and accelerations.csv's columns."""
    pd = pytest.importorskip("pandas")
    trial = limbmodel.read_trial(_trial_file(tmp_path, rows=30))
    result = limbmodel.analyze(trial, dynamics=True, load_scales=(1.0, 1.5))
    paths = limbmodel.write_results(result, tmp_path / "o")
    df = result.to_dataframe()
    assert list(dict.fromkeys(df.columns.get_level_values(0))) == [p.stem for p in paths]
    assert {"velocities", "accelerations"} <= set(df.columns.get_level_values(0))
    for p in paths:
        csv = pd.read_csv(p, keep_default_na=False, na_values=["nan"], dtype={"status": str, "singular": str})
        frame = df[p.stem]
        assert list(frame.columns) == list(csv.columns), p.name
        for name in csv.columns:
            if csv[name].dtype.kind == "f":
                np.testing.assert_allclose(frame[name].to_numpy(float), csv[name], rtol=1e-3, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(df["velocities"]["theta4_deg_s"], np.rad2deg(result.rates["theta4"][0]))
    np.testing.assert_array_equal(df["accelerations"]["hD_mm_s2"], result.rates["hD"][1] * 1e3)
    assert "velocities" not in set(limbmodel.analyze(trial).to_dataframe().columns.get_level_values(0))
