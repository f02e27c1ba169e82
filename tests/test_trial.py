"""Trial reader (docs/guide/trials.md), atomic writing, and the result writers (docs/guide/results.md)."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import limbmodel
import limbmodel.io.atomic as atomic_module
from limbmodel.errors import LimbModelError, OutputError, TrialFormatError
from limbmodel.io.atomic import atomic_write_text
from limbmodel.io.trial import Trial, read_trial
from limbmodel.io.writers import write_displacement, write_multi_actuator, write_three_actuator
from limbmodel.names import COORDINATES
from limbmodel.physics.kinematics import Motion
from limbmodel.physics.results import JointWrenches, MultiActuatorResult, ThreeActuatorResult

DATA = Path(limbmodel.__file__).parent / "data"
DEMO = DATA / "paper_like_trial.csv"
REFERENCE = DATA / "paper_like_reference"
HEADER = "t_s,r1x_mm,r1y_mm,r1z_mm,theta11_deg,Fdx_N,Fdy_N,Fdz_N,Tdx_Nm,Tdy_Nm,Tdz_Nm"
ROWS = [
    "0.00,279.0,301.1,5.0,-93.5,0.0,1.5,10.8,0.0,0.0,0.0",
    "0.01,279.2,301.3,5.0,-94.0,0.1,1.4,10.8,0.0,0.0,0.1",
    "0.02,279.4,301.5,5.0,-94.5,0.2,1.3,10.8,0.0,0.0,0.2",
]
running_as_root = hasattr(os, "geteuid") and os.geteuid() == 0


def write(tmp_path: Path, text: str | bytes, name: str = "trial.csv") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def good_text(header: str = HEADER, rows: list[str] = ROWS) -> str:
    return "\n".join([header, *rows]) + "\n"


def raw_demo() -> tuple[list[str], np.ndarray]:
    with DEMO.open(encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def assert_same_trial(a: Trial, b: Trial) -> None:
    for name in ("t_s", "r1_m", "theta11_rad", "Fd_N", "Td7_Nm"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def assert_valid_trial(t: Trial) -> None:
    n = len(t)
    assert n >= 1
    assert t.t_s.shape == (n,) and t.theta11_rad.shape == (n,)
    assert t.r1_m.shape == t.Fd_N.shape == t.Td7_Nm.shape == (n, 3)
    assert t.inputs.shape == (n, 3)
    assert np.all(np.isfinite(t.t_s))
    for a in (t.r1_m, t.theta11_rad, t.Fd_N, t.Td7_Nm):  # NaN: a missing value, flagged by the conditioning
        assert not np.any(np.isinf(a))
    assert np.all(np.diff(t.t_s) > 0)


# --- reading the demo trial -------------------------------------------------------------------------


def test_demo_trial_converts_to_si():
    header, raw = raw_demo()
    col = {name: raw[:, i] for i, name in enumerate(header)}
    t = read_trial(DEMO)
    assert isinstance(t, Trial) and t.path == DEMO
    assert len(t) == 889 == raw.shape[0]
    assert t.t_s[0] == 0.0 and t.t_s[-1] == pytest.approx(8.88)
    np.testing.assert_allclose(np.diff(t.t_s), 0.01, atol=1e-12)
    np.testing.assert_allclose(t.r1_m[:, 0], col["r1x_mm"] * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(t.r1_m[:, 1], col["r1y_mm"] * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(t.theta11_rad, np.deg2rad(col["theta11_deg"]), rtol=1e-15)
    np.testing.assert_array_equal(t.Fd_N, raw[:, 5:8])
    np.testing.assert_array_equal(t.Td7_Nm, raw[:, 8:11])
    assert t.r1z_m == 0.0
    # first row by hand: r1x = 279.0043787519 mm, theta11 = -93.5 deg, Fdz = 10.791 N
    assert t.r1_m[0, 0] == pytest.approx(0.2790043787519, rel=1e-15)
    assert t.theta11_rad[0] == pytest.approx(-93.5 * math.pi / 180, rel=1e-15)
    assert t.Fd_N[0, 2] == 10.791
    np.testing.assert_array_equal(t.inputs, np.column_stack([t.r1_m[:, :2], t.theta11_rad]))
    assert_valid_trial(t)


def test_trial_arrays_are_read_only():
    t = read_trial(DEMO)
    with pytest.raises(ValueError):
        t.t_s[0] = 1.0
    with pytest.raises(AttributeError):
        t.t_s = np.zeros(3)  # type: ignore[misc]


def test_si_units_give_identical_values(tmp_path):
    """The same trial in m / rad reads to exactly the same SI arrays as the mm / deg one."""
    t = read_trial(DEMO)
    header = HEADER.replace("_mm", "_m").replace("_deg", "_rad")
    rows = [
        ",".join(repr(float(v)) for v in (t.t_s[k], *t.r1_m[k], t.theta11_rad[k], *t.Fd_N[k], *t.Td7_Nm[k]))
        for k in range(len(t))
    ]
    assert_same_trial(read_trial(write(tmp_path, good_text(header, rows))), t)


def test_mixed_units_reordered_columns_extras_and_whitespace(tmp_path):
    base = read_trial(write(tmp_path, good_text(), "base.csv"))
    names = HEADER.split(",")
    table = [r.split(",") for r in ROWS]
    # r1x in m and theta11 in rad, columns reversed, an extra column, padded names and values
    r1x = names.index("r1x_mm")
    th = names.index("theta11_deg")
    names[r1x], names[th] = "r1x_m", "theta11_rad"
    for r in table:
        r[r1x] = repr(float(r[r1x]) * 1e-3)
        r[th] = repr(math.radians(float(r[th])))
    order = list(reversed(range(len(names))))
    header = "  note , " + " , ".join(names[i] for i in order)
    rows = [f" hello {k} ,  " + " ,\t".join(r[i] for i in order) + "  " for k, r in enumerate(table)]
    other = read_trial(write(tmp_path, good_text(header, rows), "other.csv"))
    np.testing.assert_array_equal(other.t_s, base.t_s)
    np.testing.assert_array_equal(other.Fd_N, base.Fd_N)
    np.testing.assert_array_equal(other.Td7_Nm, base.Td7_Nm)
    np.testing.assert_allclose(other.r1_m, base.r1_m, rtol=1e-15)
    np.testing.assert_allclose(other.theta11_rad, base.theta11_rad, rtol=1e-15)
    assert base.r1z_m == pytest.approx(5e-3)


def test_blank_lines_bom_and_crlf_are_tolerated(tmp_path):
    base = read_trial(write(tmp_path, good_text(), "base.csv"))
    text = "\ufeff" + HEADER + "\r\n\r\n" + "\r\n".join(ROWS) + "\r\n\r\n"
    assert_same_trial(read_trial(write(tmp_path, text, "crlf.csv")), base)


def test_single_row_is_a_trial(tmp_path):
    t = read_trial(write(tmp_path, good_text(rows=ROWS[:1])))
    assert len(t) == 1 and t.inputs.shape == (1, 3)


# --- bad input --------------------------------------------------------------------------------------


def replace_field(row: int, column: str, value: str) -> str:
    """The good file with one field of data row ``row`` (0-based) replaced."""
    rows = [r.split(",") for r in ROWS]
    rows[row][HEADER.split(",").index(column)] = value
    return good_text(rows=[",".join(r) for r in rows])


BAD_FILES = {
    # name: (file text, expected row (file line), expected column, words the message must hold)
    "empty": ("", None, None, ["empty"]),
    "blank_only": ("\n  \n\n", None, None, ["empty"]),
    "no_header": ("\n".join(ROWS) + "\n", 1, None, ["no header", "t_s"]),
    "header_only": (HEADER + "\n", None, None, ["no data"]),
    "missing_column": (
        good_text(HEADER.replace("theta11_deg", "pronation"), ROWS),
        1,
        None,
        ["missing column", "theta11_deg|theta11_rad", "Tdz_Nm"],
    ),
    "two_missing": (
        "t_s,r1x_mm,r1y_mm,r1z_mm,theta11_deg,Fdx_N,Fdy_N,Fdz_N,Tdx_Nm\n0,1,2,3,4,5,6,7,8\n",
        1,
        None,
        ["Tdy_Nm, Tdz_Nm"],
    ),
    "unknown_unit": (
        good_text(HEADER.replace("r1x_mm", "r1x_cm")),
        1,
        "r1x_cm",
        ["unknown unit 'cm'", "r1x_mm, r1x_m"],
    ),
    "torque_in_N": (good_text(HEADER.replace("Tdy_Nm", "Tdy_N")), 1, "Tdy_N", ["unknown unit 'N'", "Tdy_Nm"]),
    "no_unit": (good_text(HEADER.replace("theta11_deg", "theta11")), 1, "theta11", ["no unit", "theta11_rad"]),
    "duplicate_exact": (
        good_text(HEADER + ",Fdx_N", [r + ",0" for r in ROWS]),
        1,
        "Fdx_N",
        ["duplicate"],
    ),
    "duplicate_other_unit": (
        good_text(HEADER + ",r1y_m", [r + ",0.3" for r in ROWS]),
        1,
        "r1y_m",
        ["duplicate", "r1y_mm"],
    ),
    "control_char_in_name": (good_text('t_s,"r1x\n_mm"' + HEADER[10:]), 1, None, ["unprintable", "r1x\\n_mm"]),
    "empty_column_name": (good_text(HEADER + ",", [r + ",0" for r in ROWS]), 1, None, ["empty column name"]),
    "too_few_fields": (good_text(rows=[ROWS[0], ROWS[1].rsplit(",", 1)[0], ROWS[2]]), 3, None, ["10 fields", "11"]),
    "too_many_fields": (good_text(rows=[ROWS[0], ROWS[1], ROWS[2] + ",7"]), 4, None, ["12 fields"]),
    "non_numeric": (replace_field(1, "Fdy_N", "abc"), 3, "Fdy_N", ["not a number", "abc"]),
    "empty_time": (replace_field(2, "t_s", "  "), 4, "t_s", ["empty value"]),  # elsewhere: a missing value
    "nan_time": (replace_field(1, "t_s", " nan "), 3, "t_s", ["NaN"]),
    "infinite": (replace_field(2, "Fdz_N", "-inf"), 4, "Fdz_N", ["infinite"]),
    "overflow": (replace_field(1, "t_s", "1e999"), 3, "t_s", ["infinite"]),
    "time_equal": (replace_field(1, "t_s", "0.00"), 3, "t_s", ["does not increase"]),
    "time_decreasing": (replace_field(2, "t_s", "0.005"), 4, "t_s", ["does not increase"]),
    "huge_field": (good_text(rows=[ROWS[0], ROWS[1] + "," + "9" * 200_000]), 3, None, ["malformed CSV"]),
    "unterminated_quote": (good_text(rows=[ROWS[0], '0.01,"279.2', ROWS[2]]), 3, "r1x_mm", ["unclosed quote"]),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_input_names_file_row_and_column(tmp_path, case):
    text, row, column, words = BAD_FILES[case]
    path = write(tmp_path, text, f"bad_{case}.csv")
    with pytest.raises(TrialFormatError) as info:
        read_trial(path)
    err, message = info.value, str(info.value)
    assert isinstance(err, LimbModelError) and isinstance(err, ValueError)
    assert "\n" not in message
    assert path.name in message and err.path == str(path)
    assert err.row == row
    if row is not None:
        assert f"row {row}" in message
    assert err.column == column
    if column is not None:
        assert f"'{column}'" in message
    for w in words:
        assert w in message


def test_r1z_within_tolerance_is_constant(tmp_path):
    t = read_trial(write(tmp_path, replace_field(2, "r1z_mm", "5.0000005")))  # 0.5 nm off
    assert t.r1z_m == pytest.approx(5e-3)


def test_error_row_counts_file_lines_including_blank_lines(tmp_path):
    text = HEADER + "\n\n" + ROWS[0] + "\n\n\n" + ROWS[1].replace("1.4", "x") + "\n"
    with pytest.raises(TrialFormatError) as info:
        read_trial(write(tmp_path, text))
    assert info.value.row == 6 and info.value.column == "Fdy_N"


@pytest.mark.parametrize(
    ("content", "row", "words"),
    [
        (b"t_s,r1x_mm\x00\x01\x02\n", 1, ["binary"]),
        (good_text().encode() + b"\x89PNG\x00", 5, ["binary"]),
        (good_text().encode("utf-16"), 1, ["UTF-16", "save it as UTF-8"]),
        (good_text().encode("utf-16-le"), 1, ["UTF-16", "save it as UTF-8"]),
        (HEADER.encode() + b"\n0.0,\xff\xfe,1\n", 2, ["UTF-8", "0xff"]),
        (good_text().encode() + "é".encode("latin-1"), 5, ["UTF-8", "0xe9"]),
    ],
)
def test_not_text_is_trial_format_error(tmp_path, content, row, words):
    path = write(tmp_path, content)
    with pytest.raises(TrialFormatError) as info:
        read_trial(path)
    assert info.value.row == row and path.name in str(info.value)
    for w in words:
        assert w in str(info.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(TrialFormatError, match=r"nothere\.csv: no such file"):
        read_trial(tmp_path / "nothere.csv")
    with pytest.raises(TrialFormatError, match="is a directory"):
        read_trial(tmp_path)


@pytest.mark.skipif(running_as_root, reason="root can read any file")
def test_unreadable_file(tmp_path):
    path = write(tmp_path, good_text())
    path.chmod(0)
    try:
        with pytest.raises(TrialFormatError, match="cannot read"):
            read_trial(path)
    finally:
        path.chmod(0o644)


def test_read_permission_error_is_trial_format_error(tmp_path, monkeypatch):
    """The same as test_unreadable_file, but also when running as root."""
    path = write(tmp_path, good_text())

    real_open = os.open

    def deny(p, flags, *a, **k):
        if str(p) == str(path):
            raise PermissionError(13, "Permission denied", str(p))
        return real_open(p, flags, *a, **k)

    monkeypatch.setattr(os, "open", deny)
    with pytest.raises(TrialFormatError, match=r"trial\.csv: cannot read the file: Permission denied"):
        read_trial(path)


# --- fuzzing the reader ----------------------------------------------------------------------------

GOOD = good_text()
fuzz_settings = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def read_or_format_error(path: Path) -> None:
    """The reader's whole contract: a valid Trial, or a TrialFormatError, nothing else."""
    try:
        t = read_trial(path)
    except TrialFormatError as e:
        assert str(path) in str(e) and "\n" not in str(e)
    else:
        assert_valid_trial(t)


