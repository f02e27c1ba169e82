"""Per-frame cost of the muscle-driven analysis against the multi-actuator analysis, on the 4441-frame trial.

Run: ``python benchmarks/bench_muscles.py [--repeat 3] [--tiles 5]``.

The trial is the demo played forwards and backwards ``--tiles`` times (4441 frames for 5), as
:mod:`bench_cli` builds it. Its displacement is solved once; then, ``--repeat`` times each,
:func:`limbmodel.multi_actuator` and :func:`limbmodel.muscle_driven` (the default muscle set) are timed over
the whole trial with ``time.perf_counter``, after one untimed pass each. Reported: the medians in µs a frame,
their ratio, and the muscle-driven analysis's stages (geometry, QPs, contact wrenches) from one profiled pass.
Target (issue 19): muscle-driven ≤ :data:`TARGET_RATIO` × multi-actuator per frame. Missing it is printed, not an
error: the script exits 0.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import limbmodel
from limbmodel.muscles.analysis import MuscleDrivenRun, muscle_driven
from limbmodel.physics.statics import frame_chunks

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_cli import _write_trials  # noqa: E402

TARGET_RATIO = 2.0


def _median_s(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _stages(limb, motion, trial) -> dict[str, float]:
    """Seconds in each stage of one muscle-driven pass: cut tree, geometry, QPs (with the contact wrenches)."""
    run = MuscleDrivenRun(limb, motion, trial.Fd_N, trial.Td7_Nm)
    out = {"cut tree": 0.0, "geometry": 0.0, "QPs and contact": 0.0}
    for rows, _ in frame_chunks(len(motion)):
        t0 = time.perf_counter()
        tree = run.cut_tree(rows)
        t1 = time.perf_counter()
        run.problem.geometry.evaluate(motion.q[rows])
        t2 = time.perf_counter()
        run.add(rows, tree)  # evaluates the geometry again: subtracted below
        t3 = time.perf_counter()
        out["cut tree"] += t1 - t0
        out["geometry"] += t2 - t1
        out["QPs and contact"] += (t3 - t2) - (t2 - t1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tiles", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        long_path, _, frames = _write_trials(Path(tmp), args.tiles)
        trial = limbmodel.read_trial(long_path)
    limb = limbmodel.load()
    motion = limbmodel.solve_displacement(limb, trial.inputs, trial.t_s)
    multi = _median_s(lambda: limbmodel.multi_actuator(limb, motion, trial.Fd_N, trial.Td7_Nm), args.repeat)
    muscles = _median_s(lambda: muscle_driven(limb, motion, trial.Fd_N, trial.Td7_Nm), args.repeat)
    result = muscle_driven(limb, motion, trial.Fd_N, trial.Td7_Nm)
    per = 1e6 / frames
    print(f"trial: {frames} frames; medians of {args.repeat} passes, µs a frame")
    print(f"  multi_actuator  {multi * per:9.1f}")
    counts = ", ".join(f"{s} {n}" for s, n in zip(*np.unique(result.status, return_counts=True), strict=True))
    print(f"  muscle_driven   {muscles * per:9.1f}   ({len(result.muscle_names)} muscles; statuses: {counts})")
    ratio = muscles / multi
    verdict = "met" if ratio <= TARGET_RATIO else "NOT met"
    print(f"  ratio           {ratio:9.1f}   (target ≤ {TARGET_RATIO:g}: {verdict})")
    for stage, seconds in _stages(limb, motion, trial).items():
        print(f"    {stage:<18}{seconds * per:9.1f}")


if __name__ == "__main__":
    main()
