"""Whole-pipeline and start-up timings of the ``limbmodel analyze`` command line.

Run: ``python benchmarks/bench_cli.py [--repeat 5] [--tiles 5] [--json FILE] [--conditioning]``.

Two figures, each the median of ``--repeat`` runs of a fresh ``python -m limbmodel analyze``
(wall clock, in this session, alternating the commands so that machine load hits both alike):

* **per frame**: (time of a long trial − time of a 2-frame trial) / (its frames − 2), as a multiple
  of one ``pinocchio.computeJointJacobians`` on the model and the demo's configurations, timed in
  this process. The long trial is the demo played forwards and backwards ``--tiles`` times (a
  continuous motion, ≈ 889 frames a tile) with increasing time; both runs write their CSV files.
* **start-up**: the 2-frame run against ``python -c "import numpy, pinocchio, proxsuite"``, the
  floor of any command that uses them.

With ``--conditioning``, the per-frame cost of the signal conditioning instead: the same long and 2-frame
runs with ``--spikes off`` (no conditioning work but the r1z and missing-value checks), with the default spike
test, and with ``--lowpass-hz 6`` (spike test and filter), alternated; each variant's per frame and its cost
over ``--spikes off``, in %.

Python's bytecode cache is left as the environment has it (``PYTHONDONTWRITEBYTECODE`` is
printed): without one, every run also compiles limbmodel's modules (≈ 30 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

import limbmodel
from limbmodel.io.demo import demo_trial_path


def _write_trials(folder: Path, tiles: int) -> tuple[Path, Path, int]:
    """(long trial, 2-frame trial, long trial's frames): the demo tiled forwards/backwards, and its first 2 rows."""
    lines = demo_trial_path().read_text().splitlines()
    header, rows = lines[0], lines[1:]
    names = header.split(",")
    t_col = names.index("t_s")
    dt = float(rows[1].split(",")[t_col]) - float(rows[0].split(",")[t_col])
    played: list[str] = []
    for k in range(tiles):
        tile = rows if k % 2 == 0 else rows[::-1]
        played += tile if k == 0 else tile[1:]  # each turn without repeating the turning frame
    out = []
    for i, row in enumerate(played):
        cells = row.split(",")
        cells[t_col] = f"{i * dt:.10f}"
        out.append(",".join(cells))
    long_path, short_path = folder / "long.csv", folder / "two.csv"
    long_path.write_text("\n".join([header, *out]) + "\n")
    short_path.write_text("\n".join([header, *out[:2]]) + "\n")
    return long_path, short_path, len(out)


def _run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    elapsed = time.perf_counter() - t0
    if done.returncode not in (0, 1):  # 1: some frames singular, written with their status
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr}")
    return elapsed


def _baseline_us(repeat: int) -> float:
    """Median µs of one computeJointJacobians over the demo's solved configurations."""
    trial = limbmodel.read_trial(demo_trial_path())
    limb = limbmodel.load(r1z_m=trial.r1z_m)
    q = limbmodel.solve_displacement(limb, trial.inputs, trial.t_s).q
    samples = []
    clock = time.perf_counter_ns
    for _ in range(repeat):
        for qk in q:
            t0 = clock()
            pin.computeJointJacobians(limb.model, limb.data, qk)
            samples.append(clock() - t0)
    return float(np.median(samples)) / 1e3


