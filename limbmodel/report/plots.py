"""Figures of a trial analysis: the paper's Figs. 13–22, a three- vs multi-actuator comparison and,
for a dynamic analysis, a static vs dynamic comparison.

Every ``plot_*`` function takes result objects and returns a :class:`matplotlib.figure.Figure`
built without pyplot (no window, no global figure registry), so it displays in a notebook and is
freed like any other object. :func:`save_figure` writes one as a PNG atomically. Units on the axes
follow the paper: s, mm, deg, N, N·m.

Frames without a valid result are never drawn as numbers: their values are NaN, so the lines break
there, and the frames are shaded as vertical spans, red for a singular three-actuator actuator set,
grey for any other failure (e.g. a displacement frame that did not converge).
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from limbmodel.io.atomic import atomic_write_bytes
from limbmodel.io.trial import Trial
from limbmodel.masks import contiguous_runs
from limbmodel.names import TRANSLATIONS
from limbmodel.physics.kinematics import Motion
from limbmodel.physics.results import MultiActuatorResult, ThreeActuatorResult
from limbmodel.status import Status

DPI = 150
FONT_SIZE = 10
SMALL_FONT_SIZE = 9
SINGULAR_COLOR = "tab:red"
FAILED_COLOR = "0.55"
INTERPOLATED_COLOR = "tab:cyan"
INTERPOLATED_LABEL = "interpolated input (--fill-gaps)"
THREE_COLOR = "tab:purple"
SPAN_ALPHA = 0.3
SINGULAR_LABEL = "singular actuator set"
ZERO_TOLERANCE = 1e-9
"""A wrench component whose max |value| is below this (N, N·m) is identically zero: shown as such."""
NEAR_SINGULAR_FRACTION = 0.1
"""A frame is *near* a singular run when it is joined to one by frames whose ``cond`` all exceed this fraction of
the singularity threshold ``singular_cond`` (:func:`near_singular`). There the three-actuator loads, which grow
with ``cond``, are still far above their level elsewhere; such frames set no axis range, and the report gives the
peaks *away from singular runs* without them. On the demo trial 0.1 × 4.6e3 = 460 is 1.24 times the median
``cond``."""
AWAY_MARGIN = 0.15
"""Margin added on each side of the range of the frames away from singular runs, as a fraction of that range."""

Result = ThreeActuatorResult | MultiActuatorResult
ResultsByScale = Result | Mapping[float, Result]

JOINT_WORDS: dict[str, tuple[str, str]] = {
    "12": ("ground on humerus", "shoulder J_A"),
    "32": ("radius on humerus", "humeroradial J_B"),
    "42": ("ulna on humerus", "humeroulnar J_C"),
    "43": ("ulna on radius", "radioulnar J_D"),
    "13": ("robot on radius", "wrist J_E"),
}
"""Joint ij -> (who acts on whom, which joint), for titles: 'F42: ulna on humerus (humeroulnar J_C)'."""

COORDINATE_LABELS: dict[str, str] = {
    "theta1": "θ1 (shoulder Z0)",
    "theta2": "θ2 (shoulder X1)",
    "theta3": "θ3 (shoulder Z2)",
    "theta4": "θ4 (humeroradial X4)",
    "theta5": "θ5 (humeroradial Y5)",
    "theta6": "θ6 (humeroradial Z6)",
    "theta7": "θ7 (humeroulnar X13)",
    "theta8": "θ8 (humeroulnar Y14)",
    "theta9": "θ9 (radioulnar Z16)",
    "hD": "hD (radioulnar slide along Y17)",
    "theta10": "θ10 (radioulnar Y18)",
    "theta11": "θ11 (wrist Z8)",
    "theta12": "θ12 (wrist Y9)",
    "r1x": "r1x (wrist plane X10)",
    "r1y": "r1y (wrist plane Y10)",
}
"""Coordinate -> symbol with the joint in words and its axis (docs/conventions.md, "Bodies and joints")."""

DISPLACEMENT_LAYOUT: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("shoulder J_A", ("theta1", "theta2", "theta3")),
    ("humeroradial J_B", ("theta4", "theta5", "theta6")),
    ("humeroulnar J_C", ("theta7", "theta8")),
    ("radioulnar J_D", ("theta9", "hD", "theta10")),
    ("wrist J_E", ("theta11", "theta12")),
)
"""Rows of Fig. 14: one joint per row, one coordinate per panel."""

FIGURE_FILES: tuple[str, ...] = (
    "fig13_wrist_path.png",
    "fig14_displacement.png",
    "fig15_three_F42.png",
    "fig16_three_T42.png",
    "fig17_three_F32.png",
    "fig18_three_T32.png",
    "fig19_multi_F32.png",
    "fig20_multi_T32.png",
    "fig21_multi_F12.png",
    "fig22_multi_T12.png",
    "compare_three_vs_multi.png",
)
"""The PNG files :func:`analysis_figures` makes, whatever the load scales."""

DYNAMICS_FIGURE_FILES: tuple[str, ...] = ("compare_static_vs_dynamic.png",)
"""The PNG files :func:`analysis_figures` adds for a dynamic analysis kept beside its static one."""
DYNAMIC_STYLE = {"ls": "--", "lw": 1.3}
STATIC_STYLE = {"ls": "-", "lw": 2.6, "alpha": 0.45}


# --- helpers ----------------------------------------------------------------------------------------------


def coordinate_symbol(name: str) -> str:
    """A coordinate's name as figures and the report print it: 'θ4' for theta4, 'hD' for hD."""
    return name.replace("theta", "θ")


