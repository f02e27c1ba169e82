"""The bundled demo trial and its independent reference results, inside the package."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def demo_trial_path() -> Path:
    """The bundled paper-like demo trial (spec §6)."""
    return Path(str(resources.files("limbmodel").joinpath("data", "paper_like_trial.csv")))


def reference_dir() -> Path:
    """The independent implementation's results for the demo trial at k = 1 (three CSVs)."""
    return Path(str(resources.files("limbmodel").joinpath("data", "paper_like_reference")))
