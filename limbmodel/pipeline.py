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
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from limbmodel.errors import InvalidParameterError
from limbmodel.io.trial import DEFAULT_R1Z_TOLERANCE_M, Trial
from limbmodel.model.limb import LimbModel, load
from limbmodel.model.params import PAPER, LimbParameters
from limbmodel.names import COORDINATES, DEFAULT_ACTUATORS, DEFAULT_SINGULAR_COND
from limbmodel.physics.damping import DampingCoefficients, damping_torque
from limbmodel.physics.kinematics import (
    Motion,
    SolverSettings,
    check_determines,
    solve_displacement,
    validate_coordinate_set,
)
from limbmodel.physics.rates import Rates, solve_rates
from limbmodel.physics.results import MultiActuatorResult, ThreeActuatorResult
from limbmodel.physics.sharing import MultiActuatorRun, SharingWeights, bounds_arrays
from limbmodel.physics.statics import (
    ThreeActuatorRun,
    check_load_scale,
    check_singular_cond,
    frame_chunks,
)
from limbmodel.signal import ConditioningOptions, ConditioningRecord, condition
from limbmodel.signal.spikes import DEFAULT_SPIKE_THRESHOLD
from limbmodel.status import VALID_STATUSES, Status

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total), called as each stage advances: with done = 0 as it starts, every 256 frames of the
displacement, after each chunk of 2048 frames of the force analyses, and at the end of each."""


@dataclass(repr=False)
class TrialAnalysis:
    """Displacement and force analyses of one trial, from `analyze`.

    Attributes
    ----------
    trial
        The trial analysed.
    motion
        The displacement analysis.
    three, multi
        Load scale k -> the three-actuator and the multi-actuator analysis.
    rates
        The closed-loop velocities and accelerations of a dynamic analysis (None: static, and ``three``/``multi``
        are quasi-static).
    damping
        The dynamic analysis's viscous coefficients (None: frictionless).
    static_three, static_multi
        The quasi-static analyses of the same trial, kept beside dynamic ones when asked for (``compare_static``),
        else empty.
    params
        The subject analysed (report.md names it).
    weights
        The load-sharing QP's weights (s1 in m, w1…w5).
    bounds
        The QP's bounds, variable name -> (low, high) in SI; empty: unbounded.
    conditioning
        The record of what [`condition`][limbmodel.signal.condition] did to the trial given (None: not
        conditioned); ``trial`` is then the conditioned trial the analyses ran on.
    muscles
        Load scale k -> the muscle-driven analysis (empty unless asked for).
    """

    trial: Trial
    motion: Motion
    three: dict[float, ThreeActuatorResult] = field(default_factory=dict)
    multi: dict[float, MultiActuatorResult] = field(default_factory=dict)
    rates: Rates | None = None
    damping: DampingCoefficients | None = None
    static_three: dict[float, ThreeActuatorResult] = field(default_factory=dict)
    static_multi: dict[float, MultiActuatorResult] = field(default_factory=dict)
    params: LimbParameters = PAPER
    weights: SharingWeights = field(default_factory=SharingWeights)
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    conditioning: ConditioningRecord | None = None
    muscles: dict = field(default_factory=dict)
    """The muscle-driven analyses (:class:`~limbmodel.muscles.results.MuscleDrivenResult`) by load scale, if asked."""

    @property
    def dynamic(self) -> bool:
        """Whether ``three`` and ``multi`` include the bones' inertia."""
        return self.rates is not None

    def failed_frames(self, singular_is_failure: bool = True) -> int:
        """Number of frames with no valid result in some analysis ('singular' counted as failed or not)."""
        valid = [str(s) for s in VALID_STATUSES]  # 'interpolated' frames hold numbers
        bad = ~np.isin(self.motion.status, valid)
        if self.rates is not None:
            bad |= ~np.isin(self.rates.status, valid)
        for r in self.three.values():
            s = ~np.isin(r.status, valid)
            if not singular_is_failure:
                s &= r.status != Status.SINGULAR
            bad |= s
        for r in self.multi.values():
            bad |= ~np.isin(r.status, valid)
        for r in self.muscles.values():  # a reserve-dominated frame has valid numbers, flagged
            bad |= ~np.isin(r.status, [*valid, str(Status.RESERVE_DOMINATED)])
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
        are the files' (deg, mm, N, N·m). A dynamic analysis also has ``velocities`` and ``accelerations``
        (deg or mm per s and per s², as velocities.csv and accelerations.csv).
        """
        from limbmodel.io.dataframes import columns_to_dataframe, import_pandas
        from limbmodel.io.files import planned_files
        from limbmodel.io.writers import rates_columns

        pd = import_pandas()
        frames = {"displacement": self.motion.to_dataframe()}
        if self.rates is not None:
            frames |= {name: columns_to_dataframe(rates_columns(self.rates, order))
                       for order, name in ((1, "velocities"), (2, "accelerations"))}  # fmt: skip
        frames |= {planned_files([k])[1].removesuffix(".csv"): r.to_dataframe() for k, r in self.three.items()}
        frames |= {planned_files([k])[2].removesuffix(".csv"): r.to_dataframe() for k, r in self.multi.items()}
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

    ``damping`` belongs to the dynamic analysis and needs ``dynamics``; ``lowpass_hz`` (Hz, 'auto' or
    None) applies to every analysis and is checked against the trial's Nyquist frequency when the trial
    is conditioned, before the displacement. Load scales must be finite, >= 0 and distinct (each one keys
    its results).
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
    """Reject damping without ``dynamics`` and a bad low-pass cut-off; return the damping as coefficients."""
    coefficients = None if damping is None else _as_damping(damping)
    if not dynamics and coefficients is not None:
        raise InvalidParameterError(
            "damping applies to the dynamic analysis only (joint rates are zero in statics); "
            "pass dynamics=True (command line: add --dynamics to --damping) or leave it out"
        )
    ConditioningOptions(lowpass_hz=lowpass_hz)  # its checks: a number > 0, 'auto' or None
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
    lowpass_hz: float | str | None = None,
    damping: DampingCoefficients | Mapping[str, float] | None = None,
    compare_static: bool = False,
    lowpass_loads_hz: float | str | None = None,
    spikes: bool = True,
    spike_threshold: float = DEFAULT_SPIKE_THRESHOLD,
    fill_gaps: int = 0,
    r1z_tolerance_m: float = DEFAULT_R1Z_TOLERANCE_M,
    muscles=None,
) -> TrialAnalysis:
    """Condition the trial, run the displacement analysis, then the three- and multi-actuator analyses at each
    load scale.

    A given ``limb`` is not changed: the analyses run on a copy at the trial's r1z (its median).

    The trial is first conditioned (:func:`limbmodel.signal.condition`, docs/conditioning.md): r1z's spread
    checked against ``r1z_tolerance_m``, missing values and (``spikes``, threshold ``spike_threshold``) spikes
    flagged, runs of up to ``fill_gaps`` of them bridged, and the inputs and loads low-passed at
    ``lowpass_hz`` (Hz, ``'auto'``: residual analysis, None: off; ``lowpass_loads_hz`` another cut-off for
    the loads). A frame flagged in its inputs is left out of the displacement (the continuation steps over
    it) and has that status and NaN numbers in every result; a frame flagged in its loads, in the force
    results. Bridged frames hold numbers, with the status 'interpolated'.

    Parameters
    ----------
    trial
        The trial (SI arrays), e.g. from [`read_trial`][limbmodel.io.trial.read_trial].
    actuators
        The 3 actuated coordinates of the three-actuator analysis, a tuple or one comma-separated string
        (default θ1, θ2, θ3).
    load_scales
        Factors k ≥ 0 on the robot load F_d, T_d (not on gravity); each is analysed.
    weights
        The load-sharing QP's weights (default: the paper's, s1 = 0.01 m, w1…w5 = 1).
    bounds
        QP variable name -> (low, high), SI (N, N·m), e.g. ``{"T32x_Nm": (-5.0, 5.0)}``; None: unbounded.
    singular_cond
        Threshold on the three-actuator singularity measure ``cond`` (dimensionless).
    params
        The subject's geometry (m) and masses (kg); default the paper's.
    settings
        The displacement solver's settings (default [`SolverSettings()`][limbmodel.physics.kinematics.SolverSettings]).
    limb
        A model to analyse instead of ``load(params)``.
    progress
        ``progress(stage, done, total)``, called as each stage advances.
    dynamics
        Make both force analyses Newton–Euler's along the measured motion, with the rates of
        [`solve_rates`][limbmodel.physics.rates.solve_rates], from the conditioned inputs (not filtered a second
        time); frames whose rates are not ``ok`` (e.g. ``short_run``, or a flagged frame: a gap) keep that status
        in the force results, with NaN numbers.
    lowpass_hz
        Cut-off (Hz) of the zero-lag low-pass of the inputs and the loads, ``'auto'`` (residual analysis) or
        None (off); docs/conditioning.md.
    damping
        Coordinate -> viscous coefficient b ≥ 0 (N·m·s/rad, or N·s/m for hD, r1x, r1y); needs ``dynamics``. It makes
        the three-actuator frictionless conditions read "generalized force along the axis = −b q̇"; the
        multi-actuator analysis solves for the joints' total wrenches, damper included, so damping does not
        enter it.
    compare_static
        With ``dynamics``, also run the quasi-static analyses into ``static_three``/``static_multi``.
    lowpass_loads_hz
        Another cut-off (Hz, or ``'auto'``) for the loads; None: that of the inputs.
    spikes, spike_threshold
        Run the Hampel spike test, and its threshold (multiples of the robust standard deviation).
    fill_gaps
        Bridge runs of up to this many missing or spiked samples by cubic interpolation (status ``interpolated``).
    r1z_tolerance_m
        The largest spread of r1z over the trial accepted, m; its median is used.
    muscles
        A [`MuscleSet`][limbmodel.muscles.muscleset.MuscleSet], the path of a muscle set file, or ``"default"``:
        also run the muscle-driven analysis at each load scale into ``muscles`` (dynamic with ``dynamics``).

    Returns
    -------
    TrialAnalysis
        The motion and, per load scale, both force analyses (and the rates of a dynamic analysis).

    Raises
    ------
    LimbModelError
        A subclass naming the bad option (unknown coordinate, bad load scale, bound or weight, ...).
    """
    actuators = check_options(actuators, load_scales, bounds, singular_cond)
    coefficients = check_dynamics_options(dynamics, lowpass_hz, damping)
    options = ConditioningOptions(lowpass_hz, lowpass_loads_hz, spikes, spike_threshold, fill_gaps, r1z_tolerance_m)
    trial, record = condition(trial, options)
    limb = (limb or load(params)).at_r1z(record.r1z_m)
    if trial.input_values is not None:  # other inputs than the robot's: do they determine the mechanism?
        check_determines(limb, trial.input_names)

    def stage(name: str):
        if progress is None:
            return None
        progress(name, 0, len(trial))  # the stage starts now (the CLI times each stage from here)
        return lambda k, n: progress(name, k, n)

    motion = _displacement(limb, trial, record, settings, stage("displacement"))
    loads = _with_flags(motion, record.load_status)  # a frame whose load is flagged has no forces
    out = TrialAnalysis(trial, motion, conditioning=record, params=limb.params, weights=weights or SharingWeights(),
                        bounds=dict(bounds or {}))  # fmt: skip
    if not dynamics or compare_static:
        static = _force_analyses(limb, trial, loads, actuators, load_scales, weights, bounds, singular_cond, stage)
        out.three, out.multi = static
        if dynamics:
            out.static_three, out.static_multi = static
    if not dynamics:
        out.muscles = _muscle_analyses(limb, trial, loads, muscles, load_scales, stage)
    else:
        rates = solve_rates(limb, motion)  # the inputs are filtered already (if asked): not a second time
        cutoff = record.cutoff_hz[trial.input_names[0]]
        rates = dataclasses.replace(rates, lowpass_hz=cutoff)
        moving = _with_flags(dataclasses.replace(motion, status=rates.status), record.load_status)
        friction = damping_torque(limb, coefficients, rates.velocity) if coefficients else None
        out.rates, out.damping = rates, coefficients
        out.three, out.multi = _force_analyses(
            limb, trial, moving, actuators, load_scales, weights, bounds, singular_cond, stage,
            rates=rates, generalized_forces=friction, label="dynamic ",
        )  # fmt: skip
        out.muscles = _muscle_analyses(limb, trial, moving, muscles, load_scales, stage, rates)
    _mark_interpolated(out, record)
    return out


def _displacement(
    limb: LimbModel, trial: Trial, record: ConditioningRecord, settings: SolverSettings | None, progress
) -> Motion:
    """The displacement of the frames whose inputs hold numbers, solved in one call (the continuation steps
    over the others), scattered back: flagged frames have NaN numbers and their conditioning status."""
    valid = record.input_valid
    locked = trial.input_names  # the robot's r1x, r1y, theta11, or the 3 coordinates the trial carries
    if valid.all():
        return solve_displacement(limb, trial.inputs, trial.t_s, locked, settings=settings, progress=progress)
    n = len(trial)
    if not valid.any():
        q = np.full((n, limb.nq), np.nan)
        nan = np.full(n, np.nan)
        return Motion(trial.t_s, q, nan, record.input_status.astype(str), np.zeros(n, dtype=int), locked,
                      limb.r1z_m, {c: limb.index(c) for c in COORDINATES}, nan.copy())  # fmt: skip
    part = solve_displacement(limb, trial.inputs[valid], trial.t_s[valid], locked, settings=settings,
                              progress=progress)  # fmt: skip

    def scatter(values: np.ndarray, fill: float | int) -> np.ndarray:
        full = np.full((n, *values.shape[1:]), fill, dtype=values.dtype)
        full[valid] = values
        return full

    status = record.input_status.astype(object)
    status[valid] = part.status
    return dataclasses.replace(
        part, t_s=np.asarray(trial.t_s, float), q=scatter(part.q, np.nan),
        closure_residual=scatter(part.closure_residual, np.nan), status=status.astype(str),
        iterations=scatter(part.iterations, 0), closure_cond=scatter(part.closure_cond, np.nan),
    )  # fmt: skip


def _with_flags(motion: Motion, flags: np.ndarray) -> Motion:
    """``motion`` with the flagged frames' status (input_spike, missing_input) where it is 'ok'."""
    hit = motion.ok & np.isin(flags, (Status.INPUT_SPIKE.value, Status.MISSING_INPUT.value))
    if not hit.any():
        return motion
    status = np.asarray(motion.status, dtype=object).copy()
    status[hit] = flags[hit]
    return dataclasses.replace(motion, status=status.astype(str))


