"""The bundled demo trial and its independent reference results, inside the package."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def demo_trial_path() -> Path:
    """The bundled demo trial, ``limbmodel/data/paper_like_trial.csv``: synthetic (889 frames at 100 Hz).

    The paper's measured path was never published: this wrist path was produced by the model itself and the
    robot loads are analytic (docs/guide/trials.md says how).

    Returns
    -------
    pathlib.Path
        The file's path inside the installed package.
    """
    return Path(str(resources.files("limbmodel").joinpath("data", "paper_like_trial.csv")))

