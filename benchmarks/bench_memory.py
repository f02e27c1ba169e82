"""Peak resident memory of ``limbmodel analyze`` on a long trial (the demo trial tiled in time).

    python benchmarks/bench_memory.py [--rows 200000] [--keep DIR]

Writes a trial of ``--rows`` rows (the bundled demo trial repeated, its time shifted so it keeps
increasing), runs ``limbmodel analyze`` on it under GNU time (``/usr/bin/time -v``) and prints the
maximum resident set size, next to that of reading the trial alone (``read_trial``) as a baseline.
Target: at most 400 MB for 200,000 rows. Needs GNU time: ``apt-get install time`` where it is missing.
"""

from __future__ import annotations

import argparse
import csv
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from limbmodel.io.demo import demo_trial_path


def write_long_trial(path: Path, rows: int) -> None:
    """The demo trial tiled to ``rows`` rows; each repeat starts one sample period after the last."""
    with demo_trial_path().open(encoding="utf-8", newline="") as f:
        table = list(csv.reader(f))
    header, body = table[0], table[1:]
    it = header.index("t_s")
    t = [float(r[it]) for r in body]
    period = t[1] - t[0]
    span = t[-1] - t[0] + period
    with path.open("w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for k in range(rows):
            r = list(body[k % len(body)])
            r[it] = f"{t[k % len(body)] + (k // len(body)) * span:.6f}"
            w.writerow(r)


def peak_rss_mb(argv: list[str]) -> tuple[float, int, str]:
    """(maximum resident set size in MB, exit code, stderr) of ``argv`` run under GNU time -v."""
    p = subprocess.run(["/usr/bin/time", "-v", *argv], capture_output=True, text=True)
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
    if m is None:
        raise RuntimeError(f"no 'Maximum resident set size' in GNU time's output:\n{p.stderr[-2000:]}")
    return int(m.group(1)) / 1024, p.returncode, p.stderr


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=200_000, help="trial length, rows (default 200000)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the trial and results in this folder")
    args = ap.parse_args()
    if shutil.which("time") is None and not Path("/usr/bin/time").exists():
        print("GNU time is missing: apt-get install time", file=sys.stderr)
        return 2
    work = args.keep or Path(tempfile.mkdtemp(prefix="limbmodel-bench-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    trial = work / f"trial_{args.rows}.csv"
    write_long_trial(trial, args.rows)
    size_mb = trial.stat().st_size / 1e6
    read_only = [sys.executable, "-c", "import sys; from limbmodel.io.trial import read_trial; read_trial(sys.argv[1])"]
    rss_read, code, err = peak_rss_mb([*read_only, str(trial)])
    if code != 0:
        print(err, file=sys.stderr)
        return 1
    out = work / "out"
    cmd = [sys.executable, "-m", "limbmodel", "analyze", str(trial), "--out", str(out), "--overwrite", "--quiet"]
    rss_analyze, code, err = peak_rss_mb(cmd)
    if code not in (0, 1):  # 1: the demo trial crosses a three-actuator singularity
        print(err, file=sys.stderr)
        return 1
    print(f"trial: {args.rows} rows, {size_mb:.1f} MB ({trial})")
    print(f"peak RSS read_trial alone: {rss_read:.0f} MB")
    print(f"peak RSS limbmodel analyze: {rss_analyze:.0f} MB (target <= 400 MB at 200,000 rows)")
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
