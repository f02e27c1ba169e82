"""Shared, session-scoped fixtures: the model, the bundled demo trial, its motion and the reference."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import limbmodel
from limbmodel.model.limb import load
from limbmodel.physics.kinematics import solve_displacement

# Python subprocesses started by the tests (``python -c``, ``python -m limbmodel``) must run the installed
# package too: without this, the current directory (the source checkout, which has no compiled kernel)
# would come first on their sys.path (Python >= 3.11).
os.environ["PYTHONSAFEPATH"] = "1"

DATA = Path(limbmodel.__file__).parent / "data"
DEMO_TRIAL = DATA / "paper_like_trial.csv"
REFERENCE_DIR = DATA / "paper_like_reference"


def _read_csv(path: Path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")


@pytest.fixture(scope="session")
def limb():
    """The paper's limb, r1z = 0. Shared: do not mutate it (use a fresh ``load()`` instead)."""
    return load()


@pytest.fixture(scope="session")
def demo_trial():
    """The bundled demo trial in SI: ``t_s`` (N,), ``inputs`` (N, 3) = [r1x m, r1y m, theta11 rad],
    ``Fd_N`` (N, 3) in frame 0, ``Td7_Nm`` (N, 3) in frame 7."""
    d = _read_csv(DEMO_TRIAL)
    return SimpleNamespace(
        t_s=np.asarray(d["t_s"], float),
        inputs=np.column_stack([d["r1x_mm"] * 1e-3, d["r1y_mm"] * 1e-3, np.deg2rad(d["theta11_deg"])]),
        Fd_N=np.column_stack([d["Fdx_N"], d["Fdy_N"], d["Fdz_N"]]),
        Td7_Nm=np.column_stack([d["Tdx_Nm"], d["Tdy_Nm"], d["Tdz_Nm"]]),
    )


@pytest.fixture(scope="session")
def demo_motion(limb, demo_trial):
    """Displacement analysis of the demo trial with the default inputs (r1x, r1y, theta11)."""
    return solve_displacement(limb, demo_trial.inputs, demo_trial.t_s)


@pytest.fixture(scope="session")
def reference():
    """The independent reference results: {'displacement', 'forces_three_actuator',
    'forces_multi_actuator'} -> numpy structured arrays (columns by name, paper units)."""
    return {p.stem: _read_csv(p) for p in sorted(REFERENCE_DIR.glob("*.csv"))}
