"""Figures and report.md of a trial analysis, written atomically into an output directory.

The CLI calls :func:`planned_report_files` before any computation (for its overwrite check) and
:func:`write_figures_and_report` after the analysis. Every number in the report ignores frames
without a valid result (NaN): singular three-actuator frames and failed frames.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbmodel.io.atomic import atomic_write_text
from limbmodel.masks import contiguous_runs
from limbmodel.model.params import PAPER
from limbmodel.names import DEFAULT_ACTUATORS, THREE_ACTUATOR_JOINTS
from limbmodel.physics.results import MOMENT_POINTS, ThreeActuatorResult
from limbmodel.physics.sharing import SharingWeights
from limbmodel.pipeline import TrialAnalysis
from limbmodel.report.plots import (
    DYNAMICS_FIGURE_FILES,
    FIGURE_FILES,
    JOINT_WORDS,
    MUSCLE_FIGURE_FILES,
    NEAR_SINGULAR_FRACTION,
    ZERO_TOLERANCE,
    analysis_figures,
    coordinate_symbol,
    frame_masks,
    has_dynamics_comparison,
    near_singular,
    reference_scale,
    save_figure,
)

REPORT_FILE = "report.md"
JB_COORDINATES = frozenset({"theta4", "theta5", "theta6"})
"""The coordinates of the humeroradial joint J_B: T32 ≡ 0 when none is actuated or damped."""
CITATION = (
    "S.-T. Chiou, H.-C. Liou, M.-S. Ju and C.-C. K. Lin, “Displacement and Force Analyses of an Upper Limb "
    "Driving a Rehabilitation Robot Using F_R-SUCr-U Model”, *Journal of the Chinese Society of Mechanical "
    "Engineers* (J. CSME) 39(3), 2018."
)


def planned_report_files(
    load_scales: Sequence[float], with_report: bool, dynamics: bool = False, muscles: bool = False
) -> list[str]:
    """Names (relative to the output directory) that `write_figures_and_report` writes.

    The figure set does not depend on the load scales: the load-scale figures show however many were analysed.

    Parameters
    ----------
    load_scales
        The load scales analysed.
    with_report
        Whether report.md is written too.
    dynamics
        Add the static vs dynamic comparison (the analysis must then keep its static results:
        ``analyze(..., dynamics=True, compare_static=True)``).

    Returns
    -------
    list of str
        The file names, in the order they are written.
    """
    dynamic = DYNAMICS_FIGURE_FILES if dynamics else ()
    muscle = MUSCLE_FIGURE_FILES if muscles else ()  # with the muscle-driven analysis (analyze --muscles)
    return [*FIGURE_FILES, *dynamic, *muscle, *([REPORT_FILE] if with_report else [])]


def write_figures_and_report(
    result: TrialAnalysis,
    out: str | os.PathLike[str],
    with_report: bool,
    before_each: Callable[[str], None] | None = None,
    subject_path: str | os.PathLike[str] | None = None,
) -> list[Path]:
    """Write every figure as a PNG (and report.md if ``with_report``) into ``out``.

    Each file is written atomically (temporary file in ``out``, then os.replace); the CLI passes a staging
    directory that it swaps in whole ([`ResultSet`][limbmodel.io.files.ResultSet]).

    Parameters
    ----------
    result
        The analysis of one trial.
    out
        The directory to write into.
    with_report
        Also write report.md.
    before_each
        Called with each file's name before it is written (the CLI checks for signals there).
    subject_path
        The subject file the analysis used, named in the report (None: the paper's subject, or parameters given
        in Python).

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    out = Path(out)
    paths = []
    for name, build in analysis_figures(result).items():
        if before_each is not None:
            before_each(name)
        fig = build()
        save_figure(fig, out / name)
        fig.clear()
        paths.append(out / name)
    if with_report:
        if before_each is not None:
            before_each(REPORT_FILE)
        atomic_write_text(out / REPORT_FILE, render_report(result, subject_path))
        paths.append(out / REPORT_FILE)
    return paths


# --- the numbers --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Peak:
    """Largest magnitude of a vector quantity over a trial and when it occurs (NaN if no valid frame)."""

    value: float
    t_s: float
    index: int