def _scales_text(scales: Sequence[float]) -> str:
    return "k = " + ", ".join(f"{k:g}" for k in scales)


def run_time_span(t_s: np.ndarray, start: int, stop: int) -> tuple[float, float]:
    """Time span shaded for frames [start, stop): out to the midpoints with the neighbouring frames.

    Parameters
    ----------
    t_s
        (N,) time, s.
    start, stop
        The frames' index range, stop exclusive.

    Returns
    -------
    tuple of float
        (from, to), s.
    """
    t = np.asarray(t_s, float)
    lo = 0.5 * (t[start - 1] + t[start]) if start > 0 else t[start]
    hi = 0.5 * (t[stop - 1] + t[stop]) if stop < len(t) else t[stop - 1]
    return float(lo), float(hi)


def frame_masks(obj: Motion | Result) -> tuple[np.ndarray, np.ndarray]:
    """The singular and the failed frames of a result.

    Parameters
    ----------
    obj
        A motion, or a three- or multi-actuator result.

    Returns
    -------
    tuple of numpy.ndarray
        (singular, failed) boolean masks (N,): failed means neither ``ok`` nor singular.
    """
    status = np.asarray(obj.status).astype(str)
    singular = status == Status.SINGULAR
    if isinstance(obj, ThreeActuatorResult):
        singular = singular | np.asarray(obj.singular, dtype=bool)
    failed = (status != Status.OK) & (status != Status.INTERPOLATED) & ~singular  # interpolated: marked apart
    return singular, failed


def near_singular(three: ThreeActuatorResult) -> np.ndarray:
    """Mask (n,) of the frames near a singular run of a three-actuator result, the singular frames included.

    Each run of singular frames is grown on both sides for as long as ``cond`` stays above
    :data:`NEAR_SINGULAR_FRACTION` × ``three.singular_cond``; a frame whose ``cond`` is at most that, or not
    finite (its displacement failed), ends the growth. Frames of high ``cond`` that no singular run reaches
    are not near one. The rule depends on ``cond`` alone, so every load scale and the static and dynamic
    analyses of one trial have the same mask.

    Parameters
    ----------
    three
        A three-actuator result (its ``cond``, ``singular`` and ``status``).

    Returns
    -------
    numpy.ndarray
        Boolean mask, True on the singular frames and on the frames near them.
    """
    singular, _ = frame_masks(three)
    cond = np.asarray(three.cond, float)
    with np.errstate(invalid="ignore"):
        high = singular | (np.isfinite(cond) & (cond > NEAR_SINGULAR_FRACTION * three.singular_cond))
    near = np.zeros(len(cond), bool)
    for start, stop in contiguous_runs(high):
        if singular[start:stop].any():
            near[start:stop] = True
    return near


def _near_any(results: Sequence[Motion | Result]) -> np.ndarray:
    """Union of :func:`near_singular` over the three-actuator results among ``results`` (others add nothing)."""
    near = np.zeros(len(results[0].t_s), bool)
    for r in results:
        if isinstance(r, ThreeActuatorResult):
            near |= near_singular(r)
    return near


def _failed_statuses(objs: Sequence[Motion | Result]) -> list[str]:
    names: set[str] = set()
    for o in objs:
        _, failed = frame_masks(o)
        names.update(np.asarray(o.status).astype(str)[failed].tolist())
    return sorted(names)


def shade_frames(ax: Axes, t_s: np.ndarray, mask: np.ndarray, color: str, label: str) -> list:
    """Shade each contiguous run of ``mask`` as a vertical span; the first span carries ``label``.

    Parameters
    ----------
    ax
        The axes to draw on.
    t_s
        (N,) time, s.
    mask
        (N,) frames to shade.
    color
        The spans' colour.
    label
        The legend label of the first span.

    Returns
    -------
    list
        The spans drawn.
    """
    spans = []
    for start, stop in contiguous_runs(mask):
        lo, hi = run_time_span(t_s, start, stop)
        lab = label if not spans else "_nolegend_"
        spans.append(ax.axvspan(lo, hi, facecolor=color, alpha=SPAN_ALPHA, lw=0, zorder=0, label=lab))
    return spans


