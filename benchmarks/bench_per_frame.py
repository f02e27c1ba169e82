"""Amortized per-frame timings of limbmodel's analyses, stage by stage, as the analyses run them.

Run: ``python benchmarks/bench_per_frame.py [--repeat 5] [--tiles 5] [--json FILE]``.

Each stage is one call of its public function over the whole trial, timed with
``time.perf_counter_ns`` in this process, and divided by the trial's frames (µs a frame):
``solve_displacement``, ``three_actuator`` and ``multi_actuator`` (static), ``solve_rates``,
and both force analyses again with its velocities and accelerations (dynamic). ``pipeline``
is :func:`limbmodel.pipeline.analyze` on the trial object, called as the command line and the
batch worker call it (the model is loaded inside, no progress callback); ``dynamic_pipeline``
is ``analyze(trial, dynamics=True)``. The ``*_stages`` rows sum the separate stages of a pass,
for comparison. The baseline, measured in the same run the same way, is one
``pinocchio.computeJointJacobians`` per frame over the solved configurations, the loop's time
divided by its frames. One untimed pass first loads what is loaded on first use (SciPy's
interpolate, for the rates), then ``--repeat`` timed passes; reported: the median over the
passes, their 95th percentile, min and max, and the median as a multiple of the baseline's median.
(The analyses are batched over the trial, so a single frame's time is not observable: the spread is
that of the per-frame cost of whole passes.)

Trials: the bundled demo (889 frames) and, unless ``--tiles`` is below 2, the demo played
forwards and backwards ``--tiles`` times as :mod:`bench_cli` builds it (4441 frames for 5),
where the per-trial fixed costs weigh less.

Targets: ``pipeline`` at most :data:`PIPELINE_TARGET_X_BASELINE` times the baseline, and
``dynamic_pipeline`` at most :data:`DYNAMIC_TARGET_RATIO` times ``pipeline`` (medians, same
run). Missing a target is printed, not an error: the script exits 0.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin

import limbmodel
from limbmodel.io.demo import demo_trial_path
from limbmodel.io.trial import Trial
from limbmodel.physics.kinematics import solve_displacement
from limbmodel.physics.rates import solve_rates
from limbmodel.physics.sharing import multi_actuator
from limbmodel.physics.statics import three_actuator
from limbmodel.pipeline import analyze

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_cli import _write_trials  # noqa: E402  (the long trial, built as bench_cli builds it)

PIPELINE_TARGET_X_BASELINE = 40.0
"""Target of the static pipeline's median per frame, as a multiple of the baseline's (same run)."""
DYNAMIC_TARGET_RATIO = 1.3
"""Target of the dynamic pipeline's median per frame, relative to the static pipeline's (same run)."""
BASELINE = "baseline_computeJointJacobians"
STAGES = (
    BASELINE,
    "displacement",
    "three_actuator",
    "multi_actuator",
    "pipeline_stages",
    "pipeline",
    "rates",
    "three_actuator_dynamic",
    "multi_actuator_dynamic",
    "dynamic_pipeline_stages",
    "dynamic_pipeline",
)


def _timed(call: Callable[[], object]) -> tuple[int, object]:
    """(ns, result) of one call."""
    gc.collect()  # garbage of the previous stage is not this one's
    t0 = time.perf_counter_ns()
    out = call()
    return time.perf_counter_ns() - t0, out


def one_pass(trial: Trial, limb) -> dict[str, float]:
    """One pass of every stage over ``trial``: µs a frame (each stage's time / frames)."""
    Fd, Td = trial.Fd_N, trial.Td7_Nm
    ns: dict[str, int] = {}
    ns["displacement"], motion = _timed(lambda: solve_displacement(limb, trial.inputs, trial.t_s))
    if not np.all(motion.status == "ok"):
        raise RuntimeError(f"{int(np.sum(motion.status != 'ok'))} frames of the displacement are not 'ok'")
    ns["three_actuator"], _ = _timed(lambda: three_actuator(limb, motion, Fd, Td))
    ns["multi_actuator"], _ = _timed(lambda: multi_actuator(limb, motion, Fd, Td))
    ns["pipeline"], _ = _timed(lambda: analyze(trial))
    ns["rates"], rates = _timed(lambda: solve_rates(limb, motion))
    v, a = rates.velocity, rates.acceleration
    ns["three_actuator_dynamic"], _ = _timed(
        lambda: three_actuator(limb, motion, Fd, Td, velocities=v, accelerations=a)
    )
    ns["multi_actuator_dynamic"], _ = _timed(
        lambda: multi_actuator(limb, motion, Fd, Td, velocities=v, accelerations=a)
    )
    ns["dynamic_pipeline"], _ = _timed(lambda: analyze(trial, dynamics=True))
    ns["pipeline_stages"] = ns["displacement"] + ns["three_actuator"] + ns["multi_actuator"]
    ns["dynamic_pipeline_stages"] = (
        ns["displacement"] + ns["rates"] + ns["three_actuator_dynamic"] + ns["multi_actuator_dynamic"]
    )
    model, data, qs, jacobians = limb.model, limb.data, list(motion.q), pin.computeJointJacobians

    def baseline() -> None:
        for q in qs:
            jacobians(model, data, q)

    ns[BASELINE], _ = _timed(baseline)
    return {k: ns[k] / 1e3 / len(trial) for k in STAGES}


def run(repeat: int, tiles: int) -> dict:
    """Per-trial results: frames, per-stage statistics over ``repeat`` passes, and the two target ratios."""
    trials = {"demo": limbmodel.read_trial(demo_trial_path())}
    with tempfile.TemporaryDirectory() as tmp:
        if tiles >= 2:
            long_path, _, _ = _write_trials(Path(tmp), tiles)
            trials[f"demo_x{tiles}"] = limbmodel.read_trial(long_path)
    limbs = {name: limbmodel.load(r1z_m=trial.r1z_m) for name, trial in trials.items()}
    for name, trial in trials.items():
        one_pass(trial, limbs[name])  # warm-up, not reported
    samples: dict[str, dict[str, list[float]]] = {name: {k: [] for k in STAGES} for name in trials}
    for _ in range(repeat):
        for name, trial in trials.items():
            for k, us in one_pass(trial, limbs[name]).items():
                samples[name][k].append(us)
    out = {}
    for name, by_stage in samples.items():
        base = float(np.median(by_stage[BASELINE]))
        stages = {
            k: {
                "median_us": float(np.median(v)),
                "p95_us": float(np.percentile(v, 95)),
                "min_us": float(np.min(v)),
                "max_us": float(np.max(v)),
                "x_baseline": float(np.median(v)) / base,
                "passes_us": v,
            }
            for k, v in by_stage.items()
        }
        out[name] = {
            "frames": len(trials[name]),
            "stages": stages,
            "pipeline_x_baseline": stages["pipeline"]["x_baseline"],
            "dynamic_over_static": stages["dynamic_pipeline"]["median_us"] / stages["pipeline"]["median_us"],
        }
    return out


def _verdict(value: float, target: float) -> str:
    return "meets" if value <= target else "MISSES"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="timed passes over each trial (default 5)")
    parser.add_argument(
        "--tiles", type=int, default=5, help="demo passes in the long trial (default 5: 4441 frames; < 2: demo only)"
    )
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    results = run(args.repeat, args.tiles)
    machine = platform.processor() or platform.machine()
    print(f"limbmodel {limbmodel.__version__}, pinocchio {pin.__version__}, {machine}, {args.repeat} timed passes")
    for name, r in results.items():
        print(f"\n{name} ({r['frames']} frames), µs a frame (stage time / frames)")
        print(f"{'stage':32s} {'median':>9s} {'p95':>9s} {'min':>9s} {'max':>9s} {'× baseline':>11s}")
        for stage, s in r["stages"].items():
            row = f"{s['median_us']:9.2f} {s['p95_us']:9.2f} {s['min_us']:9.2f} {s['max_us']:9.2f}"
            print(f"{stage:32s} {row} {s['x_baseline']:11.1f}")
        x, ratio = r["pipeline_x_baseline"], r["dynamic_over_static"]
        print(
            f"pipeline / baseline:         {x:5.1f}  "
            f"(target <= {PIPELINE_TARGET_X_BASELINE:g}: {_verdict(x, PIPELINE_TARGET_X_BASELINE)})"
        )
        print(
            f"dynamic_pipeline / pipeline: {ratio:5.2f}  "
            f"(target <= {DYNAMIC_TARGET_RATIO:g}: {_verdict(ratio, DYNAMIC_TARGET_RATIO)})"
        )
    if args.json:
        record = {
            "limbmodel": limbmodel.__version__,
            "pinocchio": pin.__version__,
            "machine": platform.platform(),
            "repeat": args.repeat,
            "targets": {"pipeline_x_baseline": PIPELINE_TARGET_X_BASELINE, "dynamic_over_static": DYNAMIC_TARGET_RATIO},
            "trials": results,
        }
        with open(args.json, "w") as f:
            json.dump(record, f, indent=2)


if __name__ == "__main__":
    main()
