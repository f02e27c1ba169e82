"""run.json: the record that makes a result folder self-describing.

Every ``analyze``, ``demo`` and ``batch`` trial folder holds a ``run.json`` (written into the
result set's staging directory, so it is swapped in with the CSVs). It records what produced
the files: the package and library versions, the command line, every option after defaults
(taken generically from the parsed options: paths as strings, tuples as lists), the subject,
the trial's path and the SHA-256 of the exact bytes read, what the signal conditioning did
(``conditioning``: the cut-off per channel, the spikes, gaps and r1z spread), the per-file counts of ok and
flagged frames (from the ``status`` array of each result written, :func:`result_file_counts`), each result file's
size and SHA-256 (``file_digests``: what ``batch --resume`` checks a folder's files against), the start
time (UTC, ISO 8601) and the wall time in seconds. Keys carry units where the value has one.

This module imports only the standard library.
"""

from __future__ import annotations

import argparse
import enum
import hashlib
import importlib
import json
import math
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

from limbmodel.io.atomic import atomic_write_text

if TYPE_CHECKING:
    from limbmodel.model.params import LimbParameters

RUN_RECORD = "run.json"
"""File name of the run record in a result folder."""

RECORD_FORMAT = 1
"""Version of the run.json layout (``record_format``); raised when a key changes meaning."""

RUN_CONTROL_OPTIONS = frozenset(
    {"command", "trial", "trials", "out", "overwrite", "quiet", "debug", "jobs", "scheduler", "resume"}
)
"""Options that say where and how a run goes, not what it computes: left out of :func:`analysis_options`."""

_LIBRARIES = {"pinocchio": "pin", "proxsuite": "proxsuite", "numpy": "numpy"}