def _shade_invalid(axes: Sequence[Axes], t_s: np.ndarray, objs: Sequence[Motion | Result]) -> list:
    """Shade the union of the objects' singular, failed (flagged inputs included: input_spike, missing_input)
    and interpolated frames on every axis; return legend handles."""
    n = len(t_s)
    singular, failed = np.zeros(n, bool), np.zeros(n, bool)
    actuators: tuple[str, ...] = ()
    for o in objs:
        s, f = frame_masks(o)
        singular |= s
        failed |= f
        if isinstance(o, ThreeActuatorResult) and s.any():
            actuators = o.actuators
    sing_label = SINGULAR_LABEL + (f" ({', '.join(map(coordinate_symbol, actuators))})" if actuators else "")
    failed_label = f"no valid result ({', '.join(_failed_statuses(objs))})"
    interpolated = np.zeros(n, bool)
    for o in objs:
        interpolated |= np.asarray(o.status).astype(str) == Status.INTERPOLATED
    for ax in axes:
        shade_frames(ax, t_s, singular, SINGULAR_COLOR, sing_label)
        shade_frames(ax, t_s, failed, FAILED_COLOR, failed_label)
        shade_frames(ax, t_s, interpolated, INTERPOLATED_COLOR, INTERPOLATED_LABEL)
    handles = []
    if interpolated.any():
        handles.append(Patch(facecolor=INTERPOLATED_COLOR, alpha=SPAN_ALPHA, label=INTERPOLATED_LABEL))
    if singular.any():
        handles.append(Patch(facecolor=SINGULAR_COLOR, alpha=SPAN_ALPHA, label=sing_label))
    if failed.any():
        handles.append(Patch(facecolor=FAILED_COLOR, alpha=SPAN_ALPHA, label=failed_label))
    return handles


def _style(ax: Axes) -> None:
    ax.tick_params(labelsize=SMALL_FONT_SIZE)
    ax.grid(True, lw=0.5, alpha=0.4)


def _no_offset(ax: Axes, values: np.ndarray, min_span: float) -> None:
    """Plain tick labels (no offset) and a y-range of at least ``min_span`` around nearly constant data."""
    ax.ticklabel_format(axis="y", useOffset=False, style="plain")
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size and v.max() - v.min() < min_span:
        mid = 0.5 * (v.max() + v.min())
        ax.set_ylim(mid - min_span / 2, mid + min_span / 2)


def _as_by_scale(results: ResultsByScale) -> dict[float, Result]:
    if isinstance(results, (ThreeActuatorResult, MultiActuatorResult)):
        return {results.load_scale: results}
    out = dict(results)
    if not out:
        raise ValueError("no results to plot")
    return out


def _analysis_name(result: Result) -> str:
    if isinstance(result, ThreeActuatorResult):
        return f"three-actuator analysis (actuators {', '.join(map(coordinate_symbol, result.actuators))})"
    return "multi-actuator analysis (load-sharing QP)"


def reference_scale(scales: Sequence[float]) -> float:
    """The load scale of the single-k figures: k = 1 if available, else the smallest.

    Parameters
    ----------
    scales
        The load scales analysed.

    Returns
    -------
    float
        The load scale k.
    """
    scales = list(scales)
    return 1.0 if 1.0 in scales else min(scales)


def _scale_styles(scales: Sequence[float]) -> dict[float, dict]:
    """Colour and dash pattern per load scale, so overlapping curves stay distinguishable."""
    palette = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
    dashes = ("-", "--", ":", "-.")
    return {k: {"color": palette[i % len(palette)], "ls": dashes[i % len(dashes)]} for i, k in enumerate(scales)}


def _wrench_title(joint: str, kind: str) -> str:
    who, where = JOINT_WORDS[joint]
    about = {"12": "J_A", "32": "J_B", "42": "J_C", "43": "J_Dr", "13": "J_E"}[joint]
    what = "force" if kind == "F" else f"torque about {about}"
    return f"{kind}{joint}: {who} ({where}), {what}, frame 0"


def _figure(figsize: tuple[float, float]) -> Figure:
    return Figure(figsize=figsize, dpi=DPI, layout="constrained")


# --- the figures ------------------------------------------------------------------------------------------


