"""Figures and report.md: run the real pipeline on a slice of the demo trial across its first singularity."""

from __future__ import annotations

import dataclasses
import os
import re

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.patches import Rectangle

import limbmodel.io.atomic as atomic_module
from limbmodel.cli import DEMO_LOAD_SCALES, main
from limbmodel.errors import OutputError
from limbmodel.io.demo import demo_trial_path
from limbmodel.io.files import planned_files
from limbmodel.io.trial import Trial, read_trial
from limbmodel.masks import contiguous_runs
from limbmodel.names import DEFAULT_SINGULAR_COND
from limbmodel.physics.results import JointWrenches, ThreeActuatorResult
from limbmodel.pipeline import analyze
from limbmodel.report.markdown import REPORT_FILE, peak_magnitude, planned_report_files, write_figures_and_report
from limbmodel.report.plots import (
    FIGURE_FILES,
    SINGULAR_LABEL,
    analysis_figures,
    near_singular,
    plot_comparison,
    plot_displacement,
    plot_wrench,
    run_time_span,
    save_figure,
)

pytestmark = pytest.mark.slow  # figures: matplotlib renders every page

ROWS = slice(440, 561)  # t = 4.40..5.60 s: holds the first singular run (frames 491..497, t = 4.91..4.97 s)
# and the frames near it (cond > 0.1 x the threshold, t = 4.60..5.34 s), with frames away from it on both sides
SINGULAR_FRAMES = np.arange(491, 498) - ROWS.start
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
UNITS = ("(s)", "(mm)", "(deg)", "(N)", "(N·m)")


def _far_by_hand(three: ThreeActuatorResult) -> np.ndarray:
    """Frames away from the slice's singular run: outside the run grown while cond > 0.1 x the threshold."""
    cond, level = three.cond, 0.1 * three.singular_cond
    lo, hi = SINGULAR_FRAMES[0], SINGULAR_FRAMES[-1]
    while lo > 0 and cond[lo - 1] > level:
        lo -= 1
    while hi < len(cond) - 1 and cond[hi + 1] > level:
        hi += 1
    far = np.ones(len(cond), bool)
    far[lo : hi + 1] = False
    assert far[:lo].any() and far[hi + 1 :].any(), "the slice has frames away from the run on both sides"
    return far


def _slice_trial(rows: slice) -> Trial:
    t = read_trial(demo_trial_path())
    return Trial(None, t.t_s[rows], t.r1_m[rows], t.theta11_rad[rows], t.Fd_N[rows], t.Td7_Nm[rows])


@pytest.fixture(scope="module")
def result():
    """Both analyses of the slice at k = 1 and 2."""
    return analyze(_slice_trial(ROWS), load_scales=(1.0, 2.0))


@pytest.fixture(scope="module")
def written(result, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return out, write_figures_and_report(result, out, with_report=True)


def _spans(ax, color_rgb=None):
    """(x0, x1, facecolor, label) of the vertical spans on an axis."""
    out = []
    for p in ax.patches:
        if isinstance(p, Rectangle):
            out.append((p.get_x(), p.get_x() + p.get_width(), p.get_facecolor()[:3], p.get_label()))
    return out


def _legend_texts(fig):
    texts = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    for ax in fig.axes:
        if ax.get_legend() is not None:
            texts += [t.get_text() for t in ax.get_legend().get_texts()]
    return texts


# --- files --------------------------------------------------------------------------------------------------


def _check_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path.name
    assert len(data) > 10_000, f"{path.name} is only {len(data)} bytes"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] >= 600 and img.shape[1] >= 800, (path.name, img.shape)
    assert img[..., :3].std() > 0.05, f"{path.name} looks blank"


def test_report_files_are_exactly_the_planned_ones(result, written):
    out, paths = written
    planned = planned_report_files(sorted(result.three), with_report=True)
    assert planned == [*FIGURE_FILES, REPORT_FILE]
    assert [p.name for p in paths] == planned and all(p.parent == out for p in paths)
    assert sorted(os.listdir(out)) == sorted(planned)  # nothing else: no temporary files left behind
    for p in paths[:-1]:
        _check_png(p)


