"""Errors that point at the likely mistake, through the CLI: exit 2, one line, the hint in it; and the CLI's
options a new user meets first (--version, --quiet, --load-scale lists, --report, help wrapping)."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_cli import COL, DEMO, HEADER, assert_bad_input, rows, run, write_trial

import limbmodel
from limbmodel.cli import get_argument_parser

DEMO_TEXT = DEMO.read_text(encoding="utf-8")
SLICE = "\n".join(DEMO_TEXT.splitlines()[:13]) + "\n"  # header and 12 frames


def _write(tmp: Path, name: str, content: str | bytes) -> Path:
    path = tmp / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8", newline="")
    return path


def _converted(data: list[list[str]], column: str, factor: float) -> list[list[str]]:
    out = [list(r) for r in data]
    for r in out:
        r[COL[column]] = repr(float(r[COL[column]]) * factor)
    return out


LAYOUT_CASES = {
    "semicolon": (SLICE.replace(",", ";"), ("row 1", "this file seems to use ';' as the delimiter",
                                            "limbmodel reads comma-separated files")),
    "semicolon_decimal_comma": (SLICE.replace(",", ";").replace(".", ","), ("seems to use ';' as the delimiter",)),
    "tab": (SLICE.replace(",", "\t"), ("row 1", "seems to use a tab as the delimiter", "comma-separated")),
    "excel_sep_line": ("sep=;\n" + SLICE.replace(",", ";"), ("row 1", "sep=;", "seems to use ';' as the delimiter")),
    "excel_sep_tab_line": ("sep=\t\n" + SLICE.replace(",", "\t"), ("row 1", "'sep=\\t'",
                                                                  "seems to use a tab as the delimiter")),
    "excel_sep_comma_line": ("sep=,\n" + SLICE, ("row 1", "'sep=,'", "remove that line")),
    "leading_comment": ("# exported by Nexus 2.1\n" + SLICE, ("row 1", "comment line '# exported by Nexus 2.1'",
                                                             "remove it", "header must be the first line")),
    "comment_between_rows": (SLICE.replace("\n", "\n# pause\n", 2).replace("\n# pause\n", "\n", 1),
                             ("row 3", "comment line '# pause'")),
    "utf16_bom": (SLICE.encode("utf-16"), ("row 1", "UTF-16", "save it as UTF-8")),
    "utf16le_no_bom": (SLICE.encode("utf-16-le"), ("row 1", "UTF-16", "save it as UTF-8")),
    "utf16be_no_bom": (SLICE.encode("utf-16-be"), ("row 1", "UTF-16", "save it as UTF-8")),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(LAYOUT_CASES))
def test_file_layout_mistakes_are_named(case, tmp_path, capsys):
    content, needles = LAYOUT_CASES[case]
    trial = _write(tmp_path, "trial.csv", content)
    res = run(["analyze", trial, "--out", tmp_path / "out"], capsys)
    assert_bad_input(res, ("trial.csv", *needles))
    assert not (tmp_path / "out").exists()


def test_millimetres_under_metre_names_are_refused_with_the_hint(tmp_path, capsys):
    header = [h.replace("r1x_mm", "r1x_m") for h in HEADER]  # values left in mm: |r1x| ~ 280 "m"
    trial = write_trial(tmp_path / "mm.csv", rows(), header)
    res = run(["analyze", trial, "--out", tmp_path / "out"], capsys)
    assert_bad_input(res, ("row 2", "column 'r1x_m'", "r1x_m values look like millimetres", "did you mean r1x_mm?"))


def test_degrees_under_radian_names_are_refused_with_the_hint(tmp_path, capsys):
    header = [h.replace("theta11_deg", "theta11_rad") for h in HEADER]  # -93.5 "rad"
    trial = write_trial(tmp_path / "deg.csv", rows(), header)
    res = run(["analyze", trial, "--out", tmp_path / "out"], capsys)
    assert_bad_input(res, ("row 2", "theta11_rad values look like degrees", "did you mean theta11_deg?"))


def test_metre_values_in_mm_columns_get_a_hint_after_the_displacement(tmp_path, capsys):
    # Every length in metres under _mm names: the wrist sits within 0.5 mm of the shoulder and no frame solves.
    data = rows(6)
    for c in ("r1x_mm", "r1y_mm", "r1z_mm"):
        data = _converted(data, c, 1e-3)
    trial = write_trial(tmp_path / "m.csv", data)
    res = run(["analyze", trial, "--out", tmp_path / "out", "--quiet"], capsys)
    assert res.code == 1, res.err
    hints = [line for line in res.err_lines if line.startswith("limbmodel: hint: ")]
    assert hints == ["limbmodel: hint: r1x_mm, r1y_mm values look like metres (all within 0.302 mm); "
                     "did you mean r1x_m, r1y_m?"], res.err  # fmt: skip
    assert (tmp_path / "out" / "displacement.csv").is_file()  # the results are written, statuses say why


def test_no_unit_hint_when_frames_solve(tmp_path, capsys):
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows(6)), "--out", tmp_path / "out"], capsys)
    assert res.code == 0 and "limbmodel: hint" not in res.err


def test_unit_hints_cover_radians_and_degrees_mixups():
    from limbmodel.io.trial import Trial, unit_hints

    n = 3
    base = dict(path=None, t_s=[0.0, 0.1, 0.2], r1_m=[[0.28, 0.3, 0.005]] * n, Fd_N=[[0, 0, 0]] * n,
                Td7_Nm=[[0, 0, 0]] * n)  # fmt: skip
    units = {"r1x": "mm", "r1y": "mm", "r1z": "mm"}
    as_np = {k: (v if k == "path" else np.asarray(v, float)) for k, v in base.items()}
    degrees = Trial(**as_np, theta11_rad=np.full(n, 8.0), units={**units, "theta11": "rad"})
    assert unit_hints(degrees) == ["theta11_rad values look like degrees (up to 8); did you mean theta11_deg?"]
    radians = Trial(**as_np, theta11_rad=np.full(n, math.radians(-1.6)), units={**units, "theta11": "deg"})
    assert unit_hints(radians, most_failed=True) == [
        "theta11_deg values look like radians (all within 1.6); did you mean theta11_rad?"
    ]  # the wrist does not move: hinted only when most frames fail
    fine = Trial(**as_np, theta11_rad=np.full(n, -1.6), units={**units, "theta11": "deg"})
    assert unit_hints(fine) == []
    assert unit_hints(Trial(**as_np, theta11_rad=np.full(n, 8.0))) == []  # no file units: no hint


# ------------------------------------------------------------------------------------------- options


def test_version_names_limbmodel_pinocchio_and_proxsuite():
    import pinocchio
    import proxsuite

    run_ = subprocess.run([sys.executable, "-m", "limbmodel", "--version"], capture_output=True, text=True)
    assert run_.returncode == 0, run_.stderr
    line = run_.stdout.strip()
    assert line.startswith(f"limbmodel {limbmodel.__version__} ")
    assert f"Pinocchio {pinocchio.__version__}" in line and f"ProxSuite {proxsuite.__version__}" in line


def test_quiet_prints_nothing_on_success_and_only_the_reason_on_exit_1(tmp_path, capsys):
    good = run(["analyze", write_trial(tmp_path / "good.csv", rows(6)), "--out", tmp_path / "a", "--quiet"], capsys)
    assert (good.code, good.out, good.err) == (0, "", "")
    data = rows(6)
    data[2][COL["r1x_mm"]] = "5000"  # beyond reach
    bad = run(["analyze", write_trial(tmp_path / "far.csv", data), "--out", tmp_path / "b", "--quiet"], capsys)
    assert bad.code == 1 and bad.err_lines == ["1 frames have no valid result; see the status columns"]
    loud = run(["analyze", write_trial(tmp_path / "far2.csv", data), "--out", tmp_path / "c"], capsys)
    assert any(line.startswith("displacement: 5/6 frames ok") for line in loud.err_lines)
    assert any(line.startswith("wrote 4 files") for line in loud.err_lines)  # the 3 CSVs and run.json


def test_load_scale_list_writes_one_file_pair_per_scale(tmp_path, capsys):
    out = tmp_path / "out"
    res = run(["analyze", write_trial(tmp_path / "t.csv", rows(5)), "--out", out, "--load-scale", "1,1.5,2",
               "--quiet"], capsys)  # fmt: skip
    assert res.code == 0, res.err
    names = sorted(p.name for p in out.iterdir())
    expected = ["displacement.csv"] + [f"forces_{a}_actuator{s}.csv" for a in ("multi", "three")
                                       for s in ("", "_k1.5", "_k2")] + ["run.json"]  # fmt: skip
    assert names == expected
    # each scale is its own analysis: the robot load enters linearly into the joint wrenches at fixed gravity
    with (out / "forces_three_actuator_k2.csv").open() as f:
        k2 = list(csv.DictReader(f))
    with (out / "forces_three_actuator.csv").open() as f:
        k1 = list(csv.DictReader(f))
    assert k1[0]["F13z_N"] != k2[0]["F13z_N"]


@pytest.mark.parametrize(
    ("value", "needles"),
    [("1,1", ("load scales must be distinct", "1, 1")), ("1,-2", ("load scale", ">= 0", "-2")),
     ("1,inf", ("load scale", "inf"))],
)  # fmt: skip
def test_bad_load_scale_lists_exit_2(value, needles, tmp_path, capsys):
    res = run(["analyze", write_trial(tmp_path / "t.csv", rows(3)), "--out", tmp_path / "o", "--load-scale", value],
              capsys)  # fmt: skip
    assert_bad_input(res, needles)


def test_load_scale_list_that_is_not_numbers_is_a_usage_error(tmp_path, capsys):
    res = run(["analyze", write_trial(tmp_path / "t.csv", rows(3)), "--out", tmp_path / "o", "--load-scale", "1;2"],
              capsys)  # fmt: skip
    assert_bad_input(res, ("--load-scale", "'1;2'"), argparse_error=True)


@pytest.mark.slow
def test_analyze_report_writes_report_and_figures(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from limbmodel.report.markdown import planned_report_files

    out = tmp_path / "out"
    res = run(["analyze", write_trial(tmp_path / "t.csv", rows(8)), "--out", out, "--report", "--load-scale", "1,2",
               "--quiet"], capsys)  # fmt: skip
    assert res.code == 0, res.err
    for name in planned_report_files((1.0, 2.0), with_report=True):
        assert (out / name).is_file(), name
    report = (out / "report.md").read_text()
    assert "# limbmodel report: t.csv" in report and "k = 1, 2" in report


def _help(command: str | None, columns: int, monkeypatch, capsys) -> str:
    monkeypatch.setenv("COLUMNS", str(columns))
    with pytest.raises(SystemExit):
        get_argument_parser().parse_args(["--help"] if command is None else [command, "--help"])
    return capsys.readouterr().out


@pytest.mark.parametrize("command", ["analyze", "demo", "view", "model", "export-opensim", None])
def test_help_never_breaks_inside_a_name(command, monkeypatch, capsys):
    # Wrapped at 60 columns, the help holds exactly the words it holds unwrapped: no name split at a hyphen,
    # an underscore or a comma, and no long list chopped.
    wide = _help(command, 2000, monkeypatch, capsys)
    narrow = _help(command, 60, monkeypatch, capsys)
    assert narrow.split() == wide.split()
    assert max(len(line) for line in narrow.splitlines()) > 0
    if command == "analyze":
        assert "theta1,theta2,theta3);" in narrow.split() and "--singular-cond" in narrow.split()
