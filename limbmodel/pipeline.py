"""The whole pipeline for one trial: displacement, then both force analyses.

With ``dynamics=True`` the force analyses are Newton–Euler's along the measured motion: the
closed-loop rates q̇, q̈ come from :func:`~limbmodel.physics.rates.solve_rates` (not-a-knot
splines of the locked inputs, optionally low-passed), and each bone's inertial wrench enters
both analyses. Optional viscous damping −b q̇ (:mod:`limbmodel.physics.damping`) replaces the
zero of the three-actuator frictionless conditions. The multi-actuator analysis actuates every
direction and its unknowns are the joints' total wrenches, so a damper inside a joint is part
of that joint's wrench and adds no equation: damping does not change its results.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from limbmodel.errors import InvalidParameterError
from limbmodel.io.trial import Trial
from limbmodel.model.limb import LimbModel, load
from limbmodel.model.params import PAPER, LimbParameters
from limbmodel.names import DEFAULT_ACTUATORS, DEFAULT_SINGULAR_COND
from limbmodel.physics.damping import DampingCoefficients, damping_torque
from limbmodel.physics.kinematics import Motion, SolverSettings, solve_displacement, validate_coordinate_set
from limbmodel.physics.rates import Rates, solve_rates
from limbmodel.physics.results import MultiActuatorResult, ThreeActuatorResult
from limbmodel.physics.sharing import MultiActuatorRun, SharingWeights, bounds_arrays
from limbmodel.physics.statics import (
    ThreeActuatorRun,
    check_load_scale,
    check_singular_cond,
    frame_chunks,
)
from limbmodel.status import Status

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total), called as each stage advances: every 256 frames of the displacement, after each
chunk of 2048 frames of the force analyses, and at the end of each."""


@dataclass(repr=False)
class TrialAnalysis:
    """Displacement and force analyses of one trial; ``three``/``multi`` are keyed by load scale k.

    ``rates`` holds the closed-loop velocities and accelerations of a dynamic analysis (None:
    static, and ``three``/``multi`` are quasi-static); ``damping`` its viscous coefficients
    (None: frictionless). ``static_three``/``static_multi`` are the quasi-static analyses of
    the same trial, kept beside dynamic ones when asked for (``compare_static``), else empty.
    """

    trial: Trial
    motion: Motion
    three: dict[float, ThreeActuatorResult] = field(default_factory=dict)
    multi: dict[float, MultiActuatorResult] = field(default_factory=dict)
    rates: Rates | None = None
    damping: DampingCoefficients | None = None
    static_three: dict[float, ThreeActuatorResult] = field(default_factory=dict)
    static_multi: dict[float, MultiActuatorResult] = field(default_factory=dict)
    muscles: dict = field(default_factory=dict)
    """The muscle-driven analyses (:class:`~limbmodel.muscles.results.MuscleDrivenResult`) by load scale, if asked."""

    @property
    def dynamic(self) -> bool:
        """Whether ``three`` and ``multi`` include the bones' inertia."""
        return self.rates is not None

    def failed_frames(self, singular_is_failure: bool = True) -> int:
        """Number of frames with no valid result in some analysis ('singular' counted as failed or not)."""
        bad = ~self.motion.ok
        if self.rates is not None:
            bad |= ~self.rates.ok
        for r in self.three.values():
            s = r.status != Status.OK
            if not singular_is_failure:
                s &= r.status != Status.SINGULAR
            bad |= s
        for r in self.multi.values():
            bad |= r.status != Status.OK
        for r in self.muscles.values():  # a reserve-dominated frame has valid numbers, flagged
            bad |= (r.status != Status.OK) & (r.status != Status.RESERVE_DOMINATED)
        return int(bad.sum())

    def __repr__(self) -> str:
        lines = [
            f"TrialAnalysis({self.trial!r}, k = {', '.join(f'{k:g}' for k in self.three)})",
            f"  motion: {self.motion!r}",
        ]
        lines += [f"  three[{k:g}]: {r!r}" for k, r in self.three.items()]
        lines += [f"  multi[{k:g}]: {r!r}" for k, r in self.multi.items()]
        lines += [f"  muscles[{k:g}]: {r!r}" for k, r in self.muscles.items()]
        return "\n".join(lines)

    def to_dataframe(self):
        """Every result file's columns in one pandas DataFrame with two column levels: (file, column).

        The file level is the CSV name without ``.csv`` (``displacement``, ``forces_three_actuator``,
        ``forces_multi_actuator_k1.5``...), so ``df["displacement"]`` equals ``motion.to_dataframe()``; units
        are the files' (deg, mm, N, N·m).
        """
        from limbmodel.io.dataframes import import_pandas
        from limbmodel.io.files import planned_files

        pd = import_pandas()
        parts = {"displacement": self.motion}
        parts |= {planned_files([k])[1].removesuffix(".csv"): r for k, r in self.three.items()}
        parts |= {planned_files([k])[2].removesuffix(".csv"): r for k, r in self.multi.items()}
        frames = {name: p.to_dataframe() for name, p in parts.items()}
        for k, r in self.muscles.items():  # muscles.csv and forces_muscle_driven.csv of each load scale
            muscles_csv, contact_csv = planned_files([k], muscles=True)[-2:]
            frames[muscles_csv.removesuffix(".csv")] = r.to_dataframe()
            frames[contact_csv.removesuffix(".csv")] = r.wrenches_dataframe()
        return pd.concat(list(frames.values()), axis=1, keys=list(frames))