def peak_magnitude(values: np.ndarray, t_s: np.ndarray) -> Peak:
    """Peak of |v| (Euclidean norm per frame) over the frames where v is finite.

    Parameters
    ----------
    values
        (N, 3) a vector per frame (e.g. a joint force, N).
    t_s
        (N,) time, s.

    Returns
    -------
    Peak
        The largest magnitude, its time and frame index (NaN, NaN, -1 if no frame is finite).
    """
    mag = np.linalg.norm(np.asarray(values, float), axis=1)
    if not np.isfinite(mag).any():
        return Peak(float("nan"), float("nan"), -1)
    i = int(np.nanargmax(mag))
    return Peak(float(mag[i]), float(t_s[i]), i)


@dataclass(frozen=True)
class SingularRun:
    """One contiguous run of singular three-actuator frames [start, stop)."""

    start: int
    stop: int
    t_first_s: float
    t_last_s: float
    theta11_first_deg: float
    theta11_last_deg: float
    max_cond: float

    @property
    def frames(self) -> int:
        return self.stop - self.start


def singular_runs(three: ThreeActuatorResult, theta11_rad: np.ndarray) -> list[SingularRun]:
    """The runs of singular frames of a three-actuator result, with their times and θ11 ranges.

    Parameters
    ----------
    three
        A three-actuator result.
    theta11_rad
        (N,) the trial's θ11, rad.

    Returns
    -------
    list of SingularRun
        One per contiguous run of singular frames, in time order.
    """
    singular, _ = frame_masks(three)
    th = np.rad2deg(np.asarray(theta11_rad, float))
    runs = []
    for a, b in contiguous_runs(singular):
        cond = three.cond[a:b]
        runs.append(
            SingularRun(
                a, b, float(three.t_s[a]), float(three.t_s[b - 1]), float(th[a]), float(th[b - 1]),
                float(np.nanmax(cond)) if np.isfinite(cond).any() else float("nan"),
            )
        )  # fmt: skip
    return runs


def _nanmax(a: np.ndarray) -> float:
    a = np.asarray(a, float)
    return float(np.nanmax(a)) if np.isfinite(a).any() else float("nan")


def _nanmin(a: np.ndarray) -> float:
    """The least non-NaN value, NaN (and no RuntimeWarning) when every frame is NaN."""
    a = np.asarray(a, float)
    return float(np.nanmin(a)) if np.isfinite(a).any() else float("nan")


def _k(k: float) -> str:
    return f"{k:g}"


# --- the report ---------------------------------------------------------------------------------------------


