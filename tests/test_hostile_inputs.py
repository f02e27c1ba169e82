"""Hostile inputs (issue 20): stray quotes in a trial, absurd numbers in a subject file, a Markdown-hostile trial
name, θ11 shifted by whole turns, a motion solved on another limb. Each is refused with a clear error or a
per-frame status, or read correctly: never a silent wrong result, never a traceback."""

from __future__ import annotations

import dataclasses
import html.parser
from pathlib import Path

import numpy as np
import pytest

import limbmodel
from limbmodel import cli
from limbmodel.errors import TrialFormatError
from limbmodel.io.trial import read_trial
from limbmodel.model.subject import subject_parameters

DEMO_LINES = limbmodel.demo_trial_path().read_text(encoding="utf-8").splitlines()


def _trial_file(tmp_path: Path, lines: list[str], name: str = "t.csv") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8", newline="")
    return path


def _with_note(rows: int = 10) -> list[str]:
    """The demo trial's header and first ``rows`` rows, with an extra (ignored) column ``note``, empty."""
    return [DEMO_LINES[0] + ",note"] + [line + "," for line in DEMO_LINES[1 : rows + 1]]


# --- stray quotes in a trial ----------------------------------------------------------------------


def test_unclosed_quote_is_refused_naming_its_line_and_column(tmp_path, capsys):
    """Issue 20 #1: `,"oops` at the end of data row 3 (file line 4) of a 10-row trial; it used to read 3 frames."""
    lines = _with_note()
    lines[3] += '"oops'
    path = _trial_file(tmp_path, lines)
    with pytest.raises(TrialFormatError, match="unclosed quote") as info:
        read_trial(path)
    assert (info.value.row, info.value.column) == (4, "note")
    out = tmp_path / "out"
    assert cli.main(["analyze", str(path), "--out", str(out)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "row 4, column 'note': unclosed quote" in err
    assert not out.exists()


@pytest.mark.parametrize("row", [1, 5, 10])
def test_unclosed_quote_on_any_row_is_refused(tmp_path, row):
    """The first, a middle and the last data row (where the file ends inside the quote)."""
    lines = _with_note()
    lines[row] += '"oops'
    with pytest.raises(TrialFormatError, match="unclosed quote") as info:
        read_trial(_trial_file(tmp_path, lines))
    assert info.value.row == row + 1


def test_unclosed_quote_in_a_numeric_field_names_that_column(tmp_path):
    lines = _with_note()
    fields = lines[2].split(",")
    fields[4] = '"' + fields[4]
    lines[2] = ",".join(fields)
    with pytest.raises(TrialFormatError) as info:
        read_trial(_trial_file(tmp_path, lines))
    assert (info.value.row, info.value.column) == (3, "theta11_deg")


def test_quote_closed_rows_later_does_not_swallow_the_rows_between(tmp_path):
    """`,"oops` on one row and `oops"` three rows later: one well-formed CSV field that would eat 3 rows."""
    lines = _with_note()
    lines[3] += '"oops'
    lines[6] = lines[6].rsplit(",", 1)[0] + ',oops"'
    with pytest.raises(TrialFormatError, match="unclosed quote") as info:
        read_trial(_trial_file(tmp_path, lines))
    assert info.value.row == 4


def test_quoted_fields_on_one_line_are_read(tmp_path):
    """Quoted values, quotes inside a quoted note ("") and commas inside it: every row, every value."""
    lines = [DEMO_LINES[0] + ",note"]
    for line in DEMO_LINES[1:11]:
        fields = line.split(",")
        fields[1] = f'"{fields[1]}"'
        lines.append(",".join(fields) + ',"said ""ouch"", then, rested"')
    trial = read_trial(_trial_file(tmp_path, lines))
    expected = read_trial(_trial_file(tmp_path, DEMO_LINES[:11], "plain.csv"))
    assert len(trial) == 10
    np.testing.assert_array_equal(trial.inputs, expected.inputs)


def test_quote_inside_an_unquoted_value_is_not_a_number(tmp_path):
    lines = _with_note()
    fields = lines[2].split(",")
    fields[6] = fields[6][:2] + '"' + fields[6][2:]
    lines[2] = ",".join(fields)
    with pytest.raises(TrialFormatError, match="not a number") as info:
        read_trial(_trial_file(tmp_path, lines))
    assert (info.value.row, info.value.column) == (3, "Fdy_N")


def test_quote_in_the_middle_of_an_ignored_column_is_read(tmp_path):
    """A quote that does not open a field is a character of it (RFC 4180 leaves it to the reader): all rows."""
    lines = _with_note()
    lines[3] += 'said "ouch'
    assert len(read_trial(_trial_file(tmp_path, lines))) == 10


def test_text_after_a_closing_quote_is_refused(tmp_path):
    """`"1.5"2`: a lenient reader makes it 1.52; here it is malformed CSV, naming the row."""
    lines = _with_note()
    fields = lines[4].split(",")
    fields[6] = f'"{fields[6]}"2'
    lines[4] = ",".join(fields)
    with pytest.raises(TrialFormatError, match="text after the closing quote") as info:
        read_trial(_trial_file(tmp_path, lines))
    assert info.value.row == 5


def test_line_break_inside_a_quoted_field_is_refused(tmp_path):
    """A quoted note with a line break: a trial row is one line, so it is refused, naming where it opens."""
    lines = _with_note()
    lines[3] += '"first line'
    lines.insert(4, 'second line"')
    with pytest.raises(TrialFormatError, match="unclosed quote") as info:
        read_trial(_trial_file(tmp_path, lines))
    assert (info.value.row, info.value.column) == (4, "note")


def test_crlf_line_ends_are_read(tmp_path):
    path = tmp_path / "crlf.csv"
    path.write_bytes(("\r\n".join(DEMO_LINES[:11]) + "\r\n").encode())
    assert len(read_trial(path)) == 10


def test_carriage_return_line_ends_are_named(tmp_path):
    path = tmp_path / "mac.csv"
    path.write_bytes(("\r".join(DEMO_LINES[:11]) + "\r").encode())
    with pytest.raises(TrialFormatError, match="carriage return alone .* LF or CRLF") as info:
        read_trial(path)
    assert info.value.row == 1 and "universal-newline" not in str(info.value)


def test_carriage_return_inside_a_line_is_named(tmp_path):
    lines = list(DEMO_LINES[:11])
    lines[3] = lines[3].replace(",", ",\r", 1)
    path = tmp_path / "cr.csv"
    path.write_bytes(("\n".join(lines) + "\n").encode())
    with pytest.raises(TrialFormatError, match="carriage return \\(CR\\) inside the line") as info:
        read_trial(path)
    assert info.value.row == 4


# --- report.md escapes the trial name --------------------------------------------------------------


class _Text(html.parser.HTMLParser):
    """The text of the first <h1> and of the first <li> of rendered HTML."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tags: list[str] = []
        self.text: dict[str, str] = {}

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)

    def handle_endtag(self, tag):
        self.tags.pop()

    def handle_data(self, data):
        if self.tags and self.tags[0] in ("h1", "ul"):
            key = self.tags[0]
            if key == "h1" or len(self.text.get("ul", "")) < 200:
                self.text[key] = self.text.get(key, "") + data


HOSTILE_NAMES = [
    "*bold* _it_ `code` [link](x) #h <b>x<i> &amp; |a|b| ~~s~~ $x$ \\.csv",
    "# heading.csv",
    "line\nbreak.csv",
]


@pytest.mark.parametrize("name", HOSTILE_NAMES)
def test_report_title_renders_the_trial_name_as_given(tmp_path, name):
    markdown = pytest.importorskip("markdown")
    from limbmodel.report.markdown import render_report

    path = _trial_file(tmp_path, DEMO_LINES[:9], name)
    report = render_report(limbmodel.analyze(read_trial(path)))
    title = report.splitlines()[0]
    assert title.startswith("# limbmodel report: ") and "\n" not in title
    assert report.splitlines()[1] == ""  # the name cannot start a new line or block
    parser = _Text()
    parser.feed(markdown.markdown(report))
    shown = name.replace("\n", "\\n")  # an unprintable character is shown as its escape
    assert parser.text["h1"] == f"limbmodel report: {shown}"
    assert parser.text["ul"].lstrip().startswith(f"trial {shown}: 8 frames")


# --- absurd numbers in a subject file --------------------------------------------------------------

HUGE = "9" * 400
SCALAR_KEYS = {  # key: its valid range as the message states it
    "mass_kg": "0 < mass_kg <= 1000 kg",
    "upper_arm_mass_fraction": "0 < upper_arm_mass_fraction < 1",
    "forearm_mass_fraction": "0 < forearm_mass_fraction < 1",
    "radius_mass_share": "0 < radius_mass_share < 1",
    "upper_arm_scale": "0 < upper_arm_scale <= 10",
    "forearm_scale": "0 < forearm_scale <= 10",
    "gravity_m_s2": "0 <= gravity_m_s2 <= 1000 m/s²",
}
SCALAR_VALUES = {
    "huge_int": HUGE,
    "huge_negative_int": "-" + HUGE,
    "huge_hex_int": "0x" + "f" * 4000,  # 4817 digits: beyond Python's int-to-text limit
    "inf": "inf",
    "minus_inf": "-inf",
    "nan": "nan",
    "bool": "true",
    "string": '"62"',
    "array": "[62.0]",
    "table": "{ value = 62 }",
    "date": "1979-05-27",
    "above_range": "1e300",
    "below_range": "-1e300",
}


def _subject(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _assert_bad_subject(capsys, subject: Path, key: str, *words: str) -> None:
    """``limbmodel model --subject``: exit 2, one line naming the file, the key and ``words``."""
    assert cli.main(["model", "--subject", str(subject)]) == cli.EXIT_BAD_INPUT
    captured = capsys.readouterr()
    err = captured.err
    assert captured.out == "" and err.count("\n") == 1 and len(err) < 400, err
    assert err.startswith(f"limbmodel: error: {subject}, key '{key}': "), err
    for word in words:
        assert word in err, err


@pytest.mark.parametrize("value", sorted(SCALAR_VALUES))
@pytest.mark.parametrize("key", sorted(SCALAR_KEYS))
def test_every_subject_number_refuses_absurd_values(tmp_path, capsys, key, value):
    """Issue 20 #15 and its sweep: exit 2, one line with the key and its valid range; never exit 4."""
    _assert_bad_subject(capsys, _subject(tmp_path, f"{key} = {SCALAR_VALUES[value]}\n"), key, SCALAR_KEYS[key])


POINT_VALUES = {
    "huge_int": f"[1.0, {HUGE}, 3.0]",
    "huge_hex_int": f"[1.0, 0x{'f' * 4000}, 3.0]",
    "inf": "[1.0, inf, 3.0]",
    "nan": "[nan, 2.0, 3.0]",
    "bool": "[1.0, true, 3.0]",
    "string": '["1", 2.0, 3.0]',
    "nested": "[[1.0], 2.0, 3.0]",
    "too_short": "[1.0, 2.0]",
    "too_long": "[1.0, 2.0, 3.0, 4.0]",
    "empty": "[]",
    "scalar": "280.0",
    "beyond_10_m": "[1.0, 2.0e4, 3.0]",
}


@pytest.mark.parametrize("value", sorted(POINT_VALUES))
@pytest.mark.parametrize("point", ["r3_AB", "r15_4m"])
def test_every_subject_point_refuses_absurd_values(tmp_path, capsys, point, value):
    subject = _subject(tmp_path, f"[points_mm]\n{point} = {POINT_VALUES[value]}\n")
    _assert_bad_subject(capsys, subject, f"points_mm.{point}", "3 finite numbers in mm", "±10000 mm")


def test_integer_beyond_pythons_digit_limit_is_bad_input(tmp_path, capsys):
    """tomllib itself fails (ValueError) on a 5000-digit decimal integer: still exit 2, one line."""
    subject = _subject(tmp_path, f"mass_kg = {'9' * 5000}\n")
    assert cli.main(["model", "--subject", str(subject)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "more than 4300 digits" in err


def test_deeply_nested_subject_is_bad_input(tmp_path, capsys):
    subject = _subject(tmp_path, "mass_kg = " + "[" * 5000 + "]" * 5000 + "\n")
    assert cli.main(["model", "--subject", str(subject)]) == cli.EXIT_BAD_INPUT
    assert "nested too deeply" in capsys.readouterr().err


def test_numbers_at_the_ends_of_the_ranges_are_accepted(tmp_path):
    p = limbmodel.read_subject(_subject(tmp_path, "mass_kg = 1000\nupper_arm_scale = 10\ngravity_m_s2 = 0\n"))
    assert (p.operator_mass_kg, p.gravity_m_s2) == (1000.0, 0.0)
    np.testing.assert_allclose(p.r3_AB, 10 * limbmodel.PAPER.r3_AB, rtol=1e-15)
    p = limbmodel.read_subject(_subject(tmp_path, "mass_kg = 70\n[points_mm]\nr3_2m = [-10000, 0, 10000]\n"))
    np.testing.assert_array_equal(p.r3_2m, [-10.0, 0.0, 10.0])


# --- θ11 given whole turns away ------------------------------------------------------------------


@pytest.fixture(scope="module")
def slice_inputs():
    """The demo trial's first 120 frames: (t_s, inputs) and their motion."""
    trial = read_trial(limbmodel.demo_trial_path())
    t_s, inputs = trial.t_s[:120], trial.inputs[:120]
    return t_s, inputs, limbmodel.solve_displacement(limbmodel.load(), inputs, t_s)


@pytest.mark.parametrize("turns", [1, 2, -1, 3])
def test_theta11_shifted_by_whole_turns_solves_the_same_posture(slice_inputs, turns):
    """θ11 is periodic: θ11 + 360° k is the same posture; every frame solves, θ11 as given, the rest unchanged."""
    t_s, inputs, base = slice_inputs
    shifted = inputs.copy()
    shifted[:, 2] += 2 * np.pi * turns
    limb = limbmodel.load()
    motion = limbmodel.solve_displacement(limb, shifted, t_s)
    assert base.ok.all() and motion.ok.all()
    np.testing.assert_array_equal(motion["theta11"], shifted[:, 2])
    others = [i for i in range(limb.nq) if i != limb.index("theta11")]
    np.testing.assert_allclose(motion.q[:, others], base.q[:, others], rtol=0, atol=1e-12)
    assert motion.closure_residual.max() < 1e-10


@pytest.mark.parametrize(("opening_deg", "turns"), [(-93.5, 0), (80.0, 0), (266.5, 1), (700.0, 2), (-400.0, -1)])
def test_home_posture_takes_the_turns_nearest_the_opening_theta11(opening_deg, turns):
    from limbmodel.physics.kinematics import natural_home

    limb = limbmodel.load()
    q0, v0 = natural_home(limb)
    q, v = natural_home(limb, near_theta11_rad=np.deg2rad(opening_deg))
    assert v[2] == pytest.approx(v0[2] + 2 * np.pi * turns, abs=1e-15)
    assert q[limb.index("theta11")] == v[2]
    np.testing.assert_array_equal(np.delete(q, limb.index("theta11")), np.delete(q0, limb.index("theta11")))
    for frame in ("radius", "wrist_plane_link", "loop1_robot"):  # the same posture: every body where it was
        np.testing.assert_allclose(limb.frame_placement(q, frame).homogeneous,
                                   limb.frame_placement(q0, frame).homogeneous, rtol=0, atol=1e-13)  # fmt: skip


def test_home_turns_follow_the_first_frames_median_not_one_sample(slice_inputs):
    """One first sample off by 360° does not shift the home posture: the other frames' θ11 decide."""
    from limbmodel.physics.kinematics import _opening_theta11

    _, inputs, _ = slice_inputs
    theta11 = inputs[:, 2].copy()
    theta11[0] += 2 * np.pi
    assert abs(_opening_theta11(theta11) - np.median(inputs[1:5, 2])) < np.deg2rad(5)
    theta11[:3] = np.nan
    assert _opening_theta11(theta11) == pytest.approx(np.median(inputs[3:8, 2]))
    assert _opening_theta11(np.full(4, np.nan)) is None


def test_cli_trial_at_theta11_plus_720_deg_exits_0(tmp_path, capsys):
    lines = DEMO_LINES[:31]
    column = lines[0].split(",").index("theta11_deg")
    shifted = [lines[0]]
    for line in lines[1:]:
        fields = line.split(",")
        fields[column] = repr(float(fields[column]) + 720.0)
        shifted.append(",".join(fields))
    out = tmp_path / "out"
    assert cli.main(["analyze", str(_trial_file(tmp_path, shifted)), "--out", str(out), "--quiet"]) == cli.EXIT_OK
    assert capsys.readouterr().err == ""
    rows = (out / "displacement.csv").read_text().splitlines()
    header = rows[0].split(",")
    given = [float(x.split(",")[column]) for x in shifted[1:]]
    written = [float(r.split(",")[header.index("theta11_deg")]) for r in rows[1:]]
    np.testing.assert_allclose(written, given, rtol=0, atol=1e-6)
    assert min(given) > 600


# --- a motion solved on another limb -------------------------------------------------------------


@pytest.fixture(scope="module")
def other_limb_case(slice_inputs):
    """The slice's motion solved on a subject with longer bones (its loops on the paper's limb open by cm)."""
    t_s, inputs, paper_motion = slice_inputs
    params = subject_parameters({"upper_arm_scale": 1.08, "forearm_scale": 0.95})
    other = limbmodel.solve_displacement(limbmodel.load(params=params), inputs, t_s)
    assert other.ok.all()
    trial = read_trial(limbmodel.demo_trial_path())
    return paper_motion, other, trial.Fd_N[: len(t_s)], trial.Td7_Nm[: len(t_s)]


@pytest.mark.parametrize("analysis", ["three_actuator", "multi_actuator"])
def test_motion_solved_on_another_limb_is_refused(other_limb_case, analysis):
    from limbmodel.physics.closure import closure_residual

    _, other, fd, td = other_limb_case
    limb = limbmodel.load()
    assert np.abs(closure_residual(limb, other.q[0])).max() > 0.01  # its loops are open by more than 1 cm
    with pytest.raises(limbmodel.InvalidParameterError, match="does not close this limb's loops") as info:
        getattr(limbmodel, analysis)(limb, other, fd, td)
    assert "another limb" in str(info.value) and "120 of its 120 solved frames" in str(info.value)
    assert isinstance(info.value, limbmodel.LimbModelError)


@pytest.mark.parametrize("analysis", ["three_actuator", "multi_actuator"])
def test_frames_that_do_not_close_get_a_failed_status(other_limb_case, analysis):
    """Three frames of another limb's motion in this limb's motion: those frames fail, the others are unchanged."""
    paper, other, fd, td = other_limb_case
    limb = limbmodel.load()
    q = paper.q.copy()
    q[[10, 50, 51]] = other.q[[10, 50, 51]]
    mixed = dataclasses.replace(paper, q=q)
    result = getattr(limbmodel, analysis)(limb, mixed, fd, td)
    reference = getattr(limbmodel, analysis)(limb, paper, fd, td)
    assert sorted(np.flatnonzero(result.status != "ok")) == [10, 50, 51]
    assert set(result.status[[10, 50, 51]]) == {"no_convergence"}
    assert np.isnan(result.wrenches.force_N["32"][[10, 50, 51]]).all()
    keep = result.status == "ok"
    np.testing.assert_array_equal(result.wrenches.force_N["32"][keep], reference.wrenches.force_N["32"][keep])


def test_motion_solved_to_a_looser_tolerance_is_accepted(slice_inputs):
    t_s, inputs, _ = slice_inputs
    limb = limbmodel.load()
    settings = limbmodel.SolverSettings(tolerance=1e-6)
    loose = limbmodel.solve_displacement(limb, inputs[:20], t_s[:20], settings=settings)
    trial = read_trial(limbmodel.demo_trial_path())
    result = limbmodel.three_actuator(limb, loose, trial.Fd_N[:20], trial.Td7_Nm[:20])
    assert (result.status == loose.status).all()


def test_closure_is_rechecked_only_for_a_motion_not_known_to_close(slice_inputs, other_limb_case):
    """solve_displacement's motions carry a digest of geometry and q: unchanged, they skip the check; a q
    changed in place, or another limb, is checked frame by frame."""
    from limbmodel.physics.statics import check_motion_closes

    t_s, inputs, _ = slice_inputs
    limb = limbmodel.load()
    motion = limbmodel.solve_displacement(limb, inputs[:10], t_s[:10])
    assert motion.closure_digest is not None
    assert check_motion_closes(limb, motion) is motion
    motion.q[3, limb.index("theta4")] += 1e-3  # edited in place: the digest no longer matches
    checked = check_motion_closes(limb, motion)
    assert list(np.flatnonzero(checked.status != "ok")) == [3] and checked.status[3] == "no_convergence"
    paper, other, _, _ = other_limb_case
    assert other.closure_digest != paper.closure_digest
    with pytest.raises(limbmodel.InvalidParameterError):
        check_motion_closes(limb, other)