def _mark_interpolated(out: TrialAnalysis, record: ConditioningRecord) -> None:
    """Give the bridged frames the status 'interpolated' where their analysis is 'ok': the inputs' in every
    result, the loads' in the force results."""
    inputs = record.input_status == Status.INTERPOLATED.value
    either = inputs | (record.load_status == Status.INTERPOLATED.value)
    if not either.any():
        return

    def mark(result, frames: np.ndarray):
        status = np.asarray(result.status, dtype=object).copy()
        status[frames & result.ok] = Status.INTERPOLATED.value
        return dataclasses.replace(result, status=status.astype(str))

    out.motion = mark(out.motion, inputs)
    if out.rates is not None:
        out.rates = mark(out.rates, inputs)
    for results in (out.three, out.multi, out.static_three, out.static_multi):
        for k, r in results.items():
            results[k] = mark(r, either)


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

    The set is staged beside ``out_dir`` and swapped in whole ([`ResultSet`][limbmodel.io.files.ResultSet]): on any
    error ``out_dir`` is left as it was. Other files in ``out_dir`` are kept.

    Parameters
    ----------
    result
        The analysis, from [`analyze`][limbmodel.pipeline.analyze].
    out_dir
        The output directory (created if missing).
    overwrite
        Replace result files already there (else [`ResultsExistError`][limbmodel.errors.ResultsExistError]).
    figures
        Also write the PNG figures.
    report
        Also write report.md, with the figures.

    Returns
    -------
    list of pathlib.Path
        The files written: the CSVs (``displacement.csv``, ``forces_three_actuator{_kK}.csv``,
        ``forces_multi_actuator{_kK}.csv``, the rates' files of a dynamic analysis) and any figures and report.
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
