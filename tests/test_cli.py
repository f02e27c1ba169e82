"""The command line, end to end: bad inputs, exit codes, output-directory safety, Ctrl-C.

Contract under test (cli.py docstring, docs/guide/cli.md): exit 0 every frame solved; 1 some frames
failed (all result files written, per-frame ``status``); 2 bad input (a one-line message on
stderr naming the problem, nothing written: ``--out`` not even created, files already there
untouched byte for byte); 3 an output could not be written; 4 internal error; 130/143/129
interrupted by SIGINT/SIGTERM/SIGHUP (previous results untouched). Never a traceback.
Result sets as a unit (staging, swap, lock, leftovers) are tested in tests/test_result_sets.py.

Most runs call :func:`limbmodel.cli.main` in-process on small slices of the demo trial; a few
run the installed ``limbmodel`` script or ``python -m limbmodel`` in a subprocess to check the
exit status the shell sees.
"""

from __future__ import annotations

import csv
import dataclasses
import errno
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import limbmodel
import limbmodel.io.atomic as atomic_module
import limbmodel.io.files as files_module
import limbmodel.io.writers as writers_module
from limbmodel import cli
from limbmodel.cli import main
from limbmodel.errors import (
    InvalidParameterError,
    LimbModelError,
    OutputError,
    TrialFormatError,
    UnknownCoordinateError,
)
from limbmodel.io.trial import read_trial
from limbmodel.names import COORDINATES
from limbmodel.physics.sharing import VARIABLES, SharingWeights
from limbmodel.pipeline import analyze, check_options

DEMO = Path(limbmodel.__file__).parent / "data" / "paper_like_trial.csv"
DEMO_ROWS = 889
RESULT_FILES = ("displacement.csv", "forces_three_actuator.csv", "forces_multi_actuator.csv")

with DEMO.open(encoding="utf-8", newline="") as _f:
    _DEMO_TABLE = list(csv.reader(_f))
HEADER: list[str] = _DEMO_TABLE[0]
DEMO_DATA: list[list[str]] = _DEMO_TABLE[1:]
COL = {name: i for i, name in enumerate(HEADER)}


def _wrench(joints: tuple[str, ...]) -> list[str]:
    return [f"{k}{j}{a}_{'N' if k == 'F' else 'Nm'}" for j in joints for k in "FT" for a in "xyz"]


# The result files' headers (docs/guide/results.md; extra columns are allowed after these).
DISPLACEMENT_HEAD = ["t_s", *[f"theta{i}_deg" for i in range(1, 13)], "hD_mm", "closure_residual", "status"]
THREE_HEAD = [
    "t_s",
    *_wrench(("12", "32", "42", "43", "13")),
    "tau_theta1_Nm",
    "tau_theta2_Nm",
    "tau_theta3_Nm",
    "cond",
    "singular",
    "status",
]
MULTI_HEAD = ["t_s", *_wrench(("12", "32", "42", "43")), "objective", "status"]
HEADS = {"displacement": DISPLACEMENT_HEAD, "forces_three_actuator": THREE_HEAD, "forces_multi_actuator": MULTI_HEAD}


# --------------------------------------------------------------------------------------------- helpers


def rows(n: int = 12, start: int = 0) -> list[list[str]]:
    """A fresh, mutable copy of ``n`` demo rows."""
    return [list(r) for r in DEMO_DATA[start : start + n]]