def plot_wrist_path(
    source: Trial | Motion, three: ThreeActuatorResult | None = None, title: str = "",
    input_status: np.ndarray | None = None,
) -> Figure:  # fmt: skip
    """Fig. 13: the wrist-centre path r1y vs r1x (mm), start and end marked, direction arrows.

    Parameters
    ----------
    source
        The trial (its measured path) or the solved motion.
    three
        A three-actuator result whose singular frames are marked on the path (optional).
    title
        The figure's title (default: the paper's caption).
    input_status
        (N,) the conditioning's per-frame status of the inputs
        ([`ConditioningRecord.input_status`][limbmodel.signal.ConditioningRecord]); flagged frames are marked
        where the path passes (between their neighbours: their own values are not used), interpolated ones apart.

    Returns
    -------
    matplotlib.figure.Figure
        The figure, built without pyplot.
    """
    if isinstance(source, Trial):
        t, x, y = source.t_s, source.r1_m[:, 0] * 1e3, source.r1_m[:, 1] * 1e3
    else:
        t, x, y = source.t_s, source["r1x"] * 1e3, source["r1y"] * 1e3
    fig = _figure((6.4, 6.0))
    ax = fig.add_subplot()
    ax.plot(x, y, color="tab:blue", lw=1.8, label="wrist centre J_E")
    n = len(t)
    for i in np.linspace(0, n - 2, 7, dtype=int)[1:-1]:  # direction of travel
        ax.annotate(
            "", xy=(x[i + 1], y[i + 1]), xytext=(x[i], y[i]),
            arrowprops={"arrowstyle": "-|>", "color": "tab:blue", "lw": 1.5, "mutation_scale": 16},
        )  # fmt: skip
    ax.plot(x[0], y[0], "o", ms=9, color="tab:green", label=f"start, t = {t[0]:g} s", zorder=3)
    ax.plot(x[-1], y[-1], "s", ms=9, mfc="none", mew=2, color="black", label=f"end, t = {t[-1]:g} s", zorder=3)
    if input_status is not None:
        good = np.isfinite(x) & np.isfinite(y)
        flagged = np.isin(input_status, (Status.INPUT_SPIKE.value, Status.MISSING_INPUT.value))
        interpolated = input_status == Status.INTERPOLATED.value
        if flagged.any() and good.any():
            fx, fy = np.interp(t[flagged], t[good], x[good]), np.interp(t[flagged], t[good], y[good])
            names = ", ".join(sorted(set(input_status[flagged].tolist())))
            ax.plot(fx, fy, "o", ms=8, mfc="none", mew=1.8, color=FAILED_COLOR, zorder=4,
                    label=f"flagged input ({names}): left out")  # fmt: skip
        if interpolated.any():
            ax.plot(x[interpolated], y[interpolated], ".", ms=8, color=INTERPOLATED_COLOR, zorder=4,
                    label=INTERPOLATED_LABEL)  # fmt: skip
    if three is not None:
        singular, _ = frame_masks(three)
        if singular.any():
            ax.plot(
                x[singular], y[singular], "x", ms=7, mew=2, color=SINGULAR_COLOR, zorder=4,
                label=f"{SINGULAR_LABEL} ({', '.join(map(coordinate_symbol, three.actuators))})",
            )  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("r1x (mm)", fontsize=FONT_SIZE)
    ax.set_ylabel("r1y (mm)", fontsize=FONT_SIZE)
    ax.set_title(title or "Fig. 13 — path of the wrist centre J_E in the robot plane (frame 0)", fontsize=FONT_SIZE + 1)
    _style(ax)
    ax.legend(fontsize=SMALL_FONT_SIZE, loc="best")
    return fig


def plot_displacement(motion: Motion, title: str = "") -> Figure:
    """Fig. 14: θ1..θ12 (deg) and hD (mm) vs time, one panel per coordinate, one joint per row.

    Parameters
    ----------
    motion
        The solved motion; frames that are not ``ok`` are shaded.
    title
        The figure's title (default: the paper's caption).

    Returns
    -------
    matplotlib.figure.Figure
        The figure, built without pyplot.
    """
    ncols = max(len(c) for _, c in DISPLACEMENT_LAYOUT)
    fig = _figure((13.0, 11.5))
    grid = fig.subplots(len(DISPLACEMENT_LAYOUT), ncols, sharex=True, squeeze=False)
    t = motion.t_s
    for r, (_, coords) in enumerate(DISPLACEMENT_LAYOUT):
        for c in range(ncols):
            ax = grid[r, c]
            if c >= len(coords):
                ax.set_visible(False)
                continue
            name = coords[c]
            is_length = name in TRANSLATIONS
            values = motion[name] * 1e3 if is_length else np.rad2deg(motion[name])
            ax.plot(t, values, color=f"C{r}", lw=1.6, label=COORDINATE_LABELS[name])
            ax.set_ylabel(f"{coordinate_symbol(name)} ({'mm' if is_length else 'deg'})", fontsize=FONT_SIZE)
            _no_offset(ax, values, 0.01 if is_length else 0.1)
            _style(ax)
            handles = _shade_invalid([ax], t, [motion])
            ax.legend(handles=[*ax.get_legend_handles_labels()[0][:1], *handles], fontsize=SMALL_FONT_SIZE,
                      loc="best", framealpha=0.8)  # fmt: skip
            if r == len(DISPLACEMENT_LAYOUT) - 1 or c >= len(DISPLACEMENT_LAYOUT[r + 1][1]):
                ax.set_xlabel("time t (s)", fontsize=FONT_SIZE)
                ax.xaxis.set_tick_params(labelbottom=True)
    fig.suptitle(
        title or f"Fig. 14 — displacement analysis: joint coordinates vs time ({len(motion)} frames)",
        fontsize=FONT_SIZE + 2,
    )
    return fig


