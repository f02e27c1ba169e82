"""Compare limbmodel's results on the demo trial with the bundled independent reference.

Run: ``python benchmarks/compare_reference.py``. Prints the max abs difference of every
analysis against ``limbmodel/data/paper_like_reference/`` (an independent SciPy
implementation of docs/conventions.md), the closure residual, and, for the three-actuator
frames flagged singular (reported as NaN by limbmodel), the relative difference of the
raw solve there.
"""

from __future__ import annotations

from importlib import resources

import numpy as np

import limbmodel
from limbmodel.io.demo import demo_trial_path
from limbmodel.names import COORDINATES, MULTI_ACTUATOR_JOINTS, THREE_ACTUATOR_JOINTS
from limbmodel.physics.statics import ThreeActuatorSolver


def _reference(name: str) -> np.ndarray:
    path = resources.files("limbmodel").joinpath("data", "paper_like_reference", name)
    return np.genfromtxt(str(path), delimiter=",", names=True)


def _wrench_columns(joints) -> list[str]:
    return [f"{k}{j}{a}_{'N' if k == 'F' else 'Nm'}" for j in joints for k in "FT" for a in "xyz"]


def _ours(result, joints) -> np.ndarray:
    w = result.wrenches
    return np.column_stack([np.column_stack([w.force_N[j], w.torque_Nm[j]]) for j in joints])


def main() -> None:
    trial = limbmodel.read_trial(demo_trial_path())
    result = limbmodel.analyze(trial)
    motion, three, multi = result.motion, result.three[1.0], result.multi[1.0]

    ref = _reference("displacement.csv")
    d_deg = max(np.abs(np.rad2deg(motion[c]) - ref[f"{c}_deg"]).max() for c in COORDINATES[:12])
    d_mm = np.abs(motion["hD"] * 1e3 - ref["hD_mm"]).max()
    print(f"displacement: {int(motion.ok.sum())}/{len(motion)} frames ok; max |Δθ| = {d_deg:.2e} deg, "
          f"max |ΔhD| = {d_mm:.2e} mm; max closure residual {motion.closure_residual.max():.2e}")  # fmt: skip

    ref = _reference("forces_three_actuator.csv")
    cols = _wrench_columns(THREE_ACTUATOR_JOINTS)
    r = np.column_stack([ref[c] for c in cols])
    ok = three.status == "ok"
    diff = np.abs(_ours(three, THREE_ACTUATOR_JOINTS)[ok] - r[ok]).max()
    print(f"three-actuator: {int(ok.sum())} ok frames, max |Δ| = {diff:.2e} N or N·m; "
          f"{int(three.singular.sum())} frames flagged singular (cond > {three.singular_cond:g})")  # fmt: skip
    solver, out = ThreeActuatorSolver(limbmodel.load()), np.zeros((5, 6))
    rel = 0.0
    for k in np.flatnonzero(three.singular):
        solver.solve(motion.q[k], trial.Fd_N[k], trial.Td7_Nm[k], out)
        rel = max(rel, np.abs(out.ravel() - r[k]).max() / np.abs(r[k]).max())
    print(f"  raw solve on the flagged frames: max relative difference {rel:.2e} (largest |wrench| there "
          f"{np.abs(r[three.singular]).max():.0f})")  # fmt: skip

    ref = _reference("forces_multi_actuator.csv")
    cols = _wrench_columns(MULTI_ACTUATOR_JOINTS)
    r = np.column_stack([ref[c] for c in cols])
    print(f"multi-actuator: {int((multi.status == 'ok').sum())} ok frames, max |Δ| = "
          f"{np.abs(_ours(multi, MULTI_ACTUATOR_JOINTS) - r).max():.2e} N or N·m; "
          f"max QP primal residual {multi.primal_residual.max():.2e}")  # fmt: skip


if __name__ == "__main__":
    main()