def test_figures_only_for_a_single_load_scale(tmp_path):
    """``analyze --plots`` at one k other than 1: no report, and the load-scale figures show that one k."""
    single = analyze(_slice_trial(slice(480, 500)), load_scales=(1.5,))
    paths = write_figures_and_report(single, tmp_path, with_report=False)
    planned = planned_report_files([1.5], with_report=False)
    assert REPORT_FILE not in planned
    assert [p.name for p in paths] == planned and sorted(os.listdir(tmp_path)) == sorted(planned)
    for p in paths:
        _check_png(p)
    fig = analysis_figures(single)["fig17_three_F32.png"]()
    assert [t for t in _legend_texts(fig) if t.startswith("k = ")] == ["k = 1.5"]
    assert "k = 1.5" in fig._suptitle.get_text()


# --- report.md ----------------------------------------------------------------------------------------------


def _table_rows(text: str, heading: str) -> dict[tuple[str, str], list[str]]:
    """{(joint, k): cells} of the markdown table under ``heading``."""
    block = text.split(heading, 1)[1].split("\n###", 1)[0].split("\n## ", 1)[0]
    rows = {}
    for line in block.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and re.match(r"[FT]\d\d ", cells[0]):
            rows[(cells[0].split()[0], cells[1])] = cells[2:]
    return rows


def test_report_names_the_singular_frames(result, written):
    out, _ = written
    text = (out / REPORT_FILE).read_text(encoding="utf-8")
    t, th = result.motion.t_s, np.rad2deg(result.trial.theta11_rad)
    first, last = SINGULAR_FRAMES[0], SINGULAR_FRAMES[-1]
    assert f"{t[first]:.2f}–{t[last]:.2f}" == "4.91–4.97"
    assert f"| {len(SINGULAR_FRAMES)} | 4.91–4.97 | {th[first]:.2f} to {th[last]:.2f} |" in text
    assert f"**{len(SINGULAR_FRAMES)}** of {len(t)}" in text
    assert "θ1, θ2, θ3" in text and f"**{DEFAULT_SINGULAR_COND:g}**" in text  # actuator set and the cond threshold
    assert f"{len(t)} frames" in text
    assert f"max closure residual: {np.nanmax(result.motion.closure_residual):.2e}" in text
    for k, m in result.multi.items():
        assert (
            f"k = {k:g}: {len(t)}/{len(t)} frames ok; QP max primal residual {np.nanmax(m.primal_residual):.2e}" in text
        )
    assert "T32 ≡ 0 (yes)" in text
    assert "Chiou" in text and "J. CSME" in text


def test_report_names_the_subject_and_the_qp_options(result, written):
    from limbmodel.model.params import PAPER

    out, _ = written
    text = (out / REPORT_FILE).read_text(encoding="utf-8")
    humerus_mm = PAPER.segment_lengths_m["humerus"] * 1e3
    assert f"- subject: the paper's subject; body mass 75 kg, segment masses humerus {PAPER.m2_kg:.4g} kg" in text
    assert f"bone lengths humerus {humerus_mm:.1f} mm" in text
    assert "- QP options: s1 = 0.01 m, weights w1…w5 = 1,1,1,1,1 (the paper's); bounds (SI): none" in text
    near = _far_by_hand(result.three[1.0])
    count = (~near).sum()
    assert f"- near-singular frames (joined to a singular run by cond > 0.1 × 4600 = 460): **{count}**" in text


def test_report_of_a_subject_file_other_actuators_and_qp_options(tmp_path):
    import hashlib

    lines = demo_trial_path().read_text().splitlines()
    trial = tmp_path / "trial.csv"
    trial.write_text("\n".join([lines[0], *lines[1 + 480 : 1 + 500]]) + "\n")
    subject = tmp_path / "subject.toml"
    subject.write_text("mass_kg = 62.0\n")
    out = tmp_path / "out"
    code = main(["analyze", str(trial), "--out", str(out), "--report", "--quiet", "--subject", str(subject),
                 "--actuators", "theta4,theta7,r1x", "--s1", "0.02", "--weights", "1,2,1,1,1",
                 "--bound", "T32x_Nm=-2:2"])  # fmt: skip
    assert code in (0, 1)
    text = (out / REPORT_FILE).read_text(encoding="utf-8")
    sha = hashlib.sha256(subject.read_bytes()).hexdigest()
    assert f"- subject: file `subject.toml` (SHA-256 {sha[:12]}…); body mass 62 kg" in text
    assert "- QP options: s1 = 0.02 m, weights w1…w5 = 1,2,1,1,1; bounds (SI): T32x_Nm ∈ [-2, 2]" in text
    assert "T32 ≡ 0" not in text and "- max |T32| = " in text  # the paper's check is of its own actuators only


