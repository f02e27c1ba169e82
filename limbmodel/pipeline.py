"""The whole pipeline for one trial: displacement, then both force analyses."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from limbmodel.errors import InvalidParameterError
from limbmodel.io.trial import Trial
from limbmodel.model.limb import LimbModel, load
from limbmodel.model.params import PAPER, LimbParameters
from limbmodel.names import DEFAULT_ACTUATORS, DEFAULT_SINGULAR_COND
from limbmodel.physics.kinematics import Motion, SolverSettings, solve_displacement, validate_coordinate_set
from limbmodel.physics.results import MultiActuatorResult, ThreeActuatorResult
from limbmodel.physics.sharing import SharingWeights, bounds_arrays, multi_actuator
from limbmodel.physics.statics import check_load_scale, check_singular_cond, three_actuator
from limbmodel.status import Status

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total), called once per frame of each stage."""


@dataclass(repr=False)
class TrialAnalysis:
    """Displacement and force analyses of one trial; ``three``/``multi`` are keyed by load scale k."""

    trial: Trial
    motion: Motion
    three: dict[float, ThreeActuatorResult] = field(default_factory=dict)
    multi: dict[float, MultiActuatorResult] = field(default_factory=dict)

    def failed_frames(self, singular_is_failure: bool = True) -> int:
        """Number of frames with no valid result in some analysis ('singular' counted as failed or not)."""
        bad = ~self.motion.ok
        for r in self.three.values():
            s = r.status != Status.OK
            if not singular_is_failure:
                s &= r.status != Status.SINGULAR
            bad |= s
        for r in self.multi.values():
            bad |= r.status != Status.OK
        return int(bad.sum())

    def __repr__(self) -> str:
        lines = [
            f"TrialAnalysis({self.trial!r}, k = {', '.join(f'{k:g}' for k in self.three)})",
            f"  motion: {self.motion!r}",
        ]
        lines += [f"  three[{k:g}]: {r!r}" for k, r in self.three.items()]
        lines += [f"  multi[{k:g}]: {r!r}" for k, r in self.multi.items()]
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
        return pd.concat([p.to_dataframe() for p in parts.values()], axis=1, keys=list(parts))


def check_options(
    actuators: Sequence[str],
    load_scales: Sequence[float],
    bounds: Mapping[str, tuple[float, float]] | None,
    singular_cond: float = DEFAULT_SINGULAR_COND,
) -> tuple[str, str, str]:
    """Reject bad analysis options before any work is done; return the actuators as a tuple.

    Load scales must be finite, >= 0 and distinct (each one keys its results).
    """
    for k in load_scales:
        check_load_scale(k)
    if len(set(load_scales)) != len(load_scales):
        raise InvalidParameterError(f"load scales must be distinct, got {', '.join(f'{k:g}' for k in load_scales)}")
    check_singular_cond(singular_cond)
    bounds_arrays(bounds)
    return validate_coordinate_set(actuators, "actuators")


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
) -> TrialAnalysis:
    """Run the displacement analysis, then the three- and multi-actuator analyses at each load scale.

    A given ``limb`` is not changed: the analyses run on a copy at the trial's r1z.
    """
    actuators = check_options(actuators, load_scales, bounds, singular_cond)
    limb = (limb or load(params)).at_r1z(trial.r1z_m)

    def stage(name: str):
        return None if progress is None else (lambda k, n: progress(name, k, n))

    motion = solve_displacement(limb, trial.inputs, trial.t_s, settings=settings, progress=stage("displacement"))
    out = TrialAnalysis(trial, motion)
    for k in load_scales:
        out.three[k] = three_actuator(
            limb, motion, trial.Fd_N, trial.Td7_Nm, actuators, k, singular_cond,
            progress=stage(f"three-actuator k={k:g}"),
        )  # fmt: skip
        out.multi[k] = multi_actuator(
            limb, motion, trial.Fd_N, trial.Td7_Nm, weights, k, bounds, progress=stage(f"multi-actuator k={k:g}")
        )
    return out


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

    names = files.planned_files(list(result.three))
    if figures or report:
        from limbmodel.report.markdown import planned_report_files, write_figures_and_report

        names += planned_report_files(list(result.three), with_report=report)
    with files.ResultSet(out_dir, names, overwrite) as result_set:
        files.write_results(result, result_set.stage)
        if figures or report:
            write_figures_and_report(result, result_set.stage, with_report=report)
        return result_set.commit()