def plot_wrench(results: ResultsByScale, joint: str, kind: str, figure_label: str = "") -> Figure:
    """Components x, y, z (frame 0) of F_ij (N) or T_ij (N·m) vs time.

    Singular and failed frames are shaded, never drawn. The axes are scaled to the frames away from singular
    runs ([`near_singular`][limbmodel.report.plots.near_singular]); values beyond are clipped and marked. A wrench
    that is identically zero (e.g. three-actuator T32 with the shoulder actuated) is said so on the figure.

    Parameters
    ----------
    results
        One three- or multi-actuator result, or a dict of them by load scale k (one line per k).
    joint
        The joint ``ij``: '12', '32', '42', '43' or '13'.
    kind
        'F' for the force, 'T' for the torque.
    figure_label
        The paper's figure number, e.g. 'Fig. 15', put at the head of the title.

    Returns
    -------
    matplotlib.figure.Figure
        The figure, built without pyplot.

    Raises
    ------
    ValueError
        For an unknown ``kind`` or a joint the results do not have.
    """
    if kind not in ("F", "T"):
        raise ValueError(f"kind must be 'F' or 'T', got {kind!r}")
    by_k = _as_by_scale(results)
    scales = sorted(by_k)
    first = by_k[scales[0]]
    if joint not in first.wrenches.joints:
        raise ValueError(f"no joint {joint!r} in this result; joints: {', '.join(first.wrenches.joints)}")
    unit = "N" if kind == "F" else "N·m"
    styles = _scale_styles(scales)
    fig = _figure((8.5, 7.6))
    axes = fig.subplots(3, 1, sharex=True)
    t = first.t_s
    peak = 0.0
    curves: list[np.ndarray] = []
    for k in scales:
        r = by_k[k]
        values = r.wrenches.force_N[joint] if kind == "F" else r.wrenches.torque_Nm[joint]
        curves.append(values)
        if np.isfinite(values).any():
            peak = max(peak, float(np.nanmax(np.abs(values))))
        for a, ax in enumerate(axes):
            ax.plot(r.t_s, values[:, a], lw=1.6, label=f"k = {k:g}", **styles[k])
    handles = _shade_invalid(axes, t, [by_k[k] for k in scales])
    away = ~_near_any([by_k[k] for k in scales])
    colors = [styles[k]["color"] for k in scales]
    for a, ax in enumerate(axes):
        ax.set_ylabel(f"{kind}{joint}{'xyz'[a]} ({unit})", fontsize=FONT_SIZE)
        _style(ax)
        ax.ticklabel_format(axis="y", useOffset=False)
        if peak >= ZERO_TOLERANCE:
            _limit_away_from_singular(ax, t, [c[:, a] for c in curves], colors, unit, away)
    axes[-1].set_xlabel("time t (s)", fontsize=FONT_SIZE)
    if peak < ZERO_TOLERANCE:
        for ax in axes:
            ax.set_ylim(-1.0, 1.0)
        axes[0].text(
            0.5, 0.85, f"{kind}{joint} ≡ 0 at every load scale (max |{kind}{joint}| = {peak:.1e} {unit})",
            transform=axes[0].transAxes, ha="center", fontsize=FONT_SIZE,
            bbox={"facecolor": "white", "edgecolor": "0.7", "alpha": 0.9},
        )  # fmt: skip
    lines = [Line2D([], [], lw=1.6, label=f"k = {k:g}", **styles[k]) for k in scales]
    fig.legend(handles=lines + handles, loc="outside lower center", ncols=len(lines) + len(handles),
               fontsize=SMALL_FONT_SIZE, frameon=False)  # fmt: skip
    load = f"load scale {_scales_text(scales)}"
    head = f"{figure_label} — " if figure_label else ""
    fig.suptitle(f"{head}{_analysis_name(first)}, {load}\n{_wrench_title(joint, kind)}", fontsize=FONT_SIZE + 1)
    return fig


def plot_comparison(
    three: ThreeActuatorResult,
    multi: MultiActuatorResult,
    joints: Sequence[str] = ("12", "32", "42"),
    clip: bool = True,
) -> Figure:
    """Three- vs multi-actuator |F_ij| (N) and |T_ij| (N·m) vs time, one row per joint.

    Near a three-actuator singularity the three-actuator loads grow without bound. With ``clip``, each axis is
    scaled, from 0, to the values of the frames away from singular runs
    ([`near_singular`][limbmodel.report.plots.near_singular]) as the wrench figures are; every run of values left
    off the scale is marked ▲ at the top edge and the largest is written out, so nothing is hidden.

    Parameters
    ----------
    three, multi
        The three- and multi-actuator results of one trial at one load scale.
    joints
        The joints ``ij``, one row each.
    clip
        Scale the axes to the frames away from singular runs; False: to all the data.

    Returns
    -------
    matplotlib.figure.Figure
        The figure, built without pyplot.
    """
    fig = _figure((12.0, 3.0 * len(joints) + 1.2))
    axes = fig.subplots(len(joints), 2, sharex=True, squeeze=False)
    t = three.t_s
    away = ~_near_any([three]) if clip else np.ones(len(t), bool)
    for r, joint in enumerate(joints):
        for c, kind in enumerate("FT"):
            ax = axes[r, c]
            unit = "N" if kind == "F" else "N·m"
            curves = []
            for res, style, color, name in (
                (three, "-", THREE_COLOR, "three-actuator"),
                (multi, "--", "tab:blue", "multi-actuator"),
            ):
                w = res.wrenches.force_N[joint] if kind == "F" else res.wrenches.torque_Nm[joint]
                mag = np.linalg.norm(w, axis=1)
                curves.append(mag)
                ax.plot(res.t_s, mag, style, color=color, lw=1.6, label=name)
            _limit_away_from_singular(ax, t, curves, [THREE_COLOR, "tab:blue"], unit, away, floor=0.0)
            zero = [name for name, cv in zip(("three-actuator", "multi-actuator"), curves, strict=True)
                    if np.isfinite(cv).any() and np.nanmax(cv) < ZERO_TOLERANCE]  # fmt: skip
            for name in zero:
                ax.text(0.5, 0.04, f"{name} |{kind}{joint}| ≡ 0", transform=ax.transAxes, ha="center",
                        va="bottom", fontsize=SMALL_FONT_SIZE, color=THREE_COLOR if name[0] == "t" else "tab:blue",
                        bbox={"facecolor": "white", "edgecolor": "0.8", "alpha": 0.85})  # fmt: skip
            _label_magnitude_panel(ax, kind, joint, unit)
    for ax in axes[-1]:
        ax.set_xlabel("time t (s)", fontsize=FONT_SIZE)
    handles = _shade_invalid(axes.ravel(), t, [three, multi])
    lines = [
        Line2D(
            [], [], color=THREE_COLOR, lw=1.6,
            label=f"three-actuator ({', '.join(map(coordinate_symbol, three.actuators))})",
        ),  # fmt: skip
        Line2D([], [], color="tab:blue", ls="--", lw=1.6, label="multi-actuator (load-sharing QP)"),
    ]
    fig.legend(handles=lines + handles, loc="outside lower center", ncols=len(lines) + len(handles),
               fontsize=SMALL_FONT_SIZE, frameon=False)  # fmt: skip
    fig.suptitle(
        f"Three-actuator vs multi-actuator analysis: joint load magnitudes, load scale k = {three.load_scale:g}",
        fontsize=FONT_SIZE + 2,
    )
    return fig