@pytest.mark.parametrize("kind", ["T", "F"])
def test_report_peak_tables_match_the_results(result, written, kind):
    out, _ = written
    text = (out / REPORT_FILE).read_text(encoding="utf-8")
    rows = _table_rows(text, f"### Peak |joint {'torque' if kind == 'T' else 'force'}|")
    assert len(rows) == 5 * len(result.three)
    for k, three in result.three.items():
        multi = result.multi[k]
        for joint in ("12", "32", "42", "43", "13"):
            cells = rows[(f"{kind}{joint}", f"{k:g}")]
            w3 = (three.wrenches.torque_Nm if kind == "T" else three.wrenches.force_N)[joint]
            mag = np.linalg.norm(w3, axis=1)  # recomputed here, ignoring the NaN (singular) frames
            i = int(np.nanargmax(mag))
            assert np.isnan(mag[SINGULAR_FRAMES]).all()
            assert cells[0] == f"{mag[i]:.4g}"
            if mag[i] > 1e-9:
                assert cells[1].split()[0] == f"{three.t_s[i]:.2f}"
            else:  # three-actuator T32 with the shoulder actuated: identically zero
                assert (kind, joint) == ("T", "32") and "≡ 0" in cells[1]
            # away from singular runs: outside the run grown while cond > 0.1 x the threshold, recomputed by hand
            t = three.t_s
            far = _far_by_hand(three)
            j = int(np.flatnonzero(far)[np.argmax(mag[far])])
            assert cells[2] == f"{mag[j]:.4g}" and mag[j] <= mag[i]
            if mag[i] > 1e-9:
                assert cells[3] == f"{t[j]:.2f}" and three.cond[j] <= 0.1 * three.singular_cond
            if joint == "13":
                assert cells[4:] == ["—", "—"]
            else:
                wm = (multi.wrenches.torque_Nm if kind == "T" else multi.wrenches.force_N)[joint]
                p = peak_magnitude(wm, multi.t_s)
                assert p.value == pytest.approx(np.linalg.norm(wm, axis=1).max())
                assert cells[4:] == [f"{p.value:.4g}", f"{p.t_s:.2f}"]
    # next to the singularity the three-actuator shoulder torque dwarfs the multi-actuator one; away from it, not
    t12 = rows[("T12", "1")] if kind == "T" else rows[("F12", "1")]
    assert float(t12[0]) > 5 * float(t12[4]) and t12[1].endswith("*")
    assert float(t12[2]) < float(t12[0]) / 3


# --- the figures themselves ---------------------------------------------------------------------------------


def test_singular_frames_are_shaded_and_not_drawn(result):
    three = result.three[1.0]
    t = three.t_s
    fig = plot_wrench(result.three, "42", "F", "Fig. 15")
    axes = fig.axes
    assert len(axes) == 3
    lo_expected, hi_expected = run_time_span(t, SINGULAR_FRAMES[0], SINGULAR_FRAMES[-1] + 1)
    for a, ax in enumerate(axes):
        spans = _spans(ax)
        assert len(spans) == 1, spans
        x0, x1, color, _ = spans[0]
        assert (x0, x1) == pytest.approx((lo_expected, hi_expected))
        assert x0 < t[SINGULAR_FRAMES[0]] and x1 > t[SINGULAR_FRAMES[-1]]  # covers every singular frame
        assert x0 > t[SINGULAR_FRAMES[0] - 1] and x1 < t[SINGULAR_FRAMES[-1] + 1]  # and no valid one
        assert color[0] > 0.7 and color[1] < 0.4  # red
        assert len(ax.lines) == len(result.three)
        for line in ax.lines:
            y = np.asarray(line.get_ydata(), float)
            assert np.isnan(y[SINGULAR_FRAMES]).all()  # a gap, not a spike
            others = np.setdiff1d(np.arange(len(t)), SINGULAR_FRAMES)
            assert np.isfinite(y[others]).all()
        assert "(N)" in ax.get_ylabel() and f"F42{'xyz'[a]}" in ax.get_ylabel()
    assert axes[-1].get_xlabel() == "time t (s)"
    assert any(s.startswith(SINGULAR_LABEL) for s in _legend_texts(fig))
    title = fig._suptitle.get_text()
    assert "three-actuator" in title and "ulna on humerus" in title and "J_C" in title and "k = 1, 2" in title


