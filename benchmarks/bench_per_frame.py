"""Per-frame timings of limbmodel's analyses on the bundled demo trial.

Run: ``python benchmarks/bench_per_frame.py [--repeat 5] [--json FILE]``.

Each frame's solve is timed on its own (``time.perf_counter_ns``) inside one
trial-long loop that reuses one Pinocchio Data, preallocated arrays and one
warm-started ProxSuite QP, exactly as the analyses run. Reported: median and p95
in µs over all frames and repeats. The baseline, measured in the same run, is one
``pinocchio.computeJointJacobians`` call on the same model and configurations.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import pinocchio as pin

import limbmodel
from limbmodel.cli import demo_trial_path
from limbmodel.kinematics import DisplacementSolver
from limbmodel.sharing import LoadSharingSolver, SharingProblemBuilder
from limbmodel.statics import ThreeActuatorSolver

TARGETS_US = {"displacement": 60.0, "three_actuator": 40.0, "multi_actuator": 60.0, "pipeline": 150.0}


def _stats(samples_ns: list[int]) -> dict[str, float]:
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {"median_us": float(np.median(us)), "p95_us": float(np.percentile(us, 95)), "frames": int(us.size)}


def run(repeat: int) -> dict[str, dict[str, float]]:
    """Time every stage frame by frame over the demo trial, ``repeat`` times."""
    trial = limbmodel.read_trial(demo_trial_path())
    limb = limbmodel.load(r1z_m=trial.r1z_m)
    clock = time.perf_counter_ns
    samples: dict[str, list[int]] = {k: [] for k in ("baseline_computeJointJacobians", *TARGETS_US)}
    n = len(trial)
    inputs, Fd, Td = trial.inputs, trial.Fd_N, trial.Td7_Nm
    for _ in range(repeat):
        disp = DisplacementSolver(limb)
        three = ThreeActuatorSolver(limb)
        builder = SharingProblemBuilder(limb)
        qp = LoadSharingSolver()
        wrenches = np.zeros((5, 6))
        q_before = None
        q = limb.natural_posture(*inputs[0])
        for k in range(n):
            t0 = clock()
            guess = q if q_before is None else 2.0 * q - q_before  # secant predictor, as solve_displacement
            sol = disp.solve(guess, inputs[k])
            t1 = clock()
            three.solve(sol.q, Fd[k], Td[k], wrenches)
            t2 = clock()
            qp.solve(builder.build(sol.q, Fd[k], Td[k]))
            t3 = clock()
            pin.computeJointJacobians(limb.model, limb.data, sol.q)
            t4 = clock()
            if sol.status != "ok":
                raise RuntimeError(f"frame {k} did not converge: {sol.status}")
            q_before, q = (q, sol.q) if k > 0 else (None, sol.q)
            samples["displacement"].append(t1 - t0)
            samples["three_actuator"].append(t2 - t1)
            samples["multi_actuator"].append(t3 - t2)
            samples["pipeline"].append(t3 - t0)
            samples["baseline_computeJointJacobians"].append(t4 - t3)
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
    if args.json:
        with open(args.json, "w") as f:
            json.dump(stats, f, indent=2)


if __name__ == "__main__":
    main()