def plot_static_vs_dynamic(
    static_three: ThreeActuatorResult,
    dynamic_three: ThreeActuatorResult,
    static_multi: MultiActuatorResult,
    dynamic_multi: MultiActuatorResult,
    joints: Sequence[str] = ("12", "32", "42"),
    clip: bool = True,
) -> Figure:
    """Static vs dynamic |F_ij| (N) and |T_ij| (N·m) vs time, both analyses, one row per joint.

    Static curves are wide and pale, dynamic ones dashed, in each analysis' colour; each panel states the
    largest |dynamic − static| difference of the magnitude per analysis (over every valid frame).

    Parameters
    ----------
    static_three, dynamic_three
        The quasi-static and the dynamic three-actuator results of one trial at one load scale.
    static_multi, dynamic_multi
        The same for the multi-actuator analysis.
    joints
        The joints ``ij``, one row each.
    clip
        Scale the axes to the frames away from the singular runs of either three-actuator analysis and mark the
        values off the scale, as in [`plot_comparison`][limbmodel.report.plots.plot_comparison]; False: all the data.

    Returns
    -------
    matplotlib.figure.Figure
        The figure, built without pyplot.
    """
    fig = _figure((12.0, 3.0 * len(joints) + 1.4))
    axes = fig.subplots(len(joints), 2, sharex=True, squeeze=False)
    t = dynamic_three.t_s
    away = ~_near_any([static_three, dynamic_three]) if clip else np.ones(len(t), bool)
    pairs = (
        ("three-actuator", THREE_COLOR, static_three, dynamic_three),
        ("multi-actuator", "tab:blue", static_multi, dynamic_multi),
    )
    for r, joint in enumerate(joints):
        for c, kind in enumerate("FT"):
            ax = axes[r, c]
            unit = "N" if kind == "F" else "N·m"
            curves, colors, notes = [], [], []
            for name, color, static, dynamic in pairs:
                mags = []
                for res, style in ((static, STATIC_STYLE), (dynamic, DYNAMIC_STYLE)):
                    w = res.wrenches.force_N[joint] if kind == "F" else res.wrenches.torque_Nm[joint]
                    mags.append(np.linalg.norm(w, axis=1))
                    ax.plot(res.t_s, mags[-1], color=color, **style)
                curves += mags
                colors += [color, color]
                diff = np.abs(mags[1] - mags[0])
                worst = f"{np.nanmax(diff):.3g} {unit}" if np.isfinite(diff).any() else "—"
                notes.append(f"{name[:5]}: max |Δ| {worst}")
            _limit_away_from_singular(ax, t, curves, colors, unit, away, floor=0.0)
            ax.text(0.98, 0.96, "\n".join(notes), transform=ax.transAxes, ha="right", va="top",
                    fontsize=SMALL_FONT_SIZE, bbox={"facecolor": "white", "edgecolor": "0.8", "alpha": 0.85}
                    ).set_in_layout(False)  # fmt: skip
            _label_magnitude_panel(ax, kind, joint, unit)
    for ax in axes[-1]:
        ax.set_xlabel("time t (s)", fontsize=FONT_SIZE)
    handles = _shade_invalid(axes.ravel(), t, [static_three, dynamic_three, static_multi, dynamic_multi])
    acts = ", ".join(map(coordinate_symbol, dynamic_three.actuators))
    lines = [
        Line2D([], [], color=THREE_COLOR, **STATIC_STYLE, label=f"three-actuator ({acts}), static"),
        Line2D([], [], color=THREE_COLOR, **DYNAMIC_STYLE, label="three-actuator, dynamic"),
        Line2D([], [], color="tab:blue", **STATIC_STYLE, label="multi-actuator, static"),
        Line2D([], [], color="tab:blue", **DYNAMIC_STYLE, label="multi-actuator, dynamic"),
    ]
    fig.legend(handles=lines + handles, loc="outside lower center", ncols=3, fontsize=SMALL_FONT_SIZE,
               frameon=False)  # fmt: skip
    fig.suptitle(
        "Quasi-static vs dynamic (Newton–Euler along the measured motion) joint load magnitudes, "
        f"load scale k = {dynamic_three.load_scale:g}",
        fontsize=FONT_SIZE + 2,
    )
    return fig


