"""summary.csv: one row per trial of a batch, written atomically into the batch's folder."""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from limbmodel.io.atomic import atomic_write_text

SUMMARY = "summary.csv"
TRIAL_STATES = ("ok", "flagged", "bad_input", "failed", "skipped")
"""A trial's status: every frame ok; some frames flagged (see the CSVs' status); bad input (nothing
analysed); failed (no results: an error, a worker that died, an output not writable); skipped (--resume)."""


@dataclass
class TrialSummary:
    """One trial's line of summary.csv. ``counts``: per result file stem, {'frames', 'ok', 'flagged'}."""

    trial: Path
    folder: str
    status: str
    exit_code: int
    frames: int | None = None
    counts: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    message: str = ""
    wall_s: float | None = None


RESULT_ORDER = ("displacement", "velocities", "accelerations", "forces_three_actuator", "forces_multi_actuator")
"""The order of the result files' columns in summary.csv (each by load scale k, ascending)."""


def _result_rank(stem: str) -> tuple[int, float, str]:
    """Where a result file's columns go: by :data:`RESULT_ORDER`, then by k; an unknown stem after them."""
    match = re.fullmatch(r"(.+?)(?:_k([^_]+))?", stem)
    base, k_text = (match.group(1), match.group(2)) if match else (stem, None)
    try:
        k = 1.0 if k_text is None else float(k_text)
    except ValueError:
        k = math.inf
    rank = RESULT_ORDER.index(base) if base in RESULT_ORDER else len(RESULT_ORDER)
    return rank, k, stem


def summary_columns(rows: Sequence[TrialSummary]) -> list[str]:
    """trial, folder, frames, status, exit_code, ``{file}_ok`` / ``{file}_flagged`` per result file, wall_s, message.

    The result files come in one fixed order (:data:`RESULT_ORDER`, then k), whatever the rows' order or
    where their counts were read from (a fresh analysis, or a skipped trial's run.json).
    """
    analyses = sorted({a for row in rows for a in row.counts}, key=_result_rank)
    per_analysis = [f"{a}_{what}" for a in analyses for what in ("ok", "flagged")]
    return ["trial", "folder", "frames", "status", "exit_code", *per_analysis, "wall_s", "message"]


def summary_text(rows: Sequence[TrialSummary]) -> str:
    """summary.csv's text (empty cells where a value does not apply, e.g. counts of a bad-input trial)."""
    columns = summary_columns(rows)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        cells: dict[str, Any] = {
            "trial": os.fspath(row.trial), "folder": row.folder, "frames": "" if row.frames is None else row.frames,
            "status": row.status, "exit_code": row.exit_code, "message": row.message,
            "wall_s": "" if row.wall_s is None else f"{row.wall_s:.3f}",
        }  # fmt: skip
        for analysis, counts in row.counts.items():
            cells[f"{analysis}_ok"], cells[f"{analysis}_flagged"] = counts["ok"], counts["flagged"]
        writer.writerow([cells.get(c, "") for c in columns])
    return buffer.getvalue()


def write_summary(directory: str | os.PathLike[str], rows: Sequence[TrialSummary]) -> Path:
    """Write ``directory/summary.csv`` atomically; return its path."""
    path = Path(directory) / SUMMARY
    atomic_write_text(path, summary_text(rows))
    return path