def write_trial(path: Path, data: list[list[str]], header: list[str] = HEADER) -> Path:
    with path.open("w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        w.writerows(data)
    return path


@dataclasses.dataclass
class Run:
    code: int
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


def run(argv: list[str], capsys) -> Run:
    """main(argv) in-process; an argparse SystemExit counts as its exit code."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    out, err = capsys.readouterr()
    return Run(code, out, err)


def assert_no_traceback(text: str) -> None:
    assert "Traceback" not in text, text
    assert 'File "' not in text, text


def assert_bad_input(res: Run, needles: tuple[str, ...], argparse_error: bool = False, code: int = 2) -> None:
    """Exit ``code`` (2), nothing on stdout, no traceback, one clear error line naming every needle."""
    assert res.code == code, res
    assert res.out == ""
    assert_no_traceback(res.err)
    lines = res.err_lines
    if argparse_error:  # argparse prints the usage, then one error line
        assert lines and lines[-1].startswith("limbmodel analyze: error:"), res.err
    else:
        assert len(lines) == 1, res.err
        assert lines[0].startswith("limbmodel: error: "), res.err
    for needle in needles:
        assert needle in lines[-1], (needle, lines[-1])


def snapshot(directory: Path) -> dict[str, tuple[bytes, int, int]]:
    """Every entry (hidden ones too): name -> (bytes, inode, mtime_ns)."""
    snap = {}
    for p in sorted(directory.iterdir()):
        s = p.stat()
        snap[p.name] = (p.read_bytes() if p.is_file() else b"<dir>", s.st_ino, s.st_mtime_ns)
    return snap


def read_result(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(encoding="utf-8", newline="") as f:
        table = list(csv.reader(f))
    header, body = table[0], table[1:]
    assert all(len(r) == len(header) for r in body), f"{path.name}: ragged rows"
    return header, [dict(zip(header, r, strict=True)) for r in body]


def physical_columns(header: list[str]) -> list[str]:
    """The columns that carry results (not t_s, status and solver diagnostics)."""
    return [c for c in header if c.endswith(("_deg", "_mm", "_N", "_Nm")) or c == "objective"]


def assert_status_consistent(path: Path) -> list[str]:
    """'ok' rows carry finite numbers, other rows NaN in every physical column; return the statuses."""
    header, body = read_result(path)
    cols = physical_columns(header)
    assert cols
    for i, r in enumerate(body):
        values = np.array([float(r[c]) for c in cols])
        if r["status"] == "ok":
            assert np.isfinite(values).all(), f"{path.name} row {i}: status ok but non-finite numbers"
        else:
            assert np.isnan(values).all(), f"{path.name} row {i}: status {r['status']} but numbers"
    return [r["status"] for r in body]


def assert_complete_results(
    out: Path, n_rows: int, names=RESULT_FILES, actuators: tuple[str, ...] = ("theta1", "theta2", "theta3")
) -> None:
    """The named result files exist, parse, have the documented header and n_rows rows; no stray hidden files."""
    for name in names:
        header, body = read_result(out / name)
        kind = name.split("_k")[0].removesuffix(".csv")
        if kind == "forces_three_actuator":
            taus = iter(f"tau_{a}_{'N' if a in ('hD', 'r1x', 'r1y') else 'Nm'}" for a in actuators)
            expected = [next(taus) if c.startswith("tau_") else c for c in HEADS[kind]]
        else:
            expected = HEADS[kind]
        assert header[: len(expected)] == expected, name
        assert len(body) == n_rows, name
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def populate_old_results(out: Path) -> dict[str, tuple[bytes, int, int]]:
    """An output directory from an earlier run: the three result files, run.json and unrelated files."""
    out.mkdir()
    for name in (*RESULT_FILES, "run.json"):
        (out / name).write_text(f"old {name}\n", encoding="utf-8")
    (out / "notes.txt").write_text("keep me\n", encoding="utf-8")
    (out / ".hidden").write_bytes(b"\x00keep")
    return snapshot(out)


# ------------------------------------------------------------------------------- exit 2: bad input


def _file(name: str, content: str | bytes) -> Callable[[Path], list[str]]:
    def make(tmp: Path) -> list[str]:
        p = tmp / name
        p.write_bytes(content) if isinstance(content, bytes) else p.write_text(content, encoding="utf-8")
        return ["analyze", p]

    return make


def _mutated(name: str, mutate: Callable[[list[list[str]]], None], header: list[str] = HEADER):
    def make(tmp: Path) -> list[str]:
        data = rows()
        mutate(data)
        return ["analyze", write_trial(tmp / name, data, header)]

    return make


def _drop_column(column: str):
    def make(tmp: Path) -> list[str]:
        i = COL[column]
        data = [r[:i] + r[i + 1 :] for r in rows()]
        return ["analyze", write_trial(tmp / "missing.csv", data, HEADER[:i] + HEADER[i + 1 :])]

    return make


def _renamed(old: str, new: str):
    return _mutated("unit.csv", lambda d: None, [new if h == old else h for h in HEADER])


def _set(row: int, column: str, value: str):
    def mutate(d: list[list[str]]) -> None:
        d[row][COL[column]] = value

    return mutate


def _good_with(*options: str):
    def make(tmp: Path) -> list[str]:
        return ["analyze", write_trial(tmp / "good.csv", rows()), *options]

    return make


def _directory_trial(tmp: Path) -> list[str]:
    (tmp / "adir.csv").mkdir()
    return ["analyze", tmp / "adir.csv"]


def _fifo(tmp: Path) -> list[str]:
    os.mkfifo(tmp / "pipe.csv")  # no writer: opening it for reading would hang
    return ["analyze", tmp / "pipe.csv"]


def _non_increasing(d: list[list[str]]) -> None:
    d[5][COL["t_s"]] = d[3][COL["t_s"]]


def _ragged(d: list[list[str]]) -> None:
    del d[2][-1]


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    make: Callable[[Path], list[str]]
    needles: tuple[str, ...]
    argparse_error: bool = False


# Data row k (0-based) of a trial is file row k + 2: the header is row 1.
BAD_FILES = [
    Case("empty_file", _file("empty.csv", ""), ("empty.csv", "empty file")),
    Case("blank_lines_only", _file("blank.csv", "\n  \n\n"), ("blank.csv", "empty file")),
    Case("header_only", _file("header.csv", ",".join(HEADER) + "\n"), ("header.csv", "no data rows")),
    Case("no_header", _file("nohdr.csv", ",".join(DEMO_DATA[0]) + "\n"), ("nohdr.csv", "no header", "r1x_mm")),
    Case(
        "missing_column",
        _drop_column("Tdz_Nm"),
        ("missing.csv", "row 1", "missing column Tdz_Nm", "expected columns", "r1x_mm|r1x_m"),
    ),
    Case(
        "unknown_unit_r1x_cm",
        _renamed("r1x_mm", "r1x_cm"),
        ("unit.csv", "row 1", "column 'r1x_cm'", "unknown unit 'cm'", "r1x_mm", "r1x_m"),
    ),
    Case(
        "unknown_unit_theta11_grad",
        _renamed("theta11_deg", "theta11_grad"),
        ("column 'theta11_grad'", "theta11_deg", "theta11_rad"),
    ),
    Case(
        "non_numeric_value",
        _mutated("text.csv", _set(3, "Fdz_N", "ten")),
        ("text.csv", "row 5", "column 'Fdz_N'", "not a number", "'ten'"),
    ),
    Case("infinite_value", _mutated("inf.csv", _set(0, "Tdx_Nm", "-inf")), ("row 2", "column 'Tdx_Nm'", "infinite")),
    Case(
        "time_not_increasing",
        _mutated("time.csv", _non_increasing),
        ("time.csv", "row 7", "column 't_s'", "does not increase"),
    ),
    Case(
        "time_repeated",
        _mutated("same.csv", lambda d: d[1].__setitem__(COL["t_s"], d[0][COL["t_s"]])),
        ("row 3", "column 't_s'", "does not increase"),
    ),
    Case("ragged_row", _mutated("ragged.csv", _ragged), ("ragged.csv", "row 4", "fields")),
    Case("trial_is_a_directory", _directory_trial, ("adir.csv", "directory")),
    Case("binary_file", _file("blob.bin", bytes(range(256)) * 8), ("blob.bin", "row 1", "binary")),
    Case("not_utf8", _file("latin1.csv", (",".join(HEADER) + "\n0,caf\xe9\n").encode("latin-1")), ("UTF-8",)),
    Case("fifo_without_writer", _fifo, ("pipe.csv", "FIFO", "not a regular trial file")),
    Case("character_device", lambda tmp: ["analyze", Path("/dev/zero")], ("/dev/zero", "character device")),
    Case(
        "theta11_beyond_720_deg",
        _mutated("turns.csv", _set(4, "theta11_deg", "721")),
        ("turns.csv", "row 6", "column 'theta11_deg'", "720 deg"),
    ),
    Case("missing_trial_file", lambda tmp: ["analyze", tmp / "nowhere.csv"], ("nowhere.csv", "no such file")),
]
BAD_OPTIONS = [
    Case(
        "unknown_actuator",
        _good_with("--actuators", "theta1,elbow,theta3"),
        ("unknown coordinate 'elbow'", "valid coordinates are", *COORDINATES),
    ),
    Case("duplicate_actuator", _good_with("--actuators", "theta1,theta1,theta3"), ("3 distinct", "theta1, theta1")),
    Case("two_actuators", _good_with("--actuators", "theta1,theta2"), ("3 distinct",)),
    Case("four_actuators", _good_with("--actuators", "theta1,theta2,theta3,theta4"), ("3 distinct",)),
    Case("negative_weight", _good_with("--weights", "1,-1,1,1,1"), ("w2", "> 0", "-1")),
    Case("zero_weight", _good_with("--weights", "1,1,1,1,0"), ("w5", "> 0")),
    Case("nan_weight", _good_with("--weights", "nan,1,1,1,1"), ("w1", "finite")),
    Case("negative_s1", _good_with("--s1", "-0.01"), ("s1", "> 0", "-0.01")),
    Case(
        "weights_too_few",
        _good_with("--weights", "1,1,1"),
        ("--weights", "5 comma-separated", "got 3"),
        argparse_error=True,
    ),
    Case("weights_not_numbers", _good_with("--weights", "1,a,1,1,1"), ("--weights", "'1,a,1,1,1'"), True),
    Case(
        "unknown_bound_variable",
        _good_with("--bound", "T99x_Nm=-5:5"),
        ("unknown QP variable 'T99x_Nm'", *VARIABLES),
    ),
    Case("bound_low_above_high", _good_with("--bound", "T32x_Nm=5:-5"), ("T32x_Nm", "lower 5.0 > upper -5.0")),
    Case("bound_malformed", _good_with("--bound", "T32x_Nm=5"), ("--bound", "NAME=LOW:HIGH", "'T32x_Nm=5'"), True),
    Case("negative_load_scale", _good_with("--load-scale", "-1"), ("load scale", ">= 0", "-1")),
    Case("nan_load_scale", _good_with("--load-scale", "nan"), ("load scale", "nan")),
    Case("load_scale_not_a_number", _good_with("--load-scale", "big"), ("--load-scale", "'big'"), True),
    Case("singular_cond_below_one", _good_with("--singular-cond", "0.5"), ("singular_cond", "> 1", "0.5")),
]
BAD_INPUTS = BAD_FILES + BAD_OPTIONS


BAD_INPUT_PARAMS = [pytest.param(case, id=case.id) for case in BAD_INPUTS]


@pytest.mark.parametrize("case", BAD_INPUT_PARAMS)
def test_bad_input_exits_2_and_does_not_create_out(case: Case, tmp_path: Path, capsys) -> None:
    argv = case.make(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "out" / "nested"
    res = run([*argv, "--out", out], capsys)
    assert_bad_input(res, case.needles, case.argparse_error)
    assert not (tmp_path / "out").exists(), "exit 2 created the output directory"
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.parametrize("case", BAD_INPUT_PARAMS)
def test_bad_input_leaves_existing_out_untouched(case: Case, tmp_path: Path, capsys) -> None:
    argv = case.make(tmp_path)
    out = tmp_path / "out"
    before = populate_old_results(out)
    res = run([*argv, "--out", out, "--overwrite"], capsys)
    assert_bad_input(res, case.needles, case.argparse_error)
    assert snapshot(out) == before


def test_no_subcommand_and_unknown_option_exit_2(capsys) -> None:
    res = run([], capsys)
    assert res.code == 2 and "COMMAND" in res.err_lines[-1]
    res = run(["analyze", DEMO, "--out", "x", "--bogus"], capsys)
    assert res.code == 2 and "--bogus" in res.err_lines[-1]
    res = run(["analyze", DEMO], capsys)
    assert res.code == 2 and "--out" in res.err_lines[-1]
    assert_no_traceback(res.err)


# ------------------------------------------------------------------------------- the output directory


def test_out_under_a_regular_file(tmp_path: Path, capsys) -> None:
    trial = write_trial(tmp_path / "good.csv", rows())
    blocker = tmp_path / "blocker"
    blocker.write_text("I am a file\n")
    before = snapshot(tmp_path)
    res = run(["analyze", trial, "--out", blocker / "sub" / "dir"], capsys)
    assert_bad_input(res, ("cannot write to output directory", "blocker/sub/dir", "Not a directory"), code=3)
    assert snapshot(tmp_path) == before


def test_out_is_a_regular_file(tmp_path: Path, capsys) -> None:
    trial = write_trial(tmp_path / "good.csv", rows())
    target = tmp_path / "results.csv"
    target.write_text("precious\n")
    before = snapshot(tmp_path)
    res = run(["analyze", trial, "--out", target, "--overwrite"], capsys)
    assert_bad_input(res, ("results.csv", "not a directory", "previous results untouched"), code=3)
    assert snapshot(tmp_path) == before


def test_read_only_out_directory(tmp_path: Path, capsys, monkeypatch) -> None:
    """As root chmod does not block writes; simulate EACCES on creating the staging directory instead."""
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "ro"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    before = snapshot(out)
    real_mkdir = os.mkdir

    def denied(path, *a, **k):
        if "limbmodel-stage" in str(path):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_mkdir(path, *a, **k)

    monkeypatch.setattr(os, "mkdir", denied)
    res = run(["analyze", trial, "--out", out], capsys)
    monkeypatch.undo()
    assert_bad_input(res, ("cannot write to output directory", "ro", "Permission denied"), code=3)
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.csv", "ro"]


def test_write_failure_mid_run_is_reported_cleanly(tmp_path: Path, capsys, monkeypatch) -> None:
    """Disk full on the second result file: exit 3, one line naming it, nothing written, no temporary file."""
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    real_open, calls = os.open, []

    def full_disk(path, flags, *a, **k):
        if str(path).endswith(".tmp"):
            calls.append(path)
            if len(calls) == 2:
                raise OSError(errno.ENOSPC, "No space left on device")
        return real_open(path, flags, *a, **k)

    monkeypatch.setattr(atomic_module.os, "open", full_disk)
    res = run(["analyze", trial, "--out", out, "--quiet"], capsys)
    monkeypatch.undo()
    assert res.code == 3
    assert_no_traceback(res.err)
    assert len(res.err_lines) == 1
    assert "forces_three_actuator.csv" in res.err and "No space left" in res.err
    assert "previous results untouched" in res.err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.csv"]


def test_existing_results_without_overwrite(tmp_path: Path, capsys) -> None:
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    before = populate_old_results(out)
    res = run(["analyze", trial, "--out", out], capsys)
    assert_bad_input(res, ("already holds", *RESULT_FILES, "--overwrite"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.csv", "out"]
    assert snapshot(out) == before


def test_one_existing_result_without_overwrite(tmp_path: Path, capsys) -> None:
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    out.mkdir()
    (out / "forces_multi_actuator.csv").write_text("old\n")
    before = snapshot(out)
    res = run(["analyze", trial, "--out", out], capsys)
    assert_bad_input(res, ("forces_multi_actuator.csv", "--overwrite"))
    assert "displacement.csv" not in res.err
    assert snapshot(out) == before


def test_existing_results_with_overwrite(tmp_path: Path, capsys) -> None:
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    before = populate_old_results(out)
    res = run(["analyze", trial, "--out", out, "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert_no_traceback(res.err)
    after = snapshot(out)
    assert set(after) == set(before)
    for name in RESULT_FILES:
        assert after[name][0] != before[name][0]
    assert after["notes.txt"] == before["notes.txt"] and after[".hidden"] == before[".hidden"]
    for name in RESULT_FILES:  # the .hidden file is ours: check the results by hand
        header, body = read_result(out / name)
        assert header[: len(HEADS[name[:-4]])] == HEADS[name[:-4]] and len(body) == 12


# ------------------------------------------------------------------------------ exit 0 and exit 1


def test_analyze_slice_exit_0_with_spec_headers(tmp_path: Path, capsys) -> None:
    trial = write_trial(tmp_path / "slice.csv", rows(50))
    out = tmp_path / "new" / "out"
    res = run(["analyze", trial, "--out", out, "--quiet"], capsys)
    assert res.code == 0, res.err
    assert res.out == ""
    assert res.err == "", "--quiet prints nothing but errors"
    assert sorted(p.name for p in out.iterdir()) == sorted([*RESULT_FILES, "run.json"])
    assert_complete_results(out, 50)
    for name in RESULT_FILES:
        assert set(assert_status_consistent(out / name)) == {"ok"}
    _, body = read_result(out / "forces_three_actuator.csv")
    assert {r["singular"] for r in body} == {"false"}
    t = [float(r["t_s"]) for r in body]
    assert t == pytest.approx([float(r[COL["t_s"]]) for r in rows(50)])


def test_si_unit_spellings_are_accepted(tmp_path: Path, capsys) -> None:
    """r1*_m and theta11_rad (docs/guide/trials.md) give the same results as the mm/deg file."""
    data = rows(8)
    si = [list(r) for r in data]
    for r in si:
        for c in ("r1x_mm", "r1y_mm", "r1z_mm"):
            r[COL[c]] = repr(float(r[COL[c]]) * 1e-3)
        r[COL["theta11_deg"]] = repr(math.radians(float(r[COL["theta11_deg"]])))
    header = [h.replace("_mm", "_m").replace("theta11_deg", "theta11_rad") for h in HEADER]
    a = run(["analyze", write_trial(tmp_path / "a.csv", data), "--out", tmp_path / "a", "--quiet"], capsys)
    b = run(["analyze", write_trial(tmp_path / "b.csv", si, header), "--out", tmp_path / "b", "--quiet"], capsys)
    assert a.code == b.code == 0
    for name in RESULT_FILES:
        ha, ra = read_result(tmp_path / "a" / name)
        hb, rb = read_result(tmp_path / "b" / name)
        assert ha == hb
        for c in physical_columns(ha):
            assert [float(r[c]) for r in rb] == pytest.approx([float(r[c]) for r in ra], rel=1e-9, abs=1e-9)


def test_unreachable_wrist_rows_exit_1(tmp_path: Path, capsys) -> None:
    data = rows(30)
    far = (10, 11, 12)
    for i in far:
        data[i][COL["r1x_mm"]] = "2000"
    out = tmp_path / "out"
    res = run(["analyze", write_trial(tmp_path / "far.csv", data), "--out", out, "--quiet"], capsys)
    assert res.code == 1, res.err
    assert_no_traceback(res.err)
    assert "3 frames have no valid result" in res.err
    assert_complete_results(out, 30)
    for name in RESULT_FILES:
        status = assert_status_consistent(out / name)
        assert [i for i, s in enumerate(status) if s != "ok"] == list(far), name
        assert all(s and s.isidentifier() for s in status), name  # a short reason, not empty


def test_r1z_far_off_every_row_exit_1(tmp_path: Path, capsys) -> None:
    data = rows(10)
    for r in data:
        r[COL["r1z_mm"]] = "500"
    out = tmp_path / "out"
    res = run(["analyze", write_trial(tmp_path / "high.csv", data), "--out", out, "--quiet"], capsys)
    assert res.code == 1, res.err
    assert_no_traceback(res.err)
    assert "10 frames have no valid result" in res.err
    assert_complete_results(out, 10)
    for name in RESULT_FILES:
        assert "ok" not in assert_status_consistent(out / name)


def test_structurally_singular_actuators_exit_1(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    trial = write_trial(tmp_path / "good.csv", rows(10))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # checked in test_singular_actuators_emit_no_warnings
        res = run(["analyze", trial, "--out", out, "--actuators", "theta4,theta5,theta6", "--quiet"], capsys)
    assert res.code == 1, res.err
    assert_no_traceback(res.err)
    assert "10 frames have no valid result" in res.err
    assert_complete_results(out, 10, actuators=("theta4", "theta5", "theta6"))
    header, body = read_result(out / "forces_three_actuator.csv")
    assert {r["status"] for r in body} == {"singular"}
    assert {r["singular"] for r in body} == {"true"}
    assert_status_consistent(out / "forces_three_actuator.csv")
    assert set(assert_status_consistent(out / "displacement.csv")) == {"ok"}
    assert set(assert_status_consistent(out / "forces_multi_actuator.csv")) == {"ok"}


def test_singular_actuators_emit_no_warnings(tmp_path: Path, capsys) -> None:
    """A structurally singular set is flagged, not computed: no 'invalid value in matmul' on stderr."""
    trial = write_trial(tmp_path / "good.csv", rows(5))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run(["analyze", trial, "--out", tmp_path / "o", "--actuators", "theta4,theta5,theta6", "--quiet"], capsys)
    assert res.code == 1
    assert [str(w.message) for w in caught] == []


def test_ok_frames_never_carry_nan(tmp_path: Path, capsys) -> None:
    data = rows(5)
    data[2][COL["Tdx_Nm"]] = "1e308"
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = run(["analyze", write_trial(tmp_path / "huge.csv", data), "--out", out, "--quiet"], capsys)
    assert res.code == 1
    assert_status_consistent(out / "forces_three_actuator.csv")


def test_progress_and_summary_follow_sys_stderr(tmp_path: Path, capsys) -> None:
    trial = write_trial(tmp_path / "good.csv", rows(5))
    res = run(["analyze", trial, "--out", tmp_path / "o"], capsys)
    assert res.code == 0
    assert "wrote 4 files" in res.err
    assert "displacement: 5/5 frames ok" in res.err


# `demo` exiting 0 and `analyze --plots` are covered by tests/test_plots.py.


# ------------------------------------------------------------------------------------------- --help


@pytest.mark.parametrize("command", [[], ["analyze"], ["demo"], ["view"]], ids=["top", "analyze", "demo", "view"])
def test_help_exits_0(command: list[str], capsys) -> None:
    res = run([*command, "--help"], capsys)
    assert res.code == 0
    assert res.out.startswith("usage: limbmodel") and res.err == ""


@pytest.mark.parametrize("command", ["analyze", "demo"])
def test_help_mentions_option_units(command: str, capsys) -> None:
    text = " ".join(run([command, "--help"], capsys).out.split())
    assert "(SI)" in text  # --bound
    assert "s1 of the QP, m" in text  # --s1
    assert "_Nm" in text and "_N," in text  # the bound variables carry their units


def test_analyze_help_documents_trial_units(capsys) -> None:
    text = run(["analyze", "--help"], capsys).out
    assert "r1x_mm" in text and "theta11_deg" in text and "Exit codes" in text


def test_view_help_mentions_units(capsys) -> None:
    text = run(["view", "--help"], capsys).out
    assert any(u in text for u in ("Hz", "per second", "/s"))


# ------------------------------------------------------------------------------------- interruption


def _fsync_interrupting_on(call: int, monkeypatch) -> None:
    """os.fsync raises KeyboardInterrupt on its ``call``-th call: Ctrl-C inside atomic_write_text."""
    real, count = os.fsync, [0]

    def fsync(fd):
        count[0] += 1
        if count[0] == call:
            raise KeyboardInterrupt
        return real(fd)

    monkeypatch.setattr(atomic_module.os, "fsync", fsync)


def test_interrupt_in_a_writer_returns_130(tmp_path: Path, capsys, monkeypatch) -> None:
    def boom(path, result):
        raise KeyboardInterrupt

    monkeypatch.setattr(writers_module, "write_multi_actuator", boom)
    out = tmp_path / "out"
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", out, "--quiet"], capsys)
    assert res.code == 130
    assert_no_traceback(res.err)
    assert "interrupted" in res.err_lines[-1]
    assert not out.exists(), "an interrupted run wrote part of its result set"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.csv"]


def test_interrupt_mid_file_keeps_old_set_and_no_tmp(tmp_path: Path, capsys, monkeypatch) -> None:
    out = tmp_path / "out"
    before = populate_old_results(out)
    _fsync_interrupting_on(2, monkeypatch)  # the temporary forces_three_actuator.csv is fully written
    trial = write_trial(tmp_path / "good.csv", rows())
    res = run(["analyze", trial, "--out", out, "--overwrite", "--quiet"], capsys)
    monkeypatch.undo()
    assert res.code == 130
    assert_no_traceback(res.err)
    assert snapshot(out) == before, "the old result set changed"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.csv", "out"]


def test_interrupt_while_creating_the_stage_leaves_nothing(tmp_path: Path, capsys, monkeypatch) -> None:
    real_mkdir = os.mkdir

    def mkdir_then_interrupt(path, *a, **k):
        real_mkdir(path, *a, **k)
        if "limbmodel-stage" in str(path):
            raise KeyboardInterrupt

    monkeypatch.setattr(os, "mkdir", mkdir_then_interrupt)
    out = tmp_path / "out"
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", out, "--quiet"], capsys)
    monkeypatch.undo()
    assert res.code == 130
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.csv"]


# A deterministic signal: run the CLI in a subprocess that sends itself SIG at a named point, either
# the N-th os.fsync (a result file fully written to its temporary file, not yet renamed) or the end
# of a progress stage. No sleeps: the point is reached exactly once, whatever the machine's speed.
SIGNAL_AT = """
import os, signal, sys
sig, where = getattr(signal, sys.argv[1]), sys.argv[2]
kind, _, at = where.partition(":")
if kind == "fsync":
    real, count = os.fsync, [0]
    def fsync(fd):
        real(fd)
        count[0] += 1
        if count[0] == int(at):
            os.kill(os.getpid(), sig)
    os.fsync = fsync
else:
    import limbmodel.cli as c
    real_progress = c.StderrProgress.__call__
    def progress(self, stage, done, total):
        if stage.startswith(at) and done == total:
            os.kill(os.getpid(), sig)
        real_progress(self, stage, done, total)
    c.StderrProgress.__call__ = progress
from limbmodel.cli import main
sys.exit(main(sys.argv[3:]))
"""


def signalled_run(sig: str, where: str, argv: list) -> subprocess.CompletedProcess:
    """``limbmodel argv`` in a subprocess that sends itself ``sig`` at ``where`` (see SIGNAL_AT)."""
    cmd = [sys.executable, "-c", SIGNAL_AT, sig, where, *map(str, argv)]
    return subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300)


def _old_demo_set(out: Path) -> dict[str, tuple[bytes, int, int]]:
    """A complete earlier demo result set (every planned name, old contents) plus user files."""
    from limbmodel.report.markdown import planned_report_files

    out.mkdir()
    for name in [*files_module.planned_files(cli.DEMO_LOAD_SCALES), *planned_report_files((1.0,), True)]:
        (out / name).write_text(f"old {name}\n", encoding="utf-8")
    (out / "notes.txt").write_text("keep me\n", encoding="utf-8")
    return snapshot(out)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize(
    ("sig", "where"),
    [("SIGINT", "progress:displacement"), ("SIGINT", "fsync:2"), ("SIGTERM", "fsync:1"), ("SIGHUP", "fsync:3")],
)
def test_signal_during_analyze_keeps_old_set(sig: str, where: str, tmp_path: Path) -> None:
    """SIGINT, SIGTERM, SIGHUP during `analyze DEMO --overwrite`: 128 + signal, old set byte for byte."""
    out = tmp_path / "out"
    before = populate_old_results(out)
    p = signalled_run(sig, where, ["analyze", DEMO, "--out", out, "--overwrite", "--quiet"])
    assert p.returncode == 128 + getattr(signal, sig), p.stderr
    assert_no_traceback(p.stderr)
    assert f"interrupted by {sig}; previous results untouched" in p.stderr
    assert snapshot(out) == before
    assert sorted(q.name for q in tmp_path.iterdir()) == ["out"]


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.slow
@pytest.mark.parametrize(("sig", "where"), [("SIGINT", "fsync:5"), ("SIGTERM", "fsync:12"), ("SIGINT", "fsync:19")])
def test_signal_during_demo_keeps_old_figures_report_and_csvs(sig: str, where: str, tmp_path: Path) -> None:
    """Regression: Ctrl-C during `demo --overwrite` left new CSVs beside old figures and an old report.

    fsync 5 is a CSV, 12 a figure, 19 the report: the last file of the set.
    """
    out = tmp_path / "demo"
    before = _old_demo_set(out)
    p = signalled_run(sig, where, ["demo", "--out", out, "--overwrite", "--quiet"])
    assert p.returncode == 128 + getattr(signal, sig), p.stderr
    assert_no_traceback(p.stderr)
    assert snapshot(out) == before
    assert sorted(q.name for q in tmp_path.iterdir()) == ["demo"]


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_sigint_inside_a_finalizer_is_not_lost(tmp_path: Path, capsys, monkeypatch) -> None:
    real = files_module.write_results

    class SigintInFinalizer:
        def __del__(self):
            signal.raise_signal(signal.SIGINT)  # the Python-level handler runs here, inside __del__
            for _ in range(100):
                pass

    def write_results(result, out, **kw):
        SigintInFinalizer()  # dropped at once: __del__ runs now
        return real(result, out, **kw)

    monkeypatch.setattr(files_module, "write_results", write_results)
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", tmp_path / "o", "--quiet"], capsys)
    assert res.code == 130, res.err


_INTERRUPT_AT_IMPORT = """
import os, runpy, signal, sys

class InterruptOnImport:
    def find_spec(self, name, path=None, target=None):
        if name == "pinocchio":
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.SIGINT)
        return None