def run(repeat: int, tiles: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        long_path, short_path, frames = _write_trials(folder, tiles)
        analyze = [sys.executable, "-m", "limbmodel", "analyze", "--quiet", "--overwrite", "--out"]
        commands = {
            "imports": [sys.executable, "-c", "import numpy, pinocchio, proxsuite"],
            "short": [*analyze, str(folder / "out_short"), str(short_path)],
            "long": [*analyze, str(folder / "out_long"), str(long_path)],
        }
        for cmd in commands.values():
            _run(cmd)  # warm-up: file system caches
        times: dict[str, list[float]] = {k: [] for k in commands}
        for _ in range(repeat):
            for name, cmd in commands.items():
                times[name].append(_run(cmd))
    med = {k: float(np.median(v)) for k, v in times.items()}
    base = _baseline_us(repeat)
    per_frame_us = (med["long"] - med["short"]) / (frames - 2) * 1e6
    return {
        "frames": frames,
        "imports_s": med["imports"],
        "short_s": med["short"],
        "long_s": med["long"],
        "per_frame_us": per_frame_us,
        "baseline_computeJointJacobians_us": base,
        "per_frame_x_baseline": per_frame_us / base,
        "startup_ratio": med["short"] / med["imports"],
    }


CONDITIONING_VARIANTS = {
    "spikes off": (["--spikes", "off"], {"spikes": False}),
    "default spike test": ([], {}),
    "spike test + --lowpass-hz 6": (["--lowpass-hz", "6"], {"lowpass_hz": 6.0}),
}
"""The variants of ``--conditioning``: extra options of ``limbmodel analyze``, and the same as
:class:`limbmodel.signal.ConditioningOptions` keywords."""


def conditioning_us(trial_path: Path, repeat: int) -> dict[str, float]:
    """Per-frame µs of :func:`limbmodel.signal.condition` alone, in this process, for each variant (median)."""
    from limbmodel.signal import ConditioningOptions, condition

    trial = limbmodel.read_trial(trial_path)
    out = {}
    for name, (_, options) in CONDITIONING_VARIANTS.items():
        condition(trial, ConditioningOptions(**options))  # warm-up: SciPy's import
        samples = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            condition(trial, ConditioningOptions(**options))
            samples.append(time.perf_counter() - t0)
        out[name] = float(np.median(samples)) / len(trial) * 1e6
    return out


def run_conditioning(repeat: int, tiles: int) -> tuple[dict[str, float], dict[str, float]]:
    """Per-frame µs of each :data:`CONDITIONING_VARIANTS`: the CLI's (long − 2-frame run, median of ``repeat``),
    and the conditioning stage's alone (in this process, median of 5 × ``repeat``)."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        long_path, short_path, frames = _write_trials(folder, tiles)
        stage = conditioning_us(long_path, 5 * repeat)
        analyze = [sys.executable, "-m", "limbmodel", "analyze", "--quiet", "--overwrite", "--out"]
        commands = {}
        for i, (name, (extra, _)) in enumerate(CONDITIONING_VARIANTS.items()):
            commands[(name, "short")] = [*analyze, str(folder / f"s{i}"), str(short_path), *extra]
            commands[(name, "long")] = [*analyze, str(folder / f"l{i}"), str(long_path), *extra]
        for cmd in commands.values():
            _run(cmd)
        times: dict[tuple[str, str], list[float]] = {k: [] for k in commands}
        for _ in range(repeat):
            for key, cmd in commands.items():
                times[key].append(_run(cmd))
    med = {k: float(np.median(v)) for k, v in times.items()}
    cli = {name: (med[(name, "long")] - med[(name, "short")]) / (frames - 2) * 1e6 for name in CONDITIONING_VARIANTS}
    return cli, stage


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs of each command (default 5)")
    parser.add_argument("--tiles", type=int, default=5, help="demo passes in the long trial (default 5: 4441 frames)")
    parser.add_argument("--json", help="also write the results to this JSON file")
    parser.add_argument("--conditioning", action="store_true", help="the per-frame cost of the signal conditioning")
    args = parser.parse_args(argv)
    if args.conditioning:
        cli, stage = run_conditioning(args.repeat, args.tiles)
        base = cli["spikes off"]
        print(f"limbmodel {limbmodel.__version__}, per frame (long - short), median of {args.repeat} runs; the "
              "conditioning stage alone, in process, and its share of the CLI's per frame (--spikes off)")  # fmt: skip
        for name, us in cli.items():
            print(f"{name:30s} CLI {us:8.1f} µs ({100 * (us / base - 1):+6.1f} %)   stage {stage[name]:6.2f} µs "
                  f"= {100 * (stage[name] - stage['spikes off']) / base:5.1f} % over spikes off")  # fmt: skip
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"cli_per_frame_us": cli, "stage_per_frame_us": stage}, f, indent=2)
        return
    r = run(args.repeat, args.tiles)
    print(f"limbmodel {limbmodel.__version__}, pinocchio {pin.__version__}, PYTHONDONTWRITEBYTECODE="
          f"{os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r}, median of {args.repeat} runs")  # fmt: skip
    print(f"import numpy, pinocchio, proxsuite   {r['imports_s']:.3f} s")
    print(f"analyze, 2 frames                    {r['short_s']:.3f} s   start-up ratio {r['startup_ratio']:.2f}")
    print(f"analyze, {r['frames']} frames                 {r['long_s']:.3f} s")
    print(
        f"per frame (long - short)             {r['per_frame_us']:.1f} µs = {r['per_frame_x_baseline']:.0f} × "
        f"computeJointJacobians ({r['baseline_computeJointJacobians_us']:.2f} µs)"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=2)


if __name__ == "__main__":
    main()