def check_options(
    actuators: Sequence[str],
    load_scales: Sequence[float],
    bounds: Mapping[str, tuple[float, float]] | None,
    singular_cond: float = DEFAULT_SINGULAR_COND,
    dynamics: bool = False,
    lowpass_hz: float | None = None,
    damping: DampingCoefficients | Mapping[str, float] | None = None,
) -> tuple[str, str, str]:
    """Reject bad analysis options before any work is done; return the actuators as a tuple.

    ``lowpass_hz`` and ``damping`` belong to the dynamic analysis and need ``dynamics``; the
    cut-off is checked against the trial's Nyquist frequency later, in :func:`solve_rates`.
    Load scales must be finite, >= 0 and distinct (each one keys its results).
    """
    for k in load_scales:
        check_load_scale(k)
    if len(set(load_scales)) != len(load_scales):
        raise InvalidParameterError(f"load scales must be distinct, got {', '.join(f'{k:g}' for k in load_scales)}")
    check_singular_cond(singular_cond)
    bounds_arrays(bounds)
    check_dynamics_options(dynamics, lowpass_hz, damping)
    return validate_coordinate_set(actuators, "actuators")


def check_dynamics_options(
    dynamics: bool, lowpass_hz: float | None, damping: DampingCoefficients | Mapping[str, float] | None
) -> DampingCoefficients | None:
    """Reject a low-pass cut-off or damping without ``dynamics``; return the damping as coefficients."""
    coefficients = None if damping is None else _as_damping(damping)
    if not dynamics:
        for given, what, flag in ((lowpass_hz is not None, "a low-pass cut-off", "--lowpass-hz"),
                                  (coefficients is not None, "damping", "--damping")):  # fmt: skip
            if given:
                raise InvalidParameterError(
                    f"{what} applies to the dynamic analysis only (joint rates are zero in statics); "
                    f"pass dynamics=True (command line: add --dynamics to {flag}) or leave it out"
                )
    if lowpass_hz is not None:
        try:
            cutoff = float(lowpass_hz)
        except (TypeError, ValueError):
            cutoff = math.nan
        if not (math.isfinite(cutoff) and cutoff > 0):
            raise InvalidParameterError(f"lowpass_hz must be a cut-off frequency in Hz > 0, got {lowpass_hz!r}")
    return coefficients


def _as_damping(damping: DampingCoefficients | Mapping[str, float] | str) -> DampingCoefficients:
    if isinstance(damping, DampingCoefficients):
        return damping
    if isinstance(damping, str):
        return DampingCoefficients.parse(damping)
    return DampingCoefficients(damping)


def analyze(
    trial: Trial,
    actuators: Sequence[str] = DEFAULT_ACTUATORS,
    load_scales: Sequence[float] = (1.0,),
    weights: SharingWeights | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    singular_cond: float = DEFAULT_SINGULAR_COND,
    params: LimbParameters = PAPER,
    settings: SolverSettings | None = None,
    limb: LimbModel | None = None,
    progress: Progress | None = None,
    dynamics: bool = False,
    lowpass_hz: float | None = None,
    damping: DampingCoefficients | Mapping[str, float] | None = None,
    compare_static: bool = False,
    muscles=None,
) -> TrialAnalysis:
    """Run the displacement analysis, then the three- and multi-actuator analyses at each load scale.

    A given ``limb`` is not changed: the analyses run on a copy at the trial's r1z.

    ``dynamics`` makes both force analyses Newton–Euler's with the rates of
    :func:`~limbmodel.physics.rates.solve_rates` (``lowpass_hz``: optional zero-lag low-pass of
    the inputs, Hz); frames whose rates are not 'ok' (e.g. 'short_run') keep that status in the
    force results, with NaN numbers. ``damping`` (coordinate -> b ≥ 0, N·m·s/rad or N·s/m for
    hD, r1x, r1y; needs ``dynamics``) makes the three-actuator frictionless conditions read
    "generalized force along the axis = −b q̇"; the multi-actuator analysis solves for the
    joints' total wrenches, damper included, so damping does not enter it. ``compare_static``
    also runs the quasi-static analyses into ``static_three``/``static_multi``. ``muscles`` (a
    :class:`~limbmodel.muscles.muscleset.MuscleSet`, the path of a muscle set file, or ``"default"``) also runs
    the muscle-driven analysis at each load scale into ``muscles`` (dynamic with ``dynamics``).
    """
    actuators = check_options(actuators, load_scales, bounds, singular_cond)
    coefficients = check_dynamics_options(dynamics, lowpass_hz, damping)
    limb = (limb or load(params)).at_r1z(trial.r1z_m)

    def stage(name: str):
        return None if progress is None else (lambda k, n: progress(name, k, n))

    motion = solve_displacement(limb, trial.inputs, trial.t_s, settings=settings, progress=stage("displacement"))
    out = TrialAnalysis(trial, motion)
    if not dynamics or compare_static:
        static = _force_analyses(limb, trial, motion, actuators, load_scales, weights, bounds, singular_cond, stage)
        out.three, out.multi = static
        if dynamics:
            out.static_three, out.static_multi = static
    if not dynamics:
        out.muscles = _muscle_analyses(limb, trial, motion, muscles, load_scales, stage)
        return out
    rates = solve_rates(limb, motion, lowpass_hz)
    moving = dataclasses.replace(motion, status=rates.status)  # the motion's statuses, or 'short_run'/'non_finite'
    friction = damping_torque(limb, coefficients, rates.velocity) if coefficients else None
    out.rates, out.damping = rates, coefficients
    out.three, out.multi = _force_analyses(
        limb, trial, moving, actuators, load_scales, weights, bounds, singular_cond, stage,
        rates=rates, generalized_forces=friction, label="dynamic ",
    )  # fmt: skip
    out.muscles = _muscle_analyses(limb, trial, moving, muscles, load_scales, stage, rates)
    return out


