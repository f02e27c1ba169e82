"""Planning a batch: folder names, and every trial read and checked before any work starts."""

from __future__ import annotations

import hashlib
import os
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from limbmodel.batch.summary import SUMMARY
from limbmodel.errors import LimbModelError
from limbmodel.io.files import is_result_file
from limbmodel.io.run_record import RUN_RECORD, analysis_options, file_sha256, read_run_record
from limbmodel.io.trial import Trial, read_trial

PENDING, BAD_INPUT, SKIPPED, EXISTS = "pending", "bad_input", "skipped", "exists"


@dataclass
class PlannedTrial:
    """One trial of a batch: its file, its output folder's name, and (once read) its arrays and SHA-256.

    ``state`` is 'pending' (to analyse), 'bad_input' (``message`` says why), 'skipped' (``--resume``: up to
    date) or 'exists' (its folder holds results that may not be replaced: ``message`` says why).
    """

    path: Path
    folder: str
    trial: Trial | None = None
    sha256: str | None = None
    state: str = PENDING
    message: str = ""

    @property
    def frames(self) -> int | None:
        """Number of samples, once read."""
        return None if self.trial is None else len(self.trial)


def _folder_name(stem: str) -> str:
    """The folder name of a trial stem: one that cannot leave ``--out`` nor be taken for limbmodel's own entries.

    A stem that is empty, starts with '.' (``.`` and ``..`` from files named ``..csv`` and ``...csv``,
    hidden names, and every name limbmodel gives its lock files, staging folders and temporary
    files) or is the batch's summary file gets a leading '_'. Folder names therefore never start
    with '.', and limbmodel's own names always do.
    """
    return f"_{stem}" if not stem or stem.startswith(".") or stem == SUMMARY else stem


def folder_names(paths: Sequence[str | os.PathLike[str]]) -> tuple[list[str], list[str]]:
    """One output folder name per trial (its file stem, made safe by :func:`_folder_name`) and notes on names changed.

    A name used by several trials is kept for the first (command-line order); the later ones get
    ``-2``, ``-3``... (the first suffix not already taken): the same list always gives the same names.
    """
    stems = [Path(p).stem for p in paths]
    safe = [_folder_name(s) for s in stems]
    taken = set(safe)
    seen: Counter[str] = Counter()
    names, notes = [], []
    for path, stem, name in zip(paths, stems, safe, strict=True):
        if name != stem:
            notes.append(f"'{stem}' cannot be a folder name: {os.fspath(path)} is written to folder '{name}'")
        seen[name] += 1
        if seen[name] == 1:
            names.append(name)
            continue
        i = seen[name]
        while f"{name}-{i}" in taken:
            i += 1
        unique = f"{name}-{i}"
        taken.add(unique)
        names.append(unique)
        notes.append(f"trials share the name '{name}': {os.fspath(path)} is written to folder '{unique}'")
    return names, notes


def stale_reason(folder: Path, sha256: str, options: Mapping[str, Any], subject_sha256: str | None) -> str | None:
    """Why ``folder`` is not a complete result set made from these trial bytes, options and subject (None if it is).

    Every file run.json lists must be there with the size and SHA-256 run.json records for it; a
    run.json that records no sizes (an older limbmodel's) is not trusted.
    """
    record = read_run_record(folder)
    if record is None:
        return "it has no readable run.json"
    try:
        if record["trial"]["sha256"] != sha256:
            return "they were made from other trial bytes"
        before, now = analysis_options(record["options"]), analysis_options(options)
        if before != now:
            changed = sorted(k for k in before.keys() | now.keys() if before.get(k) != now.get(k))
            return f"they were made with other options ({', '.join(changed)})"
        if record["subject"]["sha256"] != subject_sha256:
            return "they were made for another subject"
        listed = [str(name) for name in record["files"]]
        digests = record.get("file_digests")
    except (KeyError, TypeError, AttributeError):
        return "its run.json lacks the trial, options, subject or files"
    missing = [name for name in listed if not (folder / name).is_file()]
    if missing:
        return f"result file {', '.join(repr(n) for n in missing)} listed in its run.json is missing"
    if not isinstance(digests, dict):
        return "its run.json records no file sizes (an older limbmodel wrote it)"
    for name in listed:
        if name == RUN_RECORD:
            continue
        expected = digests.get(name)
        if not isinstance(expected, dict):
            return f"its run.json records no size for {name!r}"
        try:
            size = os.path.getsize(folder / name)
            if size != expected.get("bytes"):
                return f"result file {name!r} has {size} bytes where its run.json records {expected.get('bytes')}"
            if file_sha256(folder / name) != expected.get("sha256"):
                return f"result file {name!r} differs from its run.json record (SHA-256)"
        except OSError as e:
            return f"result file {name!r} cannot be read ({e.strerror or e})"
    return None


def plan_batch(
    paths: Sequence[str | os.PathLike[str]],
    out: Path,
    options: Mapping[str, Any],
    subject_sha256: str | None,
    overwrite: bool,
    resume: bool,
    interrupt: Callable[[], None] | None = None,
) -> tuple[list[PlannedTrial], list[str]]:
    """Read and check every trial; decide which to analyse, skip (``resume``), report as bad input, or refuse
    (its folder holds results, and no ``overwrite``).

    ``options`` is the run record's option set (JSON), compared with each folder's run.json on
    ``resume``. Returns the planned trials (in the given order) and notes on renamed folders.
    """
    names, notes = folder_names(paths)
    planned = []
    for path, name in zip(paths, names, strict=True):
        if interrupt is not None:
            interrupt()
        p = PlannedTrial(Path(path), name)
        digest = hashlib.sha256()
        try:
            p.trial = read_trial(p.path, digest=digest, inputs=options.get("inputs"))  # --inputs
        except LimbModelError as e:
            p.state, p.message = BAD_INPUT, str(e)
            planned.append(p)
            continue
        p.sha256 = digest.hexdigest()
        folder = out / name
        stale = stale_reason(folder, p.sha256, options, subject_sha256) if resume else None
        if resume and stale is None:
            p.state, p.message = SKIPPED, "up to date (same trial bytes, options and files as in its run.json)"
        elif not overwrite and folder.is_dir() and any(is_result_file(n) for n in os.listdir(folder)):
            p.state = EXISTS
            p.message = f"'{folder}' already holds results" + (f" that are not up to date: {stale}" if resume else "")
        planned.append(p)
    return planned, notes