sys.meta_path.insert(0, InterruptOnImport())
sys.argv[0] = "limbmodel"
runpy.run_module("limbmodel", run_name="__main__", alter_sys=True)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigint_during_startup_exits_130(tmp_path: Path) -> None:
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, "-c", _INTERRUPT_AT_IMPORT, "analyze", str(DEMO), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert not out.exists()
    assert p.returncode == 130, p.stderr
    assert_no_traceback(p.stderr)


# ----------------------------------------------------------------------------- real subprocess runs


def _script() -> list[str]:
    exe = shutil.which("limbmodel")
    if exe is None:
        pytest.skip("the limbmodel console script is not on PATH")
    return [exe]


def test_console_script_exit_codes(tmp_path: Path) -> None:
    """The installed `limbmodel` script: exit status 0, 1 and 2 as the shell sees them."""
    exe = _script()
    good = write_trial(tmp_path / "good.csv", rows(10))
    far_rows = rows(10)
    far_rows[4][COL["r1x_mm"]] = "2000"
    far = write_trial(tmp_path / "far.csv", far_rows)
    bad_rows = rows(10)
    bad_rows[6][COL["Fdy_N"]] = "abc"  # (a NaN is a missing value: that frame's status)
    bad = write_trial(tmp_path / "bad.csv", bad_rows)

    def sh(*argv) -> subprocess.CompletedProcess:
        return subprocess.run([*exe, *map(str, argv)], capture_output=True, text=True, timeout=120)

    p = sh("analyze", good, "--out", tmp_path / "o0", "--quiet")
    assert p.returncode == 0, p.stderr
    assert_complete_results(tmp_path / "o0", 10)
    p = sh("analyze", far, "--out", tmp_path / "o1", "--quiet")
    assert p.returncode == 1, p.stderr
    assert "1 frames have no valid result" in p.stderr
    assert_complete_results(tmp_path / "o1", 10)
    p = sh("analyze", bad, "--out", tmp_path / "o2")
    assert p.returncode == 2
    assert p.stdout == ""
    assert p.stderr.strip() == f"limbmodel: error: {bad}, row 8, column 'Fdy_N': not a number: 'abc'"
    assert not (tmp_path / "o2").exists()
    p = sh("analyze", good, "--out", tmp_path / "o3", "--weights", "1,2")
    assert p.returncode == 2 and not (tmp_path / "o3").exists()
    p = sh("--help")
    assert p.returncode == 0 and "Exit codes" in p.stdout


