"""Displacement per frame: OpenSim's AssemblySolver on the exported model against limbmodel's solver.

Run: ``python benchmarks/bench_vs_opensim.py [--repeat 3] [--json FILE]`` (needs ``pip install opensim``).

Both solve the demo trial (889 frames) in the same run, frame after frame, each warm-started
from the previous frame's solution, to a closure accuracy of 1e-10. OpenSim: the model written
by :func:`limbmodel.interop.build_osim`, r1x, r1y and θ11 locked at the frame's values (set
between the timed calls), then ``AssemblySolver.assemble`` (which builds a new Simbody Assembler
each call) or ``AssemblySolver.track`` (which reuses it). limbmodel: one
``BranchTracker.step`` per frame (the branch-tracking continuation ``solve_displacement`` runs),
and plain Newton (``DisplacementSolver.solve``) from the previous frame alone, with no branch
check. Reported: median and p95 per frame in µs over all frames and repeats, the ratio of each
to limbmodel's continuation median, and the largest difference between OpenSim's and
limbmodel's coordinates (rad, m).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

import limbmodel
from limbmodel.interop import build_osim
from limbmodel.physics.kinematics import BranchTracker, DisplacementSolver, natural_home

ACCURACY = 1e-10


def _stats(samples_ns: list[int]) -> dict[str, float]:
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {"median_us": float(np.median(us)), "p95_us": float(np.percentile(us, 95)), "frames": int(us.size)}


def time_limbmodel(limb, inputs: np.ndarray, tracked: bool) -> tuple[list[int], np.ndarray]:
    """One pass: per-frame solve times (ns) and the solutions (N, 15) in limbmodel's q order.

    ``tracked``: the continuation of ``solve_displacement``; otherwise plain Newton from the previous frame.
    """
    solver, clock = DisplacementSolver(limb), time.perf_counter_ns
    n = len(inputs)
    qs, samples = np.zeros((n, limb.nq)), []
    q = limb.natural_posture(*inputs[0])
    tracker = BranchTracker(solver, q)
    if tracked:
        tracker.start_at(*natural_home(limb))  # as solve_displacement
    for k in range(n):
        t0 = clock()
        sol = tracker.step(inputs[k]) if tracked else solver.solve(q, inputs[k])
        samples.append(clock() - t0)
        if sol.status != "ok":
            raise RuntimeError(f"limbmodel: frame {k} did not converge: {sol.status}")
        q = sol.q
        qs[k] = sol.q
    return samples, qs


def time_opensim(osim, model_path: Path, inputs: np.ndarray, first: dict[str, float], mode: str):
    """One pass of OpenSim's AssemblySolver (``mode`` 'assemble' or 'track'): times (ns) and solutions."""
    model = osim.Model(str(model_path))
    state = model.initSystem()
    coords = model.getCoordinateSet()
    names = limbmodel.COORDINATES
    handles = [coords.get(c) for c in names]
    locked = [coords.get(c) for c in limbmodel.INPUTS]
    for h, c in zip(handles, names, strict=True):
        h.setValue(state, first[c], False)
    for h in locked:
        h.setLocked(state, True)
    solver = osim.AssemblySolver(model, osim.SimTKArrayCoordinateReference())
    solver.setAccuracy(ACCURACY)
    solver.assemble(state)
    step = solver.assemble if mode == "assemble" else solver.track
    clock, samples = time.perf_counter_ns, []
    qs = np.zeros((len(inputs), len(names)))
    for k in range(len(inputs)):
        for h, v in zip(locked, inputs[k], strict=True):
            h.setLocked(state, False)
            h.setValue(state, float(v), False)
            h.setLocked(state, True)
        t0 = clock()
        step(state)
        samples.append(clock() - t0)
        qs[k] = [h.getValue(state) for h in handles]
    return samples, qs


def run(repeat: int) -> dict:
    import opensim as osim

    osim.Logger.removeFileSink()  # no opensim.log in the working directory
    osim.Logger.setLevelString("warn")
    trial = limbmodel.read_trial(limbmodel.demo_trial_path())
    limb = limbmodel.load(r1z_m=trial.r1z_m)
    inputs = trial.inputs
    names = ("limbmodel_continuation", "limbmodel_newton_previous", "opensim_assemble", "opensim_track")
    results: dict[str, list[int]] = {k: [] for k in names}
    worst = {"opensim_assemble": 0.0, "opensim_track": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        model_path = Path(tmp) / "model.osim"
        model_path.write_text(build_osim(limb=limb))
        for _ in range(repeat):
            for tracked in (False, True):  # the continuation last: its solutions are the reference
                samples, q_ref = time_limbmodel(limb, inputs, tracked)
                results["limbmodel_continuation" if tracked else "limbmodel_newton_previous"] += samples
            reference = q_ref[:, limb.indices(limbmodel.COORDINATES)]
            first = dict(zip(limbmodel.COORDINATES, reference[0], strict=True))
            for mode in ("assemble", "track"):
                samples, q_os = time_opensim(osim, model_path, inputs, first, mode)
                results[f"opensim_{mode}"] += samples
                worst[f"opensim_{mode}"] = max(worst[f"opensim_{mode}"], float(np.abs(q_os - reference).max()))
    stats = {k: _stats(v) for k, v in results.items()}
    base = stats["limbmodel_continuation"]["median_us"]
    for k, s in stats.items():
        s["x_limbmodel"] = s["median_us"] / base
        if k in worst:
            s["max_abs_diff_vs_limbmodel"] = worst[k]
    return {
        "machine": platform.platform(),
        "python": platform.python_version(),
        "opensim": osim.__version__,
        "accuracy": ACCURACY,
        "stages": stats,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="passes over the trial (default 3)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args()
    out = run(args.repeat)
    print(f"{'solver':<26}{'median µs':>11}{'p95 µs':>10}{'× limbmodel':>13}{'max |Δq|':>11}")
    for name, s in out["stages"].items():
        diff = f"{s['max_abs_diff_vs_limbmodel']:.1e}" if "max_abs_diff_vs_limbmodel" in s else ""
        print(f"{name:<26}{s['median_us']:>11.1f}{s['p95_us']:>10.1f}{s['x_limbmodel']:>13.1f}{diff:>11}")
    print(
        f"({out['stages']['limbmodel_continuation']['frames']} frames each; OpenSim {out['opensim']}, {out['machine']})"
    )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