def _label_magnitude_panel(ax: Axes, kind: str, joint: str, unit: str) -> None:
    """Title and y label of a |F_ij| or |T_ij| panel, in the style of the comparison pages."""
    who, where = JOINT_WORDS[joint]
    ax.set_title(f"|{kind}{joint}|: {who} ({where})", fontsize=FONT_SIZE)
    ax.set_ylabel(f"|{kind}{joint}| ({unit})", fontsize=FONT_SIZE)
    _style(ax)


def _limit_away_from_singular(
    ax: Axes,
    t: np.ndarray,
    curves: Sequence[np.ndarray],
    colors: Sequence[str],
    unit: str,
    away: np.ndarray,
    floor: float | None = None,
) -> None:
    """Y-range from the frames away from singular runs (:func:`near_singular`), plus AWAY_MARGIN on each side.

    Values beyond it (the frames next to a singular run, where cond is high and the loads diverge) are
    clipped: each run of them is marked ▲ at the top edge or ▼ at the bottom edge in its curve's colour, and
    the largest |value| is written out. Without such values the range is matplotlib's. ``floor`` (for
    magnitudes: 0) fixes the bottom of the range instead.
    """
    if floor is not None:
        ax.set_ylim(bottom=floor)
    shown = np.concatenate([c[away & np.isfinite(c)] for c in curves])
    if not shown.size or away.all():
        return
    lo, hi = float(shown.min()), float(shown.max())
    if floor is not None:
        lo = floor
    pad = AWAY_MARGIN * max(hi - lo, 0.05 * max(abs(lo), abs(hi)), ZERO_TOLERANCE)
    bottom, top = (lo if floor is not None else lo - pad), hi + pad
    worst: tuple[float, float] | None = None
    for curve, color in zip(curves, colors, strict=True):
        finite = np.isfinite(curve)
        for mask, edge, marker in ((finite & (curve > top), top, "^"), (finite & (curve < bottom), bottom, "v")):
            for start, stop in contiguous_runs(mask):
                i = start + int(np.argmax(np.abs(curve[start:stop])))
                ax.plot(t[i], edge, marker=marker, ms=8, color=color, clip_on=False, zorder=5)
                if worst is None or abs(curve[i]) > abs(worst[0]):
                    worst = (float(curve[i]), float(t[i]))
    if worst is None:
        return
    ax.set_ylim(bottom, top)
    note = ax.text(
        0.02, 0.96, f"{'▲' if floor is not None else '▲▼'} off scale near a singular run\n"
        f"extreme {worst[0]:.3g} {unit} at t = {worst[1]:.2f} s",
        transform=ax.transAxes, va="top", ha="left", fontsize=SMALL_FONT_SIZE,
        bbox={"facecolor": "white", "edgecolor": "0.8", "alpha": 0.85},
    )  # fmt: skip
    note.set_in_layout(False)


# --- a whole analysis -------------------------------------------------------------------------------------


def analysis_figures(result) -> dict[str, Callable[[], Figure]]:
    """Every figure of a trial analysis, as a builder per file name.

    The single-k figures (15, 16, 19, 20 and the comparison) use k = 1 if it was analysed, else the smallest k;
    the load-scale figures (17, 18, 21, 22) show every k analysed.

    Parameters
    ----------
    result
        A [`TrialAnalysis`][limbmodel.pipeline.TrialAnalysis].

    Returns
    -------
    dict
        File name ([`FIGURE_FILES`][limbmodel.report.plots.FIGURE_FILES], plus
        [`DYNAMICS_FIGURE_FILES`][limbmodel.report.plots.DYNAMICS_FIGURE_FILES] for a dynamic analysis kept beside its
        static one) -> a function that builds that figure.
    """
    three, multi = result.three, result.multi
    k_ref = reference_scale(three)
    three_ref = three[k_ref]
    multi_ref = multi[k_ref] if k_ref in multi else multi[reference_scale(multi)]
    return {
        "fig13_wrist_path.png": lambda: plot_wrist_path(result.trial if result.trial.input_values is None
                                                        else result.motion, three_ref,
                                                        input_status=_input_status(result)),  # fmt: skip
        "fig14_displacement.png": lambda: plot_displacement(result.motion),
        "fig15_three_F42.png": lambda: plot_wrench(three_ref, "42", "F", "Fig. 15"),
        "fig16_three_T42.png": lambda: plot_wrench(three_ref, "42", "T", "Fig. 16"),
        "fig17_three_F32.png": lambda: plot_wrench(three, "32", "F", "Fig. 17"),
        "fig18_three_T32.png": lambda: plot_wrench(three, "32", "T", "Fig. 18"),
        "fig19_multi_F32.png": lambda: plot_wrench(multi_ref, "32", "F", "Fig. 19"),
        "fig20_multi_T32.png": lambda: plot_wrench(multi_ref, "32", "T", "Fig. 20"),
        "fig21_multi_F12.png": lambda: plot_wrench(multi, "12", "F", "Fig. 21"),
        "fig22_multi_T12.png": lambda: plot_wrench(multi, "12", "T", "Fig. 22"),
        "compare_three_vs_multi.png": lambda: plot_comparison(three_ref, multi_ref),
        **(_dynamics_figures(result, k_ref) if has_dynamics_comparison(result) else {}),
        **_muscle_figures(result, k_ref),
    }