def json_value(value: Any) -> Any:
    """A value as plain JSON.

    Parameters
    ----------
    value
        Any option or record value.

    Returns
    -------
    object
        Paths as strings, tuples as lists, sets as sorted lists, enums by value, NumPy values as lists or numbers,
        dataclasses as dicts, non-finite floats as strings, anything else as ``str``.
    """
    if isinstance(value, enum.Enum):
        return json_value(value.value)
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Mapping):
        return {str(k): json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        items = [json_value(v) for v in value]
        return sorted(items, key=repr) if isinstance(value, (set, frozenset)) else items
    if hasattr(value, "tolist"):  # NumPy arrays and scalars
        return json_value(value.tolist())
    if hasattr(value, "__dataclass_fields__"):
        return {name: json_value(getattr(value, name)) for name in value.__dataclass_fields__}
    return str(value)


def options_record(options: argparse.Namespace | Mapping[str, Any]) -> dict[str, Any]:
    """Every option (defaults included) as JSON, sorted by name.

    Parameters
    ----------
    options
        A parsed Namespace or a mapping of option name -> value.

    Returns
    -------
    dict
        Option name -> [`json_value`][limbmodel.io.run_record.json_value] of its value.
    """
    items = vars(options) if isinstance(options, argparse.Namespace) else dict(options)
    return {name: json_value(items[name]) for name in sorted(items)}


def analysis_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """The options of a record that decide the numbers.

    Parameters
    ----------
    options
        A record's ``options``.

    Returns
    -------
    dict
        Every option but [`RUN_CONTROL_OPTIONS`][limbmodel.io.run_record.RUN_CONTROL_OPTIONS].
    """
    return {k: v for k, v in options.items() if k not in RUN_CONTROL_OPTIONS}


def library_versions() -> dict[str, str | None]:
    """Versions of limbmodel, Pinocchio, ProxSuite and NumPy in this process (None if one is missing)."""
    from limbmodel import __version__

    versions: dict[str, str | None] = {"limbmodel": __version__}
    for module, distribution in _LIBRARIES.items():
        try:
            versions[module] = str(importlib.import_module(module).__version__)
        except (ImportError, AttributeError):
            from importlib import metadata  # only then: importing it costs ~10 ms of start-up

            try:
                versions[module] = metadata.version(distribution)
            except metadata.PackageNotFoundError:
                versions[module] = None
    return versions


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes.

    Parameters
    ----------
    path
        The file.

    Returns
    -------
    str
        The digest, hex.
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def subject_record(path: str | os.PathLike[str] | None, params: LimbParameters) -> dict[str, Any]:
    """The subject, as run.json records it.

    Parameters
    ----------
    path
        The subject file (None: the paper's subject or parameters given in Python).
    params
        The subject's parameters.

    Returns
    -------
    dict
        ``source`` ('file', 'paper' or 'parameters', given in Python), the file's ``path`` and ``sha256``,
        ``body_mass_kg``, ``segment_masses_kg``, ``segment_lengths_m`` and ``gravity_m_s2``.
    """
    from limbmodel.model.params import PAPER

    return {
        "source": "file" if path is not None else "paper" if params is PAPER else "parameters",
        "path": None if path is None else os.fspath(path),
        "sha256": None if path is None else file_sha256(path),
        "body_mass_kg": params.operator_mass_kg,
        "segment_masses_kg": {"humerus": params.m2_kg, "radius": params.m3_kg, "ulna": params.m4_kg},
        "segment_lengths_m": dict(params.segment_lengths_m),
        "gravity_m_s2": params.gravity_m_s2,
    }


def file_digests(directory: str | os.PathLike[str], names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per file of ``directory`` named in ``names`` (run.json left out): ``{'bytes': size, 'sha256': hex}``."""
    return {
        name: {"bytes": os.path.getsize(Path(directory) / name), "sha256": file_sha256(Path(directory) / name)}
        for name in sorted(names)
        if name != RUN_RECORD
    }


def result_file_counts(statuses: Mapping[str, Sequence[str]]) -> dict[str, dict[str, Any]]:
    """Per result file, how many frames are ok and flagged (run.json's ``results``).

    Not :func:`limbmodel.status.status_counts`, the one-line text of the counts that reprs show.

    Parameters
    ----------
    statuses
        Result file name -> its per-frame status column (the result's ``status`` array).

    Returns
    -------
    dict
        Keyed by file stem: ``frames``, ``ok``, ``flagged`` and ``flagged_by_status``.
    """
    counts: dict[str, dict[str, Any]] = {}
    for name, column in statuses.items():
        flagged = Counter(str(s) for s in column)
        ok = flagged.pop("ok", 0)
        counts[Path(name).stem] = {
            "frames": ok + sum(flagged.values()),
            "ok": ok,
            "flagged": sum(flagged.values()),
            "flagged_by_status": dict(sorted(flagged.items())),
        }
    return counts


def utc_now() -> str:
    """The current time, UTC, ISO 8601 to the second."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def build_run_record(
    *,
    files: Sequence[str],
    statuses: Mapping[str, Sequence[str]],
    command_line: Sequence[str],
    options: argparse.Namespace | Mapping[str, Any],
    subject: Mapping[str, Any],
    trial_path: str | os.PathLike[str] | None,
    trial_sha256: str,
    frames: int,
    started_utc: str,
    wall_s: float,
    versions: Mapping[str, str | None] | None = None,
    directory: str | os.PathLike[str] | None = None,
    conditioning: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The run record of a result set.

    Parameters
    ----------
    files
        The result files of the set.
    statuses
        Each result CSV -> the status column it holds.
    command_line
        The exact command line.
    options
        Every option after defaults (a parsed Namespace or a mapping).
    subject
        The [`subject_record`][limbmodel.io.run_record.subject_record].
    trial_path, trial_sha256, frames
        The trial's path, the SHA-256 of the exact bytes read, and its number of frames.
    started_utc
        Start time, ISO 8601, UTC.
    wall_s
        Wall time, s.
    versions
        Library versions of the process that computed the results (default: this one's).
    directory
        Where ``files`` are already written (e.g. the staging directory): adds their sizes and SHA-256.
    conditioning
        ``ConditioningRecord.to_json()`` of the analysis (cut-offs per channel, flagged frames, r1z spread;
        None if the trial was not conditioned).

    Returns
    -------
    dict
        The record, as run.json holds it.
    """
    digests = {} if directory is None else {"file_digests": file_digests(directory, files)}
    return {
        **digests,
        "conditioning": None if conditioning is None else json_value(conditioning),
        "record_format": RECORD_FORMAT,
        "limbmodel_version": (versions or library_versions())["limbmodel"],
        "versions": dict(versions or library_versions()),
        "command_line": list(command_line),
        "options": options_record(options),
        "subject": dict(subject),
        "trial": {
            "path": None if trial_path is None else os.fspath(trial_path),
            "sha256": trial_sha256,
            "frames": frames,
        },
        "results": result_file_counts(statuses),
        "files": sorted([*files, RUN_RECORD]),
        "started_utc": started_utc,
        "wall_s": round(wall_s, 6),
    }


def write_run_record(directory: str | os.PathLike[str], record: Mapping[str, Any]) -> Path:
    """Write a record as ``directory/run.json``, atomically (UTF-8, sorted keys).

    Parameters
    ----------
    directory
        The result folder (or its staging directory).
    record
        The record, from [`build_run_record`][limbmodel.io.run_record.build_run_record].

    Returns
    -------
    pathlib.Path
        The file written.
    """
    path = Path(directory) / RUN_RECORD
    atomic_write_text(path, json.dumps(record, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return path


def read_run_record(directory: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The run record in a result folder.

    Parameters
    ----------
    directory
        The result folder.

    Returns
    -------
    dict or None
        The record, or None if there is none or it is unreadable.
    """
    try:
        with open(Path(directory) / RUN_RECORD, encoding="utf-8") as f:
            record = json.load(f)
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None
