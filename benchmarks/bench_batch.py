"""Trials per second of ``limbmodel batch`` against ``--jobs``, next to single ``analyze`` runs, in one run.

Run: ``python benchmarks/bench_batch.py [--copies 6] [--repeat 1] [--json FILE]``.

Six copies of the bundled demo trial (889 frames each) are analysed through the installed
``limbmodel`` command: ``batch --jobs 1``, ``batch --jobs 2``, and the baseline, measured in the
same run: the sum of six ``limbmodel analyze`` runs, one process each (what a shell loop does).
Times are wall seconds of the whole command, start-up included (median over ``--repeat``).
Every batch output must agree with its single run to the printed digit: the CSVs are compared
byte for byte. Target: ``batch --jobs 2`` at most 0.7 x the sum of the single runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import limbmodel
from limbmodel.io.demo import demo_trial_path

TARGET_RATIO = 0.7
JOBS = (1, 2)


def _limbmodel() -> list[str]:
    script = shutil.which("limbmodel", path=str(Path(sys.executable).parent))
    return [script] if script else [sys.executable, "-m", "limbmodel"]


def _timed(argv: list[str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode not in (0, 1):  # the demo trial's singular frames make analyze exit 1
        raise SystemExit(f"{' '.join(argv)} exited {done.returncode}: {done.stderr.strip()}")
    return seconds


def _csvs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.csv"))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=6, help="copies of the demo trial (default 6)")
    parser.add_argument("--repeat", type=int, default=1, help="repetitions; medians are reported (default 1)")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args()
    cmd = _limbmodel()
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        root = Path(tmp)
        trials = []
        for i in range(args.copies):
            trials.append(root / f"trial{i}.csv")
            shutil.copyfile(demo_trial_path(), trials[-1])
        times: dict[str, list[float]] = {"singles_sum": [], **{f"batch_jobs{j}": [] for j in JOBS}}
        for r in range(args.repeat):
            times["singles_sum"].append(
                sum(_timed([*cmd, "analyze", t, "--out", root / f"single{r}" / t.stem, "--quiet"]) for t in trials)
            )
            for j in JOBS:
                out = root / f"batch{r}_jobs{j}"
                argv = [*cmd, "batch", *trials, "--out", out, "--jobs", str(j), "--quiet"]
                times[f"batch_jobs{j}"].append(_timed(argv))
        mismatches = [
            f"{out.name}/{t.stem}"
            for r in range(args.repeat)
            for j in JOBS
            for t in trials
            if _csvs((out := root / f"batch{r}_jobs{j}") / t.stem) != _csvs(root / f"single{r}" / t.stem)
            or not _csvs(out / t.stem)
        ]
    medians = {k: statistics.median(v) for k, v in times.items()}
    report = {
        "limbmodel": limbmodel.__version__,
        "python": platform.python_version(),
        "cpu_cores": os.cpu_count(),
        "copies": args.copies,
        "repeat": args.repeat,
        "seconds": medians,
        "trials_per_s": {k: args.copies / v for k, v in medians.items()},
        "ratio_jobs2_to_singles": medians["batch_jobs2"] / medians["singles_sum"],
        "target_ratio": TARGET_RATIO,
        "outputs_identical_to_single_runs": not mismatches,
    }
    print(f"{args.copies} copies of the demo trial (889 frames), wall s incl. start-up, median of {args.repeat}:")
    print(f"  sum of {args.copies} single analyze runs: {medians['singles_sum']:7.2f} s "
          f"({report['trials_per_s']['singles_sum']:.2f} trials/s)")  # fmt: skip
    for j in JOBS:
        k = f"batch_jobs{j}"
        print(f"  batch --jobs {j}:                   {medians[k]:7.2f} s ({report['trials_per_s'][k]:.2f} trials/s)")
    ratio = report["ratio_jobs2_to_singles"]
    verdict = "meets" if ratio <= TARGET_RATIO else "misses"
    print(f"  batch --jobs 2 / singles = {ratio:.2f} ({verdict} the target <= {TARGET_RATIO})")
    print(f"  batch outputs byte-identical to their single runs: {mismatches or 'yes'}")
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    if mismatches:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
