"""Speed-up of analysing trials in threads, as a threaded Dask worker does, with one shared LimbModel.

Run: ``python benchmarks/bench_threads.py [--repeat 5] [--tiles 5] [--trials 4] [--json FILE]``.

``--trials`` long trials (the demo played forwards and backwards ``--tiles`` times, as :mod:`bench_cli`
builds it: 4441 frames for 5) are analysed one after the other in this thread, then by a
``ThreadPoolExecutor`` of 2 threads, all with ONE :class:`~limbmodel.model.limb.LimbModel`. Two stages
are timed: ``solve_displacement`` (the kernel's continuation, GIL released for the whole loop) and the
whole static :func:`~limbmodel.pipeline.analyze` (which also runs NumPy and the multi-actuator QP in
Python, where the GIL is held). Each is timed ``--repeat`` times with ``time.perf_counter`` after one
untimed warm-up; printed: the median wall time of each, and the speed-up (1-thread median / 2-thread
median). The results of the threaded runs are checked equal to the single-threaded ones.
The speed-up is bounded by the cores free at the time: the machine's other load counts, so the process
CPU time over wall time ("cores busy") is printed beside each: near 1 and 2 on an idle 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from limbmodel.io.trial import read_trial
from limbmodel.model.limb import load
from limbmodel.physics.kinematics import solve_displacement
from limbmodel.pipeline import analyze

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_cli import _write_trials  # noqa: E402  (the long trial, built as bench_cli builds it)


def _median_seconds(run, repeat: int) -> tuple[float, float]:
    """Median wall time (s) of ``run()`` and the median of its process CPU time over wall time (cores used)."""
    run()  # warm-up: what loads on first use
    times, cores = [], []
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        run()
        wall = time.perf_counter() - t0
        times.append(wall)
        cores.append((time.process_time() - c0) / wall)
    return statistics.median(times), statistics.median(cores)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--tiles", type=int, default=5)
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers to this file")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        long_path, _, frames = _write_trials(Path(tmp), args.tiles)
        trial = read_trial(long_path)
    trials = [trial] * args.trials
    limb = load()

    stages = {
        "solve_displacement": lambda t: solve_displacement(limb, t.inputs, t.t_s),
        "analyze": lambda t: analyze(t, limb=limb),
    }
    report: dict = {"trials": args.trials, "frames_per_trial": frames, "cpus": os.cpu_count(), "stages": {}}
    print(f"{args.trials} trials of {frames} frames, one LimbModel, median of {args.repeat}, {os.cpu_count()} CPUs")
    for name, stage in stages.items():
        alone = [stage(t) for t in trials[:1]]
        with ThreadPoolExecutor(max_workers=2) as pool:
            threaded = list(pool.map(stage, trials[:2]))
        q_alone = alone[0].q if name == "solve_displacement" else alone[0].motion.q
        for r in threaded:
            q = r.q if name == "solve_displacement" else r.motion.q
            assert np.array_equal(q, q_alone, equal_nan=True), "threaded results differ"

        def one_thread(stage=stage) -> None:
            for t in trials:
                stage(t)

        def two_threads(stage=stage) -> None:
            with ThreadPoolExecutor(max_workers=2) as pool:
                list(pool.map(stage, trials))

        t1, c1 = _median_seconds(one_thread, args.repeat)
        t2, c2 = _median_seconds(two_threads, args.repeat)
        report["stages"][name] = {
            "one_thread_s": t1, "two_threads_s": t2, "speedup": t1 / t2, "cores_used_1": c1, "cores_used_2": c2,
        }  # fmt: skip
        print(
            f"{name:>20}: 1 thread {t1:.3f} s ({c1:.2f} cores busy), 2 threads {t2:.3f} s ({c2:.2f} cores busy), "
            f"speed-up {t1 / t2:.2f}x"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return report


if __name__ == "__main__":
    main()