def test_python_dash_m_exit_2(tmp_path: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "limbmodel", "analyze", str(tmp_path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert p.stderr.strip() == f"limbmodel: error: {tmp_path}: is a directory, not a trial file"
    assert not (tmp_path / "o").exists()


def test_view_html_no_traceback(tmp_path: Path) -> None:
    trial = write_trial(tmp_path / "good.csv", rows(10))
    p = subprocess.run(
        [sys.executable, "-m", "limbmodel", "view", str(trial), "--html", str(tmp_path / "a.html"), "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert_no_traceback(p.stderr)
    assert p.returncode in (0, 2), p.stderr
    if p.returncode == 0:
        assert (tmp_path / "a.html").stat().st_size > 0


# -------------------------------------------------------------------------------------- the API


@pytest.mark.parametrize("case", BAD_FILES, ids=lambda c: c.id)
def test_read_trial_raises_trial_format_error(case: Case, tmp_path: Path) -> None:
    """The file cases through the API: a TrialFormatError (a LimbModelError and a ValueError)."""
    argv = case.make(tmp_path)
    assert argv[0] == "analyze" and len(argv) == 2
    with pytest.raises(TrialFormatError) as info:
        read_trial(argv[1])
    e = info.value
    assert isinstance(e, LimbModelError) and isinstance(e, ValueError)
    assert e.path == str(argv[1])
    for needle in case.needles:
        assert needle in str(e)
    row = next((int(n.split()[1]) for n in case.needles if n.startswith("row ")), None)
    if row is not None:
        assert e.row == row
    col = next((n.split("'")[1] for n in case.needles if n.startswith("column '")), None)
    assert e.column == col


def test_api_rejects_bad_options_before_any_work() -> None:
    trial = read_trial(DEMO)
    calls = []

    def progress(stage, done, total):
        calls.append(stage)

    with pytest.raises(UnknownCoordinateError) as info:
        analyze(trial, actuators=("theta1", "nope", "theta3"), progress=progress)
    assert info.value.name == "nope" and info.value.valid == COORDINATES
    with pytest.raises(InvalidParameterError, match="3 distinct"):
        analyze(trial, actuators=("theta1", "theta1", "theta2"), progress=progress)
    with pytest.raises(InvalidParameterError, match="load scale"):
        analyze(trial, load_scales=(1.0, -2.0), progress=progress)
    with pytest.raises(InvalidParameterError, match="unknown QP variable"):
        analyze(trial, bounds={"F99x_N": (0.0, 1.0)}, progress=progress)
    with pytest.raises(InvalidParameterError, match="lower"):
        check_options(("theta1", "theta2", "theta3"), (1.0,), {"T12x_Nm": (1.0, 0.0)})
    with pytest.raises(InvalidParameterError, match="w3"):
        SharingWeights(0.01, 1, 1, -1, 1, 1)
    with pytest.raises(InvalidParameterError, match="s1"):
        SharingWeights(s1=float("inf"))
    assert calls == []
    for exc in (UnknownCoordinateError, InvalidParameterError, OutputError, TrialFormatError):
        assert issubclass(exc, LimbModelError)


def test_api_rejects_bad_singular_cond_before_any_work(tmp_path: Path) -> None:
    trial = read_trial(write_trial(tmp_path / "good.csv", rows(5)))
    calls = []
    with pytest.raises(InvalidParameterError, match="singular_cond"):
        analyze(trial, singular_cond=0.5, progress=lambda stage, done, total: calls.append(stage))
    assert calls == []


# ------------------------------------------------------------------------------ property: any bad cell

_CELL_TEXT = st.text(
    alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters=',"\r\n\x00'),
    max_size=12,
)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    row=st.integers(0, 3),
    column=st.sampled_from(HEADER),
    text=_CELL_TEXT.filter(lambda s: not _is_number(s.strip())),
)
def test_any_non_numeric_cell_is_named(row: int, column: str, text: str, capsys) -> None:
    """Whatever non-numeric text lands in a cell: exit 2, one line naming file, row and column."""
    assume(COL[column] == 0 or text.strip() != "")  # an empty cell elsewhere than t_s is a missing value
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        data = rows(4)
        data[row][COL[column]] = text
        trial = write_trial(tmp / "cell.csv", data)
        res = run(["analyze", trial, "--out", tmp / "out"], capsys)
        if COL[column] == 0 and text.strip().startswith("#"):  # the row reads as a comment line: named so
            assert_bad_input(res, ("cell.csv", f"row {row + 2}", "comment line"))
        else:
            assert_bad_input(res, ("cell.csv", f"row {row + 2}", f"column '{column}'"))
        assert not (tmp / "out").exists()
