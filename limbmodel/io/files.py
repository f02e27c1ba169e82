"""The names of a run's result files, and writing them into an output directory."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from limbmodel.errors import OutputError

if TYPE_CHECKING:
    from limbmodel.pipeline import TrialAnalysis


def _scale_tag(k: float) -> str:
    return "" if k == 1.0 else f"_k{k:g}"


def output_writers(result: TrialAnalysis) -> dict[str, Callable[[Path], None]]:
    """File name -> writer for every result file; load scales other than 1 get a ``_k{K}`` suffix."""
    from limbmodel.io.writers import write_displacement, write_multi_actuator, write_three_actuator

    writes: list[Callable[[Path], None]] = [lambda p: write_displacement(p, result.motion)]
    writes += [lambda p, r=r: write_three_actuator(p, r) for r in result.three.values()]
    writes += [lambda p, r=r: write_multi_actuator(p, r) for r in result.multi.values()]
    # analyze() runs both force analyses at the same load scales, in the order planned_files names them.
    return dict(zip(planned_files(list(result.three)), writes, strict=True))


def planned_files(load_scales: Sequence[float]) -> list[str]:
    """Names of the result files an analysis at these load scales writes."""
    names = ["displacement.csv"]
    names += [f"forces_three_actuator{_scale_tag(k)}.csv" for k in load_scales]
    names += [f"forces_multi_actuator{_scale_tag(k)}.csv" for k in load_scales]
    return names


def prepare_output_dir(out: Path, names: Sequence[str], overwrite: bool) -> None:
    """Create ``out`` if needed and check it is writable and holds none of ``names`` (unless overwrite)."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"output '{out}' exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".limbmodel-write-test-{time.time_ns()}"
        try:
            probe.touch()
        finally:
            probe.unlink(missing_ok=True)
    except OSError as e:
        raise OutputError(f"cannot write to output directory '{out}': {e.strerror or e}") from e
    existing = [n for n in names if (out / n).exists()]
    if existing and not overwrite:
        raise OutputError(
            f"output directory '{out}' already holds {', '.join(existing)}; "
            "choose another --out or pass --overwrite to replace them"
        )


def write_results(result: TrialAnalysis, out: Path, before_each: Callable[[], None] | None = None) -> list[Path]:
    """Write every result file atomically into ``out``; return their paths.

    ``before_each`` is called before each file (the CLI checks for Ctrl-C there).
    """
    paths = []
    for name, write in output_writers(result).items():
        if before_each is not None:
            before_each()
        write(out / name)
        paths.append(out / name)
    return paths
