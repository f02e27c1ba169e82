"""The work of one trial, run wherever the batch runs it (this process, a local pool, a Dask worker).

A job carries the trial's arrays (this process, Dask: workers need no shared filesystem), or its path
and the SHA-256 of the bytes the batch checked (the local pool: the worker reads the trial itself, so
only a few hundred bytes go down the pipe); it returns arrays.

Test hook: if the environment variable ``LIMBMODEL_TEST_WORKER_EXIT`` holds ``FOLDER`` the process
running that trial's job exits at once (``os._exit(70)``) on every attempt; ``FOLDER:MARKER``
exits only on the first attempt (the one that creates the file MARKER); ``FOLDER@PATH`` waits
until PATH exists (at most :data:`TEST_EXIT_WAIT_S`) before exiting, so a test can order the kill
after another trial's files are written. Several entries are separated by commas. The tests use it
to kill a worker mid-trial deterministically; it has no other use.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from limbmodel.io.run_record import library_versions, utc_now

if TYPE_CHECKING:
    from limbmodel.io.trial import Trial
    from limbmodel.pipeline import Progress, TrialAnalysis

TEST_EXIT_HOOK = "LIMBMODEL_TEST_WORKER_EXIT"
TEST_EXIT_WAIT_S = 120.0


@dataclass(frozen=True)
class TrialJob:
    """One trial to analyse: its output folder's name, ``analyze``'s keyword arguments, and the trial:
    its arrays, or (``trial`` None) its file and the SHA-256 its bytes must still have, and the 3 input
    coordinates to read from it where it is ambiguous (``--inputs``; None: its own)."""

    folder: str
    trial: Trial | None
    analysis: Mapping[str, Any] = field(default_factory=dict)
    path: Path | None = None
    sha256: str | None = None
    inputs: str | None = None

    def load(self) -> Trial:
        """The trial: its arrays, or the file read again (a TrialFormatError if its bytes changed since)."""
        if self.trial is not None:
            return self.trial
        import hashlib

        from limbmodel.errors import InvalidParameterError, TrialFormatError
        from limbmodel.io.trial import read_trial

        if self.path is None:
            raise InvalidParameterError("a TrialJob needs the trial's arrays or its path")
        digest = hashlib.sha256()
        trial = read_trial(self.path, digest=digest, inputs=self.inputs)
        if self.sha256 is not None and digest.hexdigest() != self.sha256:
            raise TrialFormatError(
                str(self.path), "the file changed after the batch checked it (its SHA-256 differs); run the batch again"
            )
        return trial


@dataclass(frozen=True)
class TrialOutcome:
    """A job's results: the analysis, the worker's library versions, when it started (UTC) and its seconds."""

    folder: str
    result: TrialAnalysis
    versions: dict[str, str | None]
    started_utc: str
    compute_s: float


def run_job(job: TrialJob, progress: Progress | None = None) -> TrialOutcome:
    """Analyse one trial (the whole displacement walk in this process: continuation is never split)."""
    _test_exit_hook(job.folder)
    from limbmodel.pipeline import analyze

    started, t0 = utc_now(), time.perf_counter()
    result = analyze(job.load(), **job.analysis, progress=progress)
    return TrialOutcome(job.folder, result, library_versions(), started, time.perf_counter() - t0)


def _test_exit_hook(folder: str) -> None:
    """The test hook of the module docstring."""
    for entry in os.environ.get(TEST_EXIT_HOOK, "").split(","):
        head, _, after = entry.partition("@")
        name, _, marker = head.partition(":")
        if name != folder:
            continue
        if marker:
            try:
                os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                return  # not the first attempt
        deadline = time.monotonic() + TEST_EXIT_WAIT_S
        while after and not os.path.exists(after) and time.monotonic() < deadline:
            time.sleep(0.01)  # polls for the file the test named: the kill comes after it, whatever the timing
        os._exit(70)