def figure_captions(result: TrialAnalysis) -> dict[str, str]:
    """One-line caption per figure file.

    Parameters
    ----------
    result
        The analysis of one trial.

    Returns
    -------
    dict of str to str
        Figure file name -> its caption.
    """
    scales = ", ".join(_k(k) for k in sorted(result.three))
    k3 = reference_scale(result.three)
    km = k3 if k3 in result.multi else reference_scale(result.multi)
    act = ", ".join(coordinate_symbol(a) for a in result.three[k3].actuators)
    return {
        "fig13_wrist_path.png": "Fig. 13 — path of the wrist centre J_E (r1x, r1y, mm); three-actuator singular "
        "frames marked.",
        "fig14_displacement.png": "Fig. 14 — displacement analysis: θ1…θ12 (deg) and hD (mm) vs time, one row per "
        "joint.",
        "fig15_three_F42.png": f"Fig. 15 — three-actuator ({act}) F42, ulna on humerus (humeroulnar J_C), N, "
        f"k = {_k(k3)}.",
        "fig16_three_T42.png": f"Fig. 16 — three-actuator ({act}) T42 about J_C, N·m, k = {_k(k3)}.",
        "fig17_three_F32.png": f"Fig. 17 — three-actuator ({act}) F32, radius on humerus (humeroradial J_B), N, "
        f"k = {scales}.",
        "fig18_three_T32.png": f"Fig. 18 — three-actuator ({act}) T32 about J_B, N·m, k = {scales}.",
        "fig19_multi_F32.png": f"Fig. 19 — multi-actuator F32, radius on humerus (humeroradial J_B), N, k = {_k(km)}.",
        "fig20_multi_T32.png": f"Fig. 20 — multi-actuator T32 about J_B, N·m, k = {_k(km)}.",
        "fig21_multi_F12.png": f"Fig. 21 — multi-actuator F12, ground on humerus (shoulder J_A), N, k = {scales}.",
        "fig22_multi_T12.png": f"Fig. 22 — multi-actuator T12 about J_A, N·m, k = {scales}.",
        "compare_three_vs_multi.png": "Comparison — three- vs multi-actuator |F| and |T| at J_A, J_B, J_C, "
        f"k = {_k(k3)}; off-scale three-actuator peaks marked ▲.",
        **(
            dict.fromkeys(
                DYNAMICS_FIGURE_FILES,
                "Dynamics — quasi-static vs dynamic (Newton–Euler along the "
                f"measured motion) |F| and |T| at J_A, J_B, J_C, both analyses, k = {_k(k3)}; max |Δ| per panel.",
            )
            if has_dynamics_comparison(result)
            else {}
        ),
        **(
            dict.fromkeys(
                MUSCLE_FIGURE_FILES,
                "Muscles — activations of the muscle-driven static optimization over time, "
                f"k = {_k(reference_scale(result.muscles))}; the largest peaks labelled.",
            )
            if getattr(result, "muscles", None)
            else {}
        ),
    }


def _joint_label(joint: str, kind: str) -> str:
    who, where = JOINT_WORDS[joint]
    return f"{kind}{joint} ({where}, {who})"