def _muscle_analyses(limb, trial, motion, muscles, load_scales, stage, rates=None) -> dict:
    """The muscle-driven analysis at each load scale (none without ``muscles``), with ``rates`` dynamic."""
    if muscles is None:
        return {}
    from limbmodel.muscles.analysis import muscle_driven

    v = None if rates is None else rates.velocity
    a = None if rates is None else rates.acceleration
    return {
        k: muscle_driven(limb, motion, trial.Fd_N, trial.Td7_Nm, muscles, k, v, a, progress=stage(f"muscles k={k:g}"))
        for k in load_scales
    }


def _force_analyses(
    limb: LimbModel,
    trial: Trial,
    motion: Motion,
    actuators: tuple[str, str, str],
    load_scales: Sequence[float],
    weights: SharingWeights | None,
    bounds: Mapping[str, tuple[float, float]] | None,
    singular_cond: float,
    stage: Callable[[str], Callable[[int, int], None] | None],
    rates: Rates | None = None,
    generalized_forces=None,
    label: str = "",
) -> tuple[dict[float, ThreeActuatorResult], dict[float, MultiActuatorResult]]:
    """Both force analyses at each load scale; with ``rates``, Newton–Euler's along them.

    The two analyses share each chunk's cut tree (one Pinocchio pass per frame and load scale).
    """
    v = None if rates is None else rates.velocity
    a = None if rates is None else rates.acceleration
    three, multi = {}, {}
    for k in load_scales:
        run3 = ThreeActuatorRun(
            limb, motion, trial.Fd_N, trial.Td7_Nm, actuators, k, singular_cond, v, a, generalized_forces
        )
        run_multi = MultiActuatorRun(limb, motion, trial.Fd_N, trial.Td7_Nm, weights, k, bounds, v, a)
        progress = stage(f"{label}three- and multi-actuator k={k:g}")
        for rows, chunk_progress in frame_chunks(len(motion), progress):
            tree = run3.cut_tree(rows, chunk_progress)
            run3.add(rows, tree)
            run_multi.add(rows, tree)
        three[k], multi[k] = run3.result(), run_multi.result()
    return three, multi


def write_results(
    result: TrialAnalysis,
    out_dir: str | os.PathLike[str],
    overwrite: bool = False,
    figures: bool = False,
    report: bool = False,
) -> list[Path]:
    """Write an analysis's result files into ``out_dir``, all or nothing, as ``limbmodel analyze`` does.

    The CSVs (``displacement.csv``, ``forces_three_actuator{_kK}.csv``, ``forces_multi_actuator{_kK}.csv``), with
    ``figures`` the PNG figures, with ``report`` report.md and the figures. The set is staged beside ``out_dir`` and
    swapped in whole (:class:`limbmodel.io.files.ResultSet`): on any error ``out_dir`` is left as it was. Existing
    result files are replaced only with ``overwrite`` (else :class:`~limbmodel.errors.ResultsExistError`); other
    files in ``out_dir`` are kept. Returns the paths written.
    """
    from limbmodel.io import files

    dynamics = result.rates is not None
    names = files.planned_files(list(result.three), dynamics=dynamics)
    if figures or report:
        from limbmodel.report.markdown import planned_report_files, write_figures_and_report
        from limbmodel.report.plots import has_dynamics_comparison

        comparison = has_dynamics_comparison(result)
        muscles = bool(getattr(result, "muscles", None))
        names += planned_report_files(list(result.three), with_report=report, dynamics=comparison, muscles=muscles)
    with files.ResultSet(out_dir, names, overwrite) as result_set:
        files.write_results(result, result_set.stage)
        if figures or report:
            write_figures_and_report(result, result_set.stage, with_report=report)
        return result_set.commit()