def _muscle_figures(result, k_ref: float) -> dict[str, Callable[[], Figure]]:
    """The activation figure (:data:`MUSCLE_FIGURE_FILES`) at ``k_ref``, if the muscle-driven analysis ran."""
    muscles = getattr(result, "muscles", None)
    if not muscles:
        return {}
    km = k_ref if k_ref in muscles else reference_scale(muscles)
    return dict.fromkeys(MUSCLE_FIGURE_FILES, lambda: plot_activations(muscles[km]))


def _input_status(result) -> np.ndarray | None:
    """The conditioning's per-frame input status of an analysis (None if it was not conditioned)."""
    return None if result.conditioning is None else result.conditioning.input_status


def has_dynamics_comparison(result) -> bool:
    """Whether an analysis is dynamic with its static analyses beside it (so the static vs dynamic figure is drawn).

    Parameters
    ----------
    result
        A [`TrialAnalysis`][limbmodel.pipeline.TrialAnalysis].

    Returns
    -------
    bool
        True when ``result.rates`` is set and ``static_three``, ``static_multi`` are not empty.
    """
    return result.rates is not None and bool(result.static_three) and bool(result.static_multi)


def _dynamics_figures(result, k_ref: float) -> dict[str, Callable[[], Figure]]:
    """The static vs dynamic comparison at load scale ``k_ref`` (:data:`DYNAMICS_FIGURE_FILES`)."""
    km = k_ref if k_ref in result.multi else reference_scale(result.multi)
    build = lambda: plot_static_vs_dynamic(  # noqa: E731
        result.static_three[k_ref], result.three[k_ref], result.static_multi[km], result.multi[km]
    )
    return dict.fromkeys(DYNAMICS_FIGURE_FILES, build)


def figure_png(fig: Figure, dpi: int = DPI) -> bytes:
    """The figure rendered as PNG bytes.

    Parameters
    ----------
    fig
        The figure.
    dpi
        Resolution, dots per inch.

    Returns
    -------
    bytes
        The PNG file's content.
    """
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = DPI) -> None:
    """Write the figure as a PNG, atomically (a temporary file in the same directory, then os.replace).

    Parameters
    ----------
    fig
        The figure.
    path
        The PNG file to write.
    dpi
        Resolution, dots per inch.
    """
    atomic_write_bytes(path, figure_png(fig, dpi))


MUSCLE_FIGURE_FILES: tuple[str, ...] = ("muscle_activations.png",)
"""The muscle-driven analysis's figure, written when the analysis ran (``analyze --muscles``)."""
MUSCLES_LABELLED = 8
"""The muscle activation figure labels this many muscles, those of largest peak activation."""


def plot_activations(result, title: str = "") -> Figure:
    """Each muscle's activation over time (one line each; the :data:`MUSCLES_LABELLED` largest peaks labelled),
    from a :class:`~limbmodel.muscles.results.MuscleDrivenResult`; frames without a result shaded."""
    fig = _figure((8.0, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    t, a = result.t_s, result.activations
    with np.errstate(all="ignore"):
        peaks = np.nan_to_num(np.nanmax(np.where(np.isfinite(a), a, -np.inf), axis=0, initial=-np.inf), neginf=-1.0)
    order = np.argsort(-peaks)
    labelled = set(order[:MUSCLES_LABELLED].tolist())
    for i in order[::-1]:
        if i in labelled:
            ax.plot(t, a[:, i], lw=1.6, label=f"{result.muscle_names[i]} (peak {peaks[i]:.2f})")
        else:
            ax.plot(t, a[:, i], lw=0.8, color="0.7")
    invalid = ~np.isfinite(a).all(axis=1)
    if invalid.any():
        shade_frames(ax, t, invalid, FAILED_COLOR, "no result")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("activation a = F / F_max")
    ax.set_ylim(bottom=0.0)
    ax.set_title(title or f"Muscle activations, static optimization (k = {result.load_scale:g}); grey: the others")
    ax.legend(fontsize=SMALL_FONT_SIZE, ncol=2, loc="upper right")
    _style(ax)
    return fig
