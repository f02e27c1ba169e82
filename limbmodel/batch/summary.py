"""summary.csv: one row per trial of a batch, written atomically into the batch's folder."""

from __future__ import annotations

import csv
import io
import os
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


def summary_columns(rows: Sequence[TrialSummary]) -> list[str]:
    """trial, folder, frames, status, exit_code, ``{file}_ok`` / ``{file}_flagged`` per result file, wall_s, message."""
    analyses: list[str] = []
    for row in rows:
        analyses += [a for a in row.counts if a not in analyses]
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