def _peak_table(result: TrialAnalysis, kind: str) -> list[str]:
    unit = "N" if kind == "F" else "N·m"
    lines = [
        f"| joint | k | three-actuator peak \\|{kind}\\| ({unit}) | t (s) | "
        f"three-actuator peak \\|{kind}\\| away from singular runs ({unit}) | t (s) | "
        f"multi-actuator peak \\|{kind}\\| ({unit}) | t (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for joint in THREE_ACTUATOR_JOINTS:
        for k in sorted(result.three):
            three = result.three[k]
            w3 = three.wrenches.force_N[joint] if kind == "F" else three.wrenches.torque_Nm[joint]
            p3 = peak_magnitude(w3, three.t_s)
            near = near_singular(three)
            pa = peak_magnitude(np.where(near[:, None], np.nan, w3), three.t_s)
            if p3.value < ZERO_TOLERANCE:  # identically zero: the time of a rounding-noise peak means nothing
                cells3 = [f"{p3.value:.4g}", "— (≡ 0)", f"{pa.value:.4g}", "— (≡ 0)"]
            else:
                mark = " *" if near[p3.index] else ""
                away_cells = [f"{pa.value:.4g}", f"{pa.t_s:.2f}"] if pa.index >= 0 else ["—", "—"]
                cells3 = [f"{p3.value:.4g}", f"{p3.t_s:.2f}{mark}", *away_cells]
            multi = result.multi.get(k)
            if multi is not None and joint in multi.wrenches.joints:
                wm = multi.wrenches.force_N[joint] if kind == "F" else multi.wrenches.torque_Nm[joint]
                pm = peak_magnitude(wm, multi.t_s)
                cellsm = [f"{pm.value:.4g}", f"{pm.t_s:.2f}"]
            else:
                cellsm = ["—", "—"]
            lines.append(f"| {_joint_label(joint, kind)} | {_k(k)} | {' | '.join(cells3)} | {' | '.join(cellsm)} |")
    return lines


def _analysis_kind(result: TrialAnalysis) -> str:
    """One line: quasi-static, or dynamic with its rates' filter and damping."""
    if result.rates is None:
        return "analysis: quasi-static (no inertia, frictionless joints)"
    rates = result.rates
    cutoff = "unfiltered inputs" if rates.lowpass_hz is None else f"inputs low-passed at {rates.lowpass_hz:g} Hz"
    damping = f"damping {result.damping}" if result.damping is not None else "frictionless joints"
    return (
        "analysis: dynamic (Newton–Euler along the measured motion; rates from a not-a-knot cubic spline, "
        f"{cutoff}; {damping}); rates ok on {int(rates.ok.sum())}/{len(rates)} frames"
    )


_BACKSLASHED = frozenset("\\`*_{}[]()#!")
_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", "|": "&#124;", "~": "&#126;", "$": "&#36;"}


def markdown_text(text: str) -> str:
    """``text`` (a file name, say) as Markdown that renders as exactly that text, on one line.

    Characters that Markdown reads as markup are backslash-escaped (``\\ ` * _ { } [ ] ( ) # !``, escapes that
    CommonMark and Python-Markdown both honour) or written as HTML entities (``& < > | ~ $``: HTML, tables,
    strike-through, math). Unprintable characters (a line break in a file name) are shown as their Python escape,
    e.g. ``\\n``, so the text cannot end a heading or start a new block.
    """
    out = []
    for ch in text:
        if not ch.isprintable():
            out.append(repr(ch)[1:-1].replace("\\", "\\\\"))
        elif ch in _BACKSLASHED:
            out.append("\\" + ch)
        else:
            out.append(_ENTITIES.get(ch, ch))
    return "".join(out)


def _conditioning_section(result: TrialAnalysis) -> list[str]:
    """'## Signal conditioning': the cut-offs (and whether inputs and loads differ), spikes, gaps, r1z spread."""
    c = result.conditioning
    if c is None:
        return []
    from limbmodel.signal.conditioning import INPUT_CHANNELS, LOAD_CHANNELS

    inputs = tuple(c.input_channels)
    named = "r1x, r1y, θ11" if inputs == INPUT_CHANNELS else ", ".join(inputs)

    def cutoffs(channels: tuple[str, ...]) -> str:
        values = sorted({c.cutoff_hz[ch] for ch in channels}, key=lambda v: (v is None, v))
        return ", ".join("unfiltered" if v is None else f"{v:.4g} Hz" for v in values)

    L = ["## Signal conditioning", ""]
    L.append(f"- low-pass (zero-lag 4th-order Butterworth, -3 dB at the cut-off): inputs {named} "
             f"{cutoffs(inputs)}; loads F_d, T_d {cutoffs(LOAD_CHANNELS)}")  # fmt: skip
    if {c.cutoff_hz[ch] for ch in inputs} != {c.cutoff_hz[ch] for ch in LOAD_CHANNELS}:
        L.append("- **the inputs and the loads are filtered at different cut-offs**: the inertial terms and the "
                 "measured loads then differ in bandwidth, which makes artefacts in the joint loads")  # fmt: skip
    if c.residual_analysis_hz:
        found = ", ".join(f"{ch} {hz:.4g} Hz" for ch, hz in c.residual_analysis_hz.items())
        L.append(f"- residual analysis (Winter) per channel: {found}; the highest is used for all")
    n = c.counts()
    spikes = f"{n['spikes']} samples flagged" if c.spikes_tested else "off"
    L.append(f"- spike test (Hampel, threshold {c.spike_threshold:g}): {spikes}; missing values: {n['missing']}; "
             f"bridged by cubic interpolation (--fill-gaps {c.fill_gaps}): {n['interpolated']}")  # fmt: skip
    for kind in ("spikes", "missing", "interpolated"):
        where = {ch: v for ch, v in getattr(c, kind).items() if v.size}
        if where:
            shown = "; ".join(f"{ch} at t = " + ", ".join(f"{result.trial.t_s[i]:g}" for i in v[:8])
                              + (" …" if v.size > 8 else "") + " s" for ch, v in where.items())  # fmt: skip
            L.append(f"  - {kind}: {shown}")
    L.append(f"- r1z: median {c.r1z_m * 1e3:.6g} mm used, spread {c.r1z_spread_m * 1e3:.3g} mm "
             f"(tolerance {c.options.r1z_tolerance_m * 1e3:g} mm)")  # fmt: skip
    L.append("")
    return L


def _subject_lines(result: TrialAnalysis, subject_path: str | os.PathLike[str] | None) -> list[str]:
    """The subject: its file (or the paper's, or parameters given in Python), masses and bone lengths."""
    from limbmodel.io.run_record import subject_record

    s = subject_record(subject_path, result.params)
    if subject_path is not None:
        source = f"file `{Path(subject_path).name}` (SHA-256 {s['sha256'][:12]}…)"
    else:
        source = "the paper's subject" if result.params == PAPER else "parameters given in Python"
    masses = ", ".join(f"{name} {m:.4g} kg" for name, m in s["segment_masses_kg"].items())
    lengths = ", ".join(f"{name} {v * 1e3:.1f} mm" for name, v in s["segment_lengths_m"].items())
    return [
        f"- subject: {source}; body mass {s['body_mass_kg']:g} kg, segment masses {masses}; bone lengths {lengths}; "
        f"gravity {s['gravity_m_s2']:g} m/s²"
    ]


def _qp_options(result: TrialAnalysis) -> str:
    """The load-sharing QP's options as the command line spells them (--s1, --weights, --bound)."""
    w = result.weights
    default = SharingWeights()
    weights = ",".join(f"{getattr(w, f'w{i}'):g}" for i in range(1, 6))
    paper = " (the paper's)" if w == default else ""
    bounds = ", ".join(f"{name} ∈ [{lo:g}, {hi:g}]" for name, (lo, hi) in result.bounds.items()) or "none"
    return f"QP options: s1 = {w.s1:g} m, weights w1…w5 = {weights}{paper}; bounds (SI): {bounds}"


def _t32_line(result: TrialAnalysis) -> str:
    """max |T32| at each k; with the paper's actuators (J_B undamped), whether T32 ≡ 0 as the paper finds."""
    scales = sorted(result.three)
    t32 = {k: _nanmax(np.abs(result.three[k].wrenches.torque_Nm["32"])) for k in scales}
    values = ", ".join(f"{v:.2e} N·m (k = {_k(k)})" for k, v in t32.items())
    damped = {c for c, b in result.damping.coefficients.items() if b > 0} if result.damping is not None else set()
    paper = tuple(result.three[scales[0]].actuators) == tuple(DEFAULT_ACTUATORS) and not damped & JB_COORDINATES
    if not paper:
        return f"- max |T32| = {values}"
    zero = all(v < ZERO_TOLERANCE for v in t32.values())
    return (
        f"- T32 ≡ 0 ({'yes' if zero else 'no'}): the paper's finding for its actuators "
        f"{', '.join(map(coordinate_symbol, DEFAULT_ACTUATORS))} — the humeroradial joint J_B, spherical, "
        f"frictionless and not actuated, carries no torque; max |T32| = {values}"
    )


def render_report(result: TrialAnalysis, subject_path: str | os.PathLike[str] | None = None) -> str:
    """The markdown text of report.md; the trial's file name is escaped (`markdown_text`).

    Parameters
    ----------
    result
        The analysis of one trial.
    subject_path
        The subject file the analysis used (its name and SHA-256 go into the report); None: the subject is the
        paper's, or parameters given in Python (``result.params``).

    Returns
    -------
    str
        The report, markdown.
    """
    trial, motion = result.trial, result.motion
    n = len(motion)
    t = motion.t_s
    name = markdown_text(trial.path.name) if trial.path is not None else "(in-memory trial)"
    scales = sorted(result.three)
    rate = (n - 1) / (t[-1] - t[0]) if n > 1 and t[-1] > t[0] else float("nan")
    L: list[str] = [f"# limbmodel report: {name}", "", f"Model and method: {CITATION}", ""]

    L += ["## Trial", ""]
    L.append(
        f"- trial {name}: **{n} frames**, t = {t[0]:g}–{t[-1]:g} s ({rate:.4g} Hz), r1z = {motion.r1z_m * 1e3:g} mm"
    )
    L.append(f"- load scales analysed: k = {', '.join(map(_k, scales))} (k multiplies the robot load F_d, T_d; "
             "not gravity)")  # fmt: skip
    L.append(f"- {_analysis_kind(result)}")
    L += _subject_lines(result, subject_path)
    L.append("")
    L += _conditioning_section(result)

    L += ["## Displacement analysis", ""]
    ok = int(motion.ok.sum())
    L.append(f"- frames solved: {ok}/{n}")
    L.append(f"- max closure residual: {_nanmax(motion.closure_residual[motion.ok]) if ok else float('nan'):.2e} "
             "(max-abs over the 12 closure equations, m / rad)")  # fmt: skip
    failed = sorted(set(motion.status[~motion.ok].tolist()))
    if failed:
        L.append(f"- frames without a solution: {n - ok} ({', '.join(failed)})")
    L.append("")

    theta11 = trial.theta11_rad if trial.input_values is None else result.motion["theta11"]  # other inputs
    runs_by_k = {k: singular_runs(r, theta11) for k, r in result.three.items()}
    L += ["## Three-actuator analysis", ""]
    first = result.three[scales[0]]
    act = ", ".join(coordinate_symbol(a) for a in first.actuators)
    L.append(f"- actuator set: {act}; a frame is singular where the condition number of the 12×12 "
             "frictionless-closure matrix, measured in humerus lengths, exceeds "
             f"**{first.singular_cond:g}** (its wrenches are then not reported, NaN)")  # fmt: skip
    same = all(np.array_equal(frame_masks(r)[0], frame_masks(first)[0]) for r in result.three.values())
    for k in scales if not same else scales[:1]:
        r = result.three[k]
        runs = runs_by_k[k]
        count = sum(x.frames for x in runs)
        where = "at every load scale" if same and len(scales) > 1 else f"at k = {_k(k)}"
        L.append(f"- singular frames {where}: **{count}** of {n}, in {len(runs)} run(s); "
                 f"max cond {_nanmax(r.cond):.3g}, min cond {_nanmin(r.cond):.3g}")  # fmt: skip
        if runs:
            L += ["", "| run | frames | t (s) | θ11 (deg) | max cond |", "|---|---|---|---|---|"]
            for i, x in enumerate(runs, 1):
                L.append(f"| {i} | {x.frames} | {x.t_first_s:.2f}–{x.t_last_s:.2f} | "
                         f"{x.theta11_first_deg:.2f} to {x.theta11_last_deg:.2f} | {x.max_cond:.3g} |")  # fmt: skip
            L.append("")
    near = {k: near_singular(result.three[k]) for k in scales}
    near_same = all(np.array_equal(near[k], near[scales[0]]) for k in scales)
    for k in scales[:1] if near_same else scales:
        r = result.three[k]
        spans = ", ".join(f"{r.t_s[a]:.2f}–{r.t_s[b - 1]:.2f}" for a, b in contiguous_runs(near[k]))
        where = "" if near_same else f" at k = {_k(k)}"
        L.append(f"- near-singular frames{where} (joined to a singular run by cond > {NEAR_SINGULAR_FRACTION:g} × "
                 f"{r.singular_cond:g} = {NEAR_SINGULAR_FRACTION * r.singular_cond:.3g}): "
                 f"**{int(near[k].sum())}**{', t = ' + spans + ' s' if spans else ''}")  # fmt: skip
    for k in scales:
        r = result.three[k]
        _, other = frame_masks(r)
        if other.any():
            L.append(f"- other frames without a result at k = {_k(k)}: {int(other.sum())} "
                     f"({', '.join(sorted(set(r.status[other].tolist())))})")  # fmt: skip
    L.append(_t32_line(result))
    L.append("")

    L += ["## Multi-actuator analysis (load-sharing QP)", "", f"- {_qp_options(result)}"]
    for k in sorted(result.multi):
        m = result.multi[k]
        mok = m.status == "ok"
        bad = sorted(set(m.status[~mok].tolist()))
        L.append(f"- k = {_k(k)}: {int(mok.sum())}/{n} frames ok{' (' + ', '.join(bad) + ')' if bad else ''}; "
                 f"QP max primal residual {_nanmax(m.primal_residual):.2e} (N, N·m), "
                 f"max dual residual {_nanmax(m.dual_residual):.2e}")  # fmt: skip
    L.append("")

    L += ["## Peak joint loads", ""]
    L.append("Peak magnitude (Euclidean norm of the frame-0 vector) over the frames with a valid result, and the "
             "time it occurs. Each torque is taken about its joint's point "
             f"({', '.join(f'{j}: {p}' for j, p in MOMENT_POINTS.items())}). The multi-actuator analysis has no "
             "F13, T13 (the robot acts through F_d, T_d). * marks a three-actuator peak near a singular run, where "
             "the three-actuator loads grow with cond without bound; the peak *away from singular runs* leaves out "
             f"those frames: each singular run grown on both sides while cond exceeds {NEAR_SINGULAR_FRACTION:g} × "
             "the singularity threshold (the near-singular frames listed above). The same frames set no figure's "
             "axis range.")  # fmt: skip
    L += ["", "### Peak |joint torque|", "", *_peak_table(result, "T")]
    L += ["", "### Peak |joint force|", "", *_peak_table(result, "F"), ""]

    L += muscle_report_lines(result)
    L += ["## Figures", ""]
    for file, caption in figure_captions(result).items():
        L += [f"![{caption.split(' — ')[0]}]({file})", "", f"*{caption}* ([{file}]({file}))", ""]
    return "\n".join(L).rstrip() + "\n"


def muscle_report_lines(result: TrialAnalysis) -> list[str]:
    """The report's muscle-driven section (none without the analysis): statuses, peak activations and peak
    joint contact forces beside the multi-actuator analysis's net joint loads."""
    muscles = getattr(result, "muscles", None)
    if not muscles:
        return []
    n = len(result.motion)
    first = next(iter(muscles.values()))
    reserves = ", ".join(coordinate_symbol(c) for c in first.reserve_coordinates) or "none"
    L = ["## Muscle-driven analysis (static optimization)", ""]
    L.append(f"- {len(first.muscle_names)} muscles; reserve actuators on: {reserves}; objective Σa² + w Σ(r/r_opt)², "
             "KKT-verified to 1e-9 relative (docs/muscles.md)")  # fmt: skip
    for k in sorted(muscles):
        r = muscles[k]
        ok = r.status == "ok"
        bad = sorted(set(r.status[~ok].tolist()))
        a = np.where(np.isfinite(r.activations), r.activations, -np.inf)
        top = np.argsort(-a.max(axis=0))[:3] if len(a) else []
        peaks = ", ".join(f"{r.muscle_names[i]} {a[:, i].max():.2f}" for i in top if np.isfinite(a[:, i].max()))
        L.append(f"- k = {_k(k)}: {int(ok.sum())}/{n} frames ok{' (' + ', '.join(bad) + ')' if bad else ''}; "
                 f"max primal residual {_nanmax(r.primal_residual):.2e}; "
                 f"largest peak activations: {peaks or '—'}")  # fmt: skip
    L += ["", "### Peak joint contact forces", ""]
    L.append("The wrench each joint's structure carries with the muscles pulling (frame 0; torques about "
             "J_A, J_B, J_C, J_Dr), beside the multi-actuator analysis's net joint load at the same k.")  # fmt: skip
    L += ["", "| joint | k | peak \\|F\\| (N) | t (s) | peak \\|T\\| (N·m) | t (s) | multi-actuator peak \\|F\\| (N) |",
          "|---|---|---|---|---|---|---|"]  # fmt: skip
    for joint in first.wrenches.joints:
        for k in sorted(muscles):
            w = muscles[k].wrenches
            t = muscles[k].t_s
            pf, pt = peak_magnitude(w.force_N[joint], t), peak_magnitude(w.torque_Nm[joint], t)
            multi = result.multi.get(k)
            pm = float("nan") if multi is None else peak_magnitude(multi.wrenches.force_N[joint], multi.t_s).value
            L.append(f"| {_joint_label(joint, 'F')} | {_k(k)} | {pf.value:.4g} | {pf.t_s:.2f} | {pt.value:.4g} | "
                     f"{pt.t_s:.2f} | {pm:.4g} |")  # fmt: skip
    L.append("")
    return L
