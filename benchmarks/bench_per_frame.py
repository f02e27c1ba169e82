"""Per-frame timings of limbmodel's analyses on the bundled demo trial.

Run: ``python benchmarks/bench_per_frame.py [--repeat 5] [--json FILE]``.

Each frame's solve is timed on its own (``time.perf_counter_ns``) inside one
trial-long pass per stage that reuses one Pinocchio Data, as the analyses run; the
three- and multi-actuator stages are each frame's Pinocchio pass plus an equal share of
their linear algebra, batched over the trial as ``three_actuator`` and ``multi_actuator`` do.
Reported: median and p95 in µs over all frames and repeats. The baseline, measured in the same run, is one
``pinocchio.computeJointJacobians`` call per frame on the same model and solved
configurations. The ``rates`` stage (closed-loop q̇ and q̈, optional in the analysis and
not part of ``pipeline``) times each frame's velocity and acceleration solve, plus an
equal share of the trial-wide spline fit of the inputs. ``three_actuator_dynamic`` and
``multi_actuator_dynamic`` are the same stages with those rates (Newton–Euler), and
``dynamic_pipeline`` is displacement + rates + both dynamic stages, frame by frame: what
``analyze(..., dynamics=True)`` costs next to ``pipeline`` (target: at most
:data:`DYNAMIC_TARGET_RATIO` times it).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import pinocchio as pin

import limbmodel
from limbmodel.io.demo import demo_trial_path
from limbmodel.physics.kinematics import BranchTracker, DisplacementSolver, natural_home
from limbmodel.physics.rates import RatesSolver, input_rates
from limbmodel.physics.sharing import LoadSharingSolver, SharingProblemBuilder
from limbmodel.physics.statics import ThreeActuatorSolver

TARGETS_US = {"displacement": 60.0, "three_actuator": 40.0, "multi_actuator": 60.0, "pipeline": 150.0}
DYNAMIC_TARGET_RATIO = 1.3
"""Target of the dynamic pipeline's median per frame, relative to the static pipeline's (same run)."""
DYNAMIC_STAGES = ("three_actuator_dynamic", "multi_actuator_dynamic", "dynamic_pipeline")


def _stats(samples_ns: list[int]) -> dict[str, float]:
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {"median_us": float(np.median(us)), "p95_us": float(np.percentile(us, 95)), "frames": int(us.size)}


def run(repeat: int) -> dict[str, dict[str, float]]:
    """Time every stage frame by frame over the demo trial, ``repeat`` times.

    Like :func:`limbmodel.analyze`, each stage makes its own pass over the trial; the
    pipeline's time for a frame is the sum of its three stages.
    """
    trial = limbmodel.read_trial(demo_trial_path())
    limb = limbmodel.load(r1z_m=trial.r1z_m)
    clock = time.perf_counter_ns
    n = len(trial)
    inputs, Fd, Td = trial.inputs, trial.Fd_N, trial.Td7_Nm
    stages = ("baseline_computeJointJacobians", *TARGETS_US, "rates", *DYNAMIC_STAGES)
    samples: dict[str, list[int]] = {k: [] for k in stages}
    for _ in range(repeat):
        times = np.zeros((3, n), dtype=np.int64)
        qs = np.zeros((n, limb.nq))
        tracker = BranchTracker(DisplacementSolver(limb), limb.natural_posture(*inputs[0]))
        tracker.start_at(*natural_home(limb))  # as solve_displacement
        for k in range(n):
            t0 = clock()
            sol = tracker.step(inputs[k])  # continuation along the branch, as solve_displacement
            times[0, k] = clock() - t0
            if sol.status != "ok":
                raise RuntimeError(f"frame {k} did not converge: {sol.status}")
            qs[k] = sol.q
        stamps = np.zeros(n + 1, dtype=np.int64)

        def stamp(done: int, total: int, stamps=stamps) -> None:
            stamps[done] = clock()

        # Three-actuator: each frame's Pinocchio pass timed between its progress calls, plus an
        # equal share of the linear algebra, batched over the trial as ``three_actuator`` does.
        three = ThreeActuatorSolver(limb)
        stamps[0] = clock()
        tree = three.statics.open_tree(qs, Fd, Td, with_jacobian=True, progress=stamp)
        t0 = clock()
        three.solve_frames(tree)
        times[1] = np.diff(stamps) + (clock() - t0) // n
        # Multi-actuator: likewise, its build's pass and an equal share of the batched build and exact solve.
        builder, qp = SharingProblemBuilder(limb), LoadSharingSolver()
        stamps[0] = clock()
        problem = builder.build_frames(qs, Fd, Td, progress=stamp)
        t0 = clock()
        qp.solve(problem)
        times[2] = np.diff(stamps) + (clock() - t0) // n
        input_rates(trial.t_s[:8], inputs[:8])  # warm-up: SciPy's interpolate loads on first use, not timed
        t0 = clock()
        xd, xdd = input_rates(trial.t_s, inputs)  # one spline for the trial, shared among its frames
        spline_share = (clock() - t0) // n
        rates = RatesSolver(limb, tracker.solver.locked)
        rate_times = np.zeros(n, dtype=np.int64)
        v, a = np.zeros((n, limb.nq)), np.zeros((n, limb.nq))
        for k in range(n):
            t0 = clock()
            fr = rates.solve(qs[k], xd[k], xdd[k])
            rate_times[k] = clock() - t0 + spline_share
            v[k], a[k] = fr.velocity, fr.acceleration
        samples["rates"] += rate_times.tolist()
        dynamic = np.zeros((2, n), dtype=np.int64)
        stamps[0] = clock()  # dynamic three-actuator: as the static one, with the rates
        tree = three.statics.open_tree(qs, Fd, Td, v, a, with_jacobian=True, progress=stamp)
        t0 = clock()
        three.solve_frames(tree)
        dynamic[0] = np.diff(stamps) + (clock() - t0) // n
        stamps[0] = clock()
        problem = builder.build_frames(qs, Fd, Td, v, a, progress=stamp)
        t0 = clock()
        qp.solve(problem)
        dynamic[1] = np.diff(stamps) + (clock() - t0) // n
        samples["three_actuator_dynamic"] += dynamic[0].tolist()
        samples["multi_actuator_dynamic"] += dynamic[1].tolist()
        samples["dynamic_pipeline"] += (times[0] + rate_times + dynamic.sum(axis=0)).tolist()
        for k in range(n):
            t0 = clock()
            pin.computeJointJacobians(limb.model, limb.data, qs[k])
            samples["baseline_computeJointJacobians"].append(clock() - t0)
        samples["displacement"] += times[0].tolist()
        samples["three_actuator"] += times[1].tolist()
        samples["multi_actuator"] += times[2].tolist()
        samples["pipeline"] += times.sum(axis=0).tolist()
    return {k: _stats(v) for k, v in samples.items()}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="passes over the trial (default 5)")
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    stats = run(args.repeat)
    base = stats["baseline_computeJointJacobians"]["median_us"]
    machine = platform.processor() or platform.machine()
    print(f"limbmodel {limbmodel.__version__}, pinocchio {pin.__version__}, {machine}")
    print(f"{'stage':34s} {'median µs':>10s} {'p95 µs':>10s} {'target µs':>10s} {'× baseline':>11s}")
    for name, s in stats.items():
        target = TARGETS_US.get(name)
        tgt = f"{target:10.0f}" if target else f"{'':10s}"
        print(f"{name:34s} {s['median_us']:10.1f} {s['p95_us']:10.1f} {tgt} {s['median_us'] / base:11.1f}")
    ratio = stats["dynamic_pipeline"]["median_us"] / stats["pipeline"]["median_us"]
    print(f"dynamic_pipeline / pipeline (medians): {ratio:.2f} (target <= {DYNAMIC_TARGET_RATIO:g})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(stats, f, indent=2)


if __name__ == "__main__":
    main()