def test_other_failed_frames_are_shaded_in_another_colour(result):
    three = result.three[1.0]
    status = three.status.astype(object)
    status[2:5] = "no_convergence"
    status = status.astype(str)
    wrenches = JointWrenches({j: v.copy() for j, v in three.wrenches.force_N.items()},
                             {j: v.copy() for j, v in three.wrenches.torque_Nm.items()})  # fmt: skip
    wrenches.blank(status == "no_convergence")
    broken = dataclasses.replace(three, status=status, wrenches=wrenches)
    assert isinstance(broken, ThreeActuatorResult)
    fig = plot_wrench(broken, "32", "T")
    spans = _spans(fig.axes[0])
    assert len(spans) == 2
    grey = [s for s in spans if abs(s[2][0] - s[2][1]) < 1e-6]
    assert len(grey) == 1 and grey[0][0] < three.t_s[2] and grey[0][1] > three.t_s[4] and grey[0][1] < three.t_s[5]
    assert "no valid result (no_convergence)" in _legend_texts(fig)


def test_identically_zero_T32_is_said_so(result):
    fig = plot_wrench(result.three, "32", "T", "Fig. 18")
    notes = [t.get_text() for t in fig.axes[0].texts]
    assert any("T32 ≡ 0" in n for n in notes), notes
    assert fig.axes[0].get_ylim() == (-1.0, 1.0)  # not a magnified plot of rounding noise


def test_every_axis_carries_units(result):
    for name, build in analysis_figures(result).items():
        fig = build()
        visible = [ax for ax in fig.axes if ax.get_visible()]
        assert visible, name
        for ax in visible:
            assert any(u in ax.get_ylabel() for u in UNITS), (name, ax.get_ylabel())
            if ax.get_xlabel():
                assert any(u in ax.get_xlabel() for u in UNITS), (name, ax.get_xlabel())
        assert any(ax.get_xlabel() for ax in visible), name


def test_displacement_legends_name_the_joints(result):
    fig = plot_displacement(result.motion)
    texts = _legend_texts(fig)
    for expected in ("θ1 (shoulder Z0)", "θ4 (humeroradial X4)", "θ7 (humeroulnar X13)", "θ9 (radioulnar Z16)",
                     "θ11 (wrist Z8)"):  # fmt: skip
        assert expected in texts
    assert any(t.startswith("hD ") for t in texts)
    assert sum(ax.get_visible() for ax in fig.axes) == 13


def test_comparison_marks_peaks_left_off_the_scale(result):
    fig = plot_comparison(result.three[1.0], result.multi[1.0])
    ax = fig.axes[0]  # |F12|: the three-actuator shoulder force grows without bound near the singularity
    three_mag = np.linalg.norm(result.three[1.0].wrenches.force_N["12"], axis=1)
    _check_clipped_away_from_the_run(ax, three_mag, _far_by_hand(result.three[1.0]))
    multi_mag = np.linalg.norm(result.multi[1.0].wrenches.force_N["12"], axis=1)
    assert ax.get_ylim()[1] >= multi_mag.max()  # the whole multi-actuator curve stays on the scale


def _check_clipped_away_from_the_run(ax, magnitude: np.ndarray, far: np.ndarray) -> None:
    """The axis runs from 0 to just above every frame away from the singular run; beyond it, marked and written."""
    bottom, top = ax.get_ylim()
    assert bottom == 0.0
    assert np.nanmax(magnitude[far]) <= top <= 1.2 * np.nanmax(magnitude[far])
    assert top < np.nanmax(magnitude)
    assert any("off scale" in t.get_text() and f"{np.nanmax(magnitude):.3g}" in t.get_text() for t in ax.texts)


def test_near_singular_frames_of_the_demo_trial():
    """The numbers docs/guide/singularities.md quotes: 147 frames near the two runs, the same at every k."""
    full = analyze(read_trial(demo_trial_path()), load_scales=(1.0, 2.0))
    near = near_singular(full.three[1.0])
    assert np.array_equal(near, near_singular(full.three[2.0]))
    t = full.three[1.0].t_s
    assert int(near.sum()) == 147
    assert [(round(t[a], 2), round(t[b - 1], 2)) for a, b in contiguous_runs(near)] == [(4.6, 5.34), (8.0, 8.71)]
    cond = full.three[1.0].cond
    edges = [i for a, b in contiguous_runs(near) for i in (a - 1, b) if 0 <= i < len(t)]
    assert (cond[edges] <= 0.1 * DEFAULT_SINGULAR_COND).all()  # each window ends where cond falls to a tenth
    f12 = np.linalg.norm(full.three[1.0].wrenches.force_N["12"], axis=1)
    assert np.nanmax(np.where(near, np.nan, f12)) == pytest.approx(81.2, abs=0.05)


