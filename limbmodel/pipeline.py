"""The whole pipeline for one trial: displacement, then both force analyses."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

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


@dataclass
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