@fuzz_settings
@given(st.one_of(st.binary(max_size=400), st.text(max_size=400).map(str.encode)))
def test_fuzz_random_content(tmp_path, content):
    read_or_format_error(write(tmp_path, content, "fuzz.csv"))


cell = st.one_of(
    st.sampled_from(["", " ", "nan", "inf", "-0", "1e308", "1e999", "abc", '"', ",", "\n", "\r", "\x00", "é", "_"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=8),
)
mutation = st.one_of(
    st.tuples(st.just("insert"), st.integers(0, len(GOOD)), cell),
    st.tuples(st.just("delete"), st.integers(0, len(GOOD)), st.integers(1, 20)),
    st.tuples(st.just("field"), st.integers(0, len(ROWS)), st.integers(0, 11), cell),
)


def mutate(text: str, m: tuple) -> str:
    if m[0] == "insert":
        return text[: m[1]] + m[2] + text[m[1] :]
    if m[0] == "delete":
        return text[: m[1]] + text[m[1] + m[2] :]
    lines = text.split("\n")
    i = m[1] % len(lines)  # earlier mutations may have removed lines or fields
    fields = lines[i].split(",")
    fields[m[2] % len(fields)] = m[3]
    lines[i] = ",".join(fields)
    return "\n".join(lines)


@fuzz_settings
@given(st.lists(mutation, min_size=1, max_size=4))
def test_fuzz_mutated_valid_file(tmp_path, mutations):
    text = GOOD
    for m in mutations:
        text = mutate(text, m)
    read_or_format_error(write(tmp_path, text.encode("utf-8", "surrogatepass"), "fuzz.csv"))


# --- atomic writing --------------------------------------------------------------------------------


def test_atomic_write_creates_and_replaces(tmp_path):
    target = tmp_path / "out.csv"
    atomic_write_text(target, "a\n")
    atomic_write_text(str(target), "b,é\n")
    assert target.read_bytes() == "b,é\n".encode()
    assert os.listdir(tmp_path) == ["out.csv"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_atomic_write_interrupted_midway_keeps_old_file(tmp_path, monkeypatch, exc):
    target = tmp_path / "out.csv"
    target.write_text("old\n")

    def boom(*args):
        raise exc("interrupted")

    monkeypatch.setattr(atomic_module.os, "fsync", boom)  # after the data went to the temp file
    with pytest.raises(exc):
        atomic_write_text(target, "new\n" * 1000)
    assert target.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["out.csv"]


def test_atomic_write_failing_replace_is_output_error(tmp_path, monkeypatch):
    target = tmp_path / "out.csv"
    target.write_text("old\n")

    def refuse(src, dst):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(atomic_module.os, "replace", refuse)
    with pytest.raises(OutputError, match="out.csv.*Permission denied"):
        atomic_write_text(target, "new\n")
    assert target.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["out.csv"]


def test_writer_interrupted_keeps_old_file(tmp_path, monkeypatch):
    target = tmp_path / "displacement.csv"
    target.write_text("old\n")
    monkeypatch.setattr(atomic_module.os, "replace", lambda src, dst: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        write_displacement(target, fake_motion())
    assert target.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["displacement.csv"]


def test_write_into_missing_directory_or_onto_a_directory(tmp_path):
    with pytest.raises(OutputError, match="nowhere") as info:
        atomic_write_text(tmp_path / "nowhere" / "out.csv", "x")
    assert isinstance(info.value, LimbModelError) and isinstance(info.value, OSError)
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match="file"):
        atomic_write_text(tmp_path / "file" / "out.csv", "x")
    (tmp_path / "adir").mkdir()
    with pytest.raises(OutputError, match="adir"):
        atomic_write_text(tmp_path / "adir", "x")
    assert sorted(os.listdir(tmp_path)) == ["adir", "file"] and os.listdir(tmp_path / "adir") == []


@pytest.mark.skipif(running_as_root, reason="root can write into read-only directories")
def test_write_into_unwritable_directory(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        with pytest.raises(OutputError, match="locked"):
            write_displacement(locked / "displacement.csv", fake_motion())
    finally:
        locked.chmod(0o755)
    assert os.listdir(locked) == []


def test_write_permission_error_is_output_error(tmp_path, monkeypatch):
    """The same as test_write_into_unwritable_directory, but also when running as root."""

    def deny(*args):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(atomic_module.os, "open", deny)
    with pytest.raises(OutputError, match=r"displacement\.csv': Permission denied"):
        write_displacement(tmp_path / "displacement.csv", fake_motion())
    assert os.listdir(tmp_path) == []


# --- writers round-trip ----------------------------------------------------------------------------

N = 4
rng = np.random.default_rng(7)


def fake_motion() -> Motion:
    q = rng.uniform(-2.0, 2.0, (N, len(COORDINATES)))
    q[2] = np.nan
    return Motion(
        t_s=np.arange(N) * 0.01,
        q=q,
        closure_residual=np.array([1e-12, 3e-11, 2.5e-3, 0.0]),
        status=np.array(["ok", "ok", "no_convergence", "ok"]),
        iterations=np.array([3, 2, 30, 1]),
        locked=("r1x", "r1y", "theta11"),
        r1z_m=0.0,
        _index={name: i for i, name in enumerate(COORDINATES)},
    )


def fake_wrenches(joints: tuple[str, ...]) -> JointWrenches:
    w = JointWrenches({j: rng.normal(0, 50, (N, 3)) for j in joints}, {j: rng.normal(0, 5, (N, 3)) for j in joints})
    w.blank(np.array([False, False, True, False]))
    return w


def read_back(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]


def column(rows: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def wrench_names(joints: tuple[str, ...]) -> list[str]:
    return [f"{k}{j}{a}_{u}" for j in joints for k, u in (("F", "N"), ("T", "Nm")) for a in "xyz"]


def reference_header(name: str) -> list[str]:
    with (REFERENCE / name).open(encoding="utf-8") as f:
        return next(csv.reader(f))


def test_write_displacement_round_trip(tmp_path):
    motion = fake_motion()
    path = tmp_path / "displacement.csv"
    write_displacement(path, motion)
    header, rows = read_back(path)
    angles = [f"theta{i}_deg" for i in range(1, 13)]
    assert header == ["t_s", *angles, "hD_mm", "closure_residual", "status", "iterations", "closure_cond"]
    assert header[:14] == reference_header("displacement.csv")
    np.testing.assert_allclose(column(rows, "t_s"), motion.t_s, atol=1e-9)
    for i in range(1, 13):
        np.testing.assert_allclose(column(rows, f"theta{i}_deg"), np.rad2deg(motion[f"theta{i}"]), atol=1e-9)
    np.testing.assert_allclose(column(rows, "hD_mm"), motion["hD"] * 1e3, atol=1e-9)
    np.testing.assert_allclose(column(rows, "closure_residual"), motion.closure_residual, rtol=1e-3)
    assert [r["status"] for r in rows] == list(motion.status)
    assert [r["iterations"] for r in rows] == ["3", "2", "30", "1"]
    assert rows[2]["theta1_deg"] == "nan" and rows[2]["closure_residual"] == "2.500e-03"
    assert rows[1]["t_s"] == "0.010000000" and rows[1]["closure_residual"] == "3.000e-11"
    numeric = np.genfromtxt(path, delimiter=",", skip_header=1, usecols=[*range(15), 16])
    assert numeric.shape == (N, 16) and np.isnan(numeric[2, 1:14]).all() and np.isfinite(numeric[[0, 1, 3]]).all()


def test_write_three_actuator_round_trip(tmp_path):
    joints = ("12", "32", "42", "43", "13")
    result = ThreeActuatorResult(
        t_s=np.arange(N) * 0.01,
        wrenches=fake_wrenches(joints),
        actuators=("theta1", "hD", "r1y"),
        efforts=rng.normal(0, 3, (N, 3)),
        cond=np.array([12.5, 3.1e4, np.nan, 2.0e9]),
        cond_si=np.array([40.0, 7.5e4, np.nan, np.inf]),
        singular=np.array([False, False, False, True]),
        status=np.array(["ok", "ok", "no_convergence", "singular"]),
        load_scale=1.0,
        singular_cond=1e8,
    )
    path = tmp_path / "forces_three_actuator.csv"
    write_three_actuator(path, result)
    header, rows = read_back(path)
    tail = ["tau_theta1_Nm", "tau_hD_N", "tau_r1y_N", "cond", "singular", "status", "cond_si"]
    assert header == ["t_s", *wrench_names(joints), *tail]
    assert header[:31] == reference_header("forces_three_actuator.csv")
    for j in joints:
        for k, a in enumerate("xyz"):
            np.testing.assert_allclose(column(rows, f"F{j}{a}_N"), result.wrenches.force_N[j][:, k], atol=1e-9)
            np.testing.assert_allclose(column(rows, f"T{j}{a}_Nm"), result.wrenches.torque_Nm[j][:, k], atol=1e-9)
    for k, name in enumerate(tail[:3]):
        np.testing.assert_allclose(column(rows, name), result.efforts[:, k], atol=1e-9)
    np.testing.assert_allclose(column(rows, "cond"), result.cond, rtol=1e-3)
    assert [r["cond"] for r in rows] == ["1.250e+01", "3.100e+04", "nan", "2.000e+09"]
    assert [r["cond_si"] for r in rows] == ["4.000e+01", "7.500e+04", "nan", "inf"]
    assert [r["singular"] for r in rows] == ["false", "false", "false", "true"]
    assert [r["status"] for r in rows] == ["ok", "ok", "no_convergence", "singular"]
    assert rows[2]["F43x_N"] == "nan"


def test_write_multi_actuator_round_trip(tmp_path):
    joints = ("12", "32", "42", "43")
    result = MultiActuatorResult(
        t_s=np.arange(N) * 0.01 + 1.0,
        wrenches=fake_wrenches(joints),
        objective=np.array([1.5, 2.25e-2, np.nan, 7.0]),
        primal_residual=np.array([1e-12, 2e-13, np.nan, 3e-12]),
        dual_residual=np.array([4e-11, 5e-12, np.nan, 6e-10]),
        iterations=np.array([5, 6, 0, 8]),
        status=np.array(["ok", "ok", "no_convergence", "ok"]),
        load_scale=2.0,
    )
    path = tmp_path / "forces_multi_actuator.csv"
    write_multi_actuator(path, result)
    header, rows = read_back(path)
    extras = ["primal_residual", "dual_residual", "iterations"]
    assert header == ["t_s", *wrench_names(joints), "objective", "status", *extras]
    assert header[:25] == reference_header("forces_multi_actuator.csv")
    for j in joints:
        for k, a in enumerate("xyz"):
            np.testing.assert_allclose(column(rows, f"F{j}{a}_N"), result.wrenches.force_N[j][:, k], atol=1e-9)
            np.testing.assert_allclose(column(rows, f"T{j}{a}_Nm"), result.wrenches.torque_Nm[j][:, k], atol=1e-9)
    np.testing.assert_allclose(column(rows, "t_s"), result.t_s, atol=1e-9)
    for name in ("objective", "primal_residual", "dual_residual"):
        np.testing.assert_allclose(column(rows, name), getattr(result, name), rtol=1e-3)
    assert [r["objective"] for r in rows] == ["1.500000000e+00", "2.250000000e-02", "nan", "7.000000000e+00"]
    assert [r["iterations"] for r in rows] == ["5", "6", "0", "8"]
    assert [r["status"] for r in rows] == list(result.status)


def test_writer_with_inconsistent_lengths_writes_nothing(tmp_path):
    motion = fake_motion()
    motion.status = motion.status[:2]
    with pytest.raises(ValueError):
        write_displacement(tmp_path / "displacement.csv", motion)
    assert os.listdir(tmp_path) == []


# --- streaming: bounded memory, no hangs -------------------------------------------------------------


def test_line_longer_than_the_limit_is_refused(tmp_path, monkeypatch):
    import limbmodel.io.trial as trial_module

    monkeypatch.setattr(trial_module, "MAX_LINE_BYTES", 64)
    path = write(tmp_path, good_text() + "1" * 200 + "\n")
    with pytest.raises(TrialFormatError, match=r"row \d+: line longer than 64 bytes"):
        read_trial(path)


def test_file_larger_than_the_limit_is_refused_while_reading(tmp_path, monkeypatch):
    import limbmodel.io.trial as trial_module

    text = good_text()
    monkeypatch.setattr(trial_module, "MAX_TRIAL_BYTES", len(text) - 1)
    with pytest.raises(TrialFormatError, match="file larger than"):
        read_trial(write(tmp_path, text))


def test_theta11_at_720_deg_is_accepted_beyond_is_not(tmp_path):
    header, _ = raw_demo()
    i = header.index("theta11_deg")
    for value, ok in (("720", True), ("-720", True), ("720.001", False), ("-1e300", False)):
        rows = [r.split(",") for r in ROWS]
        rows[1][i] = value
        path = write(tmp_path, good_text(rows=[",".join(r) for r in rows]), f"t{value}.csv")
        if ok:
            assert math.isclose(abs(read_trial(path).theta11_rad[1]), 4 * math.pi)
        else:
            with pytest.raises(TrialFormatError, match=r"row 3, column 'theta11_deg': \|theta11\|"):
                read_trial(path)


def test_chunked_writer_is_byte_identical_to_the_csv_module(tmp_path):
    """_write_columns streams in chunks of rows: same bytes as csv.writer over every cell, across chunks."""
    import io

    import limbmodel.io.writers as writers

    n = 2 * writers._ROWS_PER_CHUNK + 17
    rng = np.random.default_rng(3)
    x = rng.normal(scale=1e3, size=n)
    x[::7] = np.nan
    columns = [
        ("t_s", np.arange(n) * 0.01, "%.9f"),
        ("x_N", x, "%.9f"),
        ("cond", np.abs(x) * 1e9, "%.3e"),
        ("status", np.where(np.isnan(x), "no_convergence", "ok"), "%s"),
        ("iterations", rng.integers(0, 50, size=n), "%.0f"),
    ]
    writers._write_columns(tmp_path / "new.csv", columns)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([c[0] for c in columns])
    w.writerows(zip(*[[fmt % v for v in np.asarray(a).tolist()] for _, a, fmt in columns], strict=True))
    assert (tmp_path / "new.csv").read_bytes() == buf.getvalue().encode("utf-8")


@settings(max_examples=300, deadline=None)
@given(
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=40),
    fmt=st.sampled_from(["%.9f", "%.3e", "%.9e", "%.0f", "%.1f", "%.17e"]),
)
def test_compiled_rows_equal_python_formatting_to_the_digit(values, fmt):
    """format_rows prints every double (subnormal, huge, -0.0, ±inf, NaN of either sign) as Python's % does."""
    from limbmodel.io._rows import format_rows

    x = np.array(values)
    x[::3] = -x[::3]  # negative NaNs and zeros too
    labels = (["ok", "singular"] * len(x))[: len(x)]
    expected = "".join(f"{fmt},%s\n" % (v, s) for v, s in zip(x.tolist(), labels, strict=True))
    assert format_rows([x, labels], [fmt, "%s"]) == expected.encode()


@settings(max_examples=500, deadline=None)
@given(
    ticks=st.integers(min_value=-(10**15), max_value=10**15),
    digits=st.integers(min_value=0, max_value=17),
    fmt=st.sampled_from(["%.9f", "%.0f", "%.1f", "%.3f", "%.17f"]),
)
def test_compiled_rows_round_ties_and_near_ties_as_python(ticks, digits, fmt):
    """Values on and next to a rounding boundary (k/2 in the last place, and the doubles beside it)."""
    from limbmodel.io._rows import format_rows

    p = int(fmt[2:-1])
    x = (ticks + 0.5) / 10.0**p * 10.0 ** (digits % 3)  # halfway cases, scaled by 1, 10 or 100
    values = np.array([x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf), ticks / 2.0, -ticks / 2.0])
    assert format_rows([values], [fmt]) == "".join(fmt % v + "\n" for v in values.tolist()).encode()


def test_compiled_rows_at_the_edges_of_the_exact_path():
    """Around 2^64 / 10^p (where the integer path hands over to std::to_chars), subnormals and signed zeros."""
    from limbmodel.io._rows import format_rows

    edges = [2.0**64 / 1e9, 2.0**64 / 1e9 * (1 - 1e-15), 1.8e10, 1.9e10, 5e-324, -5e-324, 2.2250738585072014e-308]
    edges += [0.0, -0.0, -1e-12, 0.5, 1.5, 2.5, -0.5, -2.5, 1e300, -1e300, 0.0000000005, 0.0000000015]
    for fmt in ("%.9f", "%.0f", "%.17f", "%.3e"):
        assert format_rows([np.array(edges)], [fmt]) == "".join(fmt % v + "\n" for v in edges).encode(), fmt


@pytest.mark.parametrize("fmt", ["%d", "%.9g", "%9f", "%.f", "%.100f", "f"])
def test_compiled_rows_refuse_formats_they_do_not_print(fmt):
    from limbmodel.io._rows import format_rows

    with pytest.raises(ValueError, match="unsupported column format"):
        format_rows([np.zeros(2)], [fmt])


def test_chunked_writer_refuses_values_needing_quotes(tmp_path):
    import limbmodel.io.writers as writers

    with pytest.raises(ValueError, match="quoting"):
        writers._write_columns(tmp_path / "q.csv", [("status", np.array(["ok", "a,b"]), "%s")])
    assert list(tmp_path.iterdir()) == []