def test_static_vs_dynamic_is_clipped_by_the_same_rule():
    dynamic = analyze(_slice_trial(ROWS), dynamics=True, compare_static=True)
    fig = analysis_figures(dynamic)["compare_static_vs_dynamic.png"]()
    three = dynamic.three[1.0]
    far = _far_by_hand(three)
    assert np.array_equal(far, _far_by_hand(dynamic.static_three[1.0]))  # cond depends on the posture alone
    ax = fig.axes[0]  # |F12|
    magnitude = np.fmax(*(np.linalg.norm(r.wrenches.force_N["12"], axis=1) for r in (three, dynamic.static_three[1.0])))
    _check_clipped_away_from_the_run(ax, magnitude, far)


@pytest.mark.parametrize(("joint", "kind"), [("12", "T"), ("12", "F"), ("32", "F")])
def test_wrench_axes_are_set_away_from_singular_runs(result, joint, kind):
    fig = plot_wrench(result.three, joint, kind)
    far = _far_by_hand(result.three[1.0])
    clipped = 0
    for a, ax in enumerate(fig.axes):
        values = np.stack([(r.wrenches.torque_Nm if kind == "T" else r.wrenches.force_N)[joint][:, a]
                           for r in result.three.values()])  # fmt: skip
        lo, hi = np.nanmin(values[:, far]), np.nanmax(values[:, far])
        bottom, top = ax.get_ylim()
        assert bottom <= lo and top >= hi  # every frame away from the run is on the scale
        beyond = np.isfinite(values) & ((values > top) | (values < bottom))
        markers = [line for line in ax.lines if line.get_marker() in ("^", "v")]
        if beyond.any():  # the frames just below the threshold: clipped and marked, the extreme written out
            clipped += 1
            assert top - bottom < (np.nanmax(values) - np.nanmin(values)) and markers
            extreme = values[beyond][np.argmax(np.abs(values[beyond]))]
            assert any("off scale" in x.get_text() and f"{extreme:.3g}" in x.get_text() for x in ax.texts)
            assert not far[np.flatnonzero(beyond.any(axis=0))].any()
        else:
            assert not markers
    assert clipped >= 1


def test_multi_actuator_wrench_axes_are_not_clipped(result):
    fig = plot_wrench(result.multi, "12", "F")
    for a, ax in enumerate(fig.axes):
        values = np.stack([r.wrenches.force_N["12"][:, a] for r in result.multi.values()])
        bottom, top = ax.get_ylim()
        assert bottom <= values.min() and top >= values.max()
        assert not [line for line in ax.lines if line.get_marker() in ("^", "v")]


def test_contiguous_runs():
    assert contiguous_runs(np.array([], bool)) == []
    assert contiguous_runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 3), (4, 5)]
    assert contiguous_runs(np.ones(3, bool)) == [(0, 3)]


def test_save_figure_is_atomic(result, tmp_path, monkeypatch):
    fig = plot_wrench(result.multi, "12", "F")
    target = tmp_path / "fig.png"
    save_figure(fig, target)
    assert target.read_bytes()[:8] == PNG_MAGIC and os.listdir(tmp_path) == ["fig.png"]
    target.write_bytes(b"old")
    monkeypatch.setattr(atomic_module.os, "replace", lambda src, dst: (_ for _ in ()).throw(PermissionError(13, "no")))
    with pytest.raises(OutputError, match="fig.png"):
        save_figure(fig, target)
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["fig.png"]


# --- end to end ---------------------------------------------------------------------------------------------


def test_cli_demo_writes_results_figures_and_report(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quiet"]) == 0
    expected = [*planned_files(DEMO_LOAD_SCALES), *planned_report_files(DEMO_LOAD_SCALES, with_report=True), "run.json"]
    assert sorted(os.listdir(out)) == sorted(expected)
    for name in FIGURE_FILES:
        _check_png(out / name)
    text = (out / REPORT_FILE).read_text(encoding="utf-8")
    assert "4.91–4.97" in text and "8.35–8.41" in text and "**14** of 889" in text
    assert all(f"]({name})" in text for name in FIGURE_FILES)
    rows = _table_rows(text, "### Peak |joint torque|")
    assert {k for _, k in rows} == {"1", "1.5", "2"}


def test_cli_refuses_to_overwrite_a_figure(tmp_path, capsys):
    (tmp_path / "fig13_wrist_path.png").write_bytes(b"mine")
    assert main(["demo", "--out", str(tmp_path), "--quiet"]) == 2
    assert "fig13_wrist_path.png" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["fig13_wrist_path.png"]
