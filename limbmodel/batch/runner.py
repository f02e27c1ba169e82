"""run_batch: many trials, each into its own result folder, and a summary.csv (the ``batch`` command's API)."""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from limbmodel.batch.local import default_jobs, run_in_pool, run_in_process
from limbmodel.batch.plan import BAD_INPUT, EXISTS, PENDING, SKIPPED, PlannedTrial, plan_batch
from limbmodel.batch.progress import TrialProgress
from limbmodel.batch.summary import SUMMARY, TrialSummary, write_summary
from limbmodel.batch.worker import TrialJob, TrialOutcome
from limbmodel.errors import (
    InvalidParameterError,
    KernelMismatchError,
    LimbModelError,
    OutputBusyError,
    OutputError,
    ResultsExistError,
)
from limbmodel.io import files, run_record
from limbmodel.names import DEFAULT_ACTUATORS, DEFAULT_SINGULAR_COND

EXIT_OK, EXIT_FLAGGED, EXIT_BAD_INPUT, EXIT_OUTPUT_FAILED, EXIT_INTERNAL_ERROR = 0, 1, 2, 3, 4


@dataclass
class BatchReport:
    """What a batch did.

    Attributes
    ----------
    trials
        One `TrialSummary` per trial, in command-line order.
    summary_path
        The path of summary.csv.
    notes
        Notes for the user (e.g. two trials with the same stem).
    summary_error
        Why summary.csv could not be written ('' when it was): the trial folders are written all the same, and
        the exit code is then at least 3.
    """

    trials: list[TrialSummary]
    summary_path: Path
    notes: list[str]
    summary_error: str = ""

    @property
    def exit_code(self) -> int:
        """The worst of the trials' exit codes (0 ok, 1 frames flagged, 2 bad input, 3 output failed, 4 error),
        and 3 if summary.csv could not be written."""
        worst = max((t.exit_code for t in self.trials), default=EXIT_OK)
        return max(worst, EXIT_OUTPUT_FAILED) if self.summary_error else worst

    def describe(self) -> str:
        """One line: how many trials ended in each status, and where the summary is (or why it is not)."""
        counts = Counter(t.status for t in self.trials)
        states = ", ".join(f"{n} {s}" for s, n in counts.items())
        if self.summary_error:
            written = sum(t.status in ("ok", "flagged") for t in self.trials)
            return (
                f"batch: {len(self.trials)} trials ({states}); {written} trial folders written in "
                f"{self.summary_path.parent}, but summary.csv could not be written: {self.summary_error}"
            )
        return f"batch: {len(self.trials)} trials ({states}); summary in {self.summary_path}"


REFUSED_SHOWN = 5
"""Folders named in the message of a batch refused for existing results (the rest are counted)."""


def check_backend(jobs: int | None, scheduler: str | None) -> None:
    """``jobs`` (``--jobs``) is a whole number >= 1 and is not given with ``scheduler`` (``--scheduler``), whose
    address has a valid form (the API's and the command line's one rule)."""
    from limbmodel.batch.dask_backend import check_address

    if jobs is not None and scheduler is not None:
        raise InvalidParameterError(
            "--jobs and --scheduler exclude each other: the cluster decides how many run at once"
        )
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise InvalidParameterError(f"--jobs must be a whole number >= 1, got {jobs!r}")
    if scheduler is not None:
        check_address(scheduler)


def _refusal(refused: Sequence[PlannedTrial], total: int, resume: bool) -> ResultsExistError:
    """The error of a batch refused because trial folders hold results and --overwrite was not given."""
    shown = "; ".join(p.message for p in refused[:REFUSED_SHOWN])
    more = f"; and {len(refused) - REFUSED_SHOWN} more" if len(refused) > REFUSED_SHOWN else ""
    hint = "" if resume else " (or --resume to keep those made from the same trial bytes, options and subject)"
    return ResultsExistError(
        f"{len(refused)} of {total} trial folders already hold results, so nothing was written and summary.csv "
        f"is unchanged: {shown}{more}. Pass --overwrite to replace them{hint}"
    )


def _skipped_row(planned: PlannedTrial, out: Path) -> TrialSummary:
    """A trial skipped by --resume, with its real outcome read from its run.json: status, exit code, counts."""
    previous = run_record.read_run_record(out / planned.folder) or {}
    results = previous.get("results")
    counts = {
        str(stem): c for stem, c in (results.items() if isinstance(results, dict) else ())
        if isinstance(c, dict) and isinstance(c.get("ok"), int) and isinstance(c.get("flagged"), int)
    }  # fmt: skip
    wall_s = previous.get("wall_s")
    wall_s = float(wall_s) if isinstance(wall_s, (int, float)) and not isinstance(wall_s, bool) else None
    flagged = {stem: c["flagged"] for stem, c in counts.items() if c["flagged"]}
    where = ", ".join(f"{stem} {n}" for stem, n in flagged.items())
    outcome = f"recorded outcome: flagged (flagged frames: {where})" if flagged else "recorded outcome: ok"
    return TrialSummary(planned.path, planned.folder, "skipped", EXIT_FLAGGED if flagged else EXIT_OK, planned.frames,
                        counts, f"{planned.message}; {outcome}", wall_s)  # fmt: skip


def _holding_root_lock(run: Callable[..., BatchReport]) -> Callable[..., BatchReport]:
    """``run`` (:func:`run_batch`) with the batch root's :class:`~limbmodel.io.files.OutputLock` held throughout.

    No other run can then swap the root (an ``analyze --out`` into it, exit 2) while trial folders
    are written inside it; each trial folder also takes its own lock.
    """

    @functools.wraps(run)
    def locked(trials: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], **kwargs: Any) -> BatchReport:
        with files.OutputLock(out, check_inside=False):
            return run(trials, out, **kwargs)

    return locked


@_holding_root_lock
def run_batch(
    trials: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    *,
    analysis: Mapping[str, Any] | None = None,
    subject: str | os.PathLike[str] | None = None,
    plots: bool = False,
    report: bool = False,
    overwrite: bool = False,
    resume: bool = False,
    jobs: int | None = None,
    scheduler: str | None = None,
    options: argparse.Namespace | Mapping[str, Any] | None = None,
    command_line: Sequence[str] | None = None,
    quiet: bool = True,
    interrupt: Callable[[], None] | None = None,
) -> BatchReport:
    """Analyse every trial into ``out/<trial stem>/`` (the files of ``analyze``, run.json included); write summary.csv.

    Every trial is read and checked first; a bad one is reported in the summary, the others run. If a trial's
    folder already holds results and ``overwrite`` is not given (and, with ``resume``, they are not up to date),
    the whole batch is refused before anything is written: ResultsExistError naming each such folder and why,
    summary.csv unchanged. A compiled kernel that does not match the installed Pinocchio refuses the batch up
    front (KernelMismatchError).

    Parameters
    ----------
    trials
        The trial CSV files.
    out
        The output directory: one folder per trial, and summary.csv.
    analysis
        Keyword arguments of [`analyze`][limbmodel.pipeline.analyze] (actuators, load_scales, weights, bounds,
        singular_cond, params...).
    subject
        A subject TOML file; sets ``params`` (default the paper's subject).
    plots, report
        Also write the figures; also report.md with the figures.
    overwrite
        Replace result files already there.
    resume
        Skip a trial whose folder's run.json shows the same trial bytes, options and subject, and whose files
        have the sizes and SHA-256 it records; the skipped trial keeps its recorded outcome (exit code 1 if it
        had flagged frames).
    jobs
        Trials analysed at once in a local process pool (default: the CPU cores). Not with ``scheduler``
        (InvalidParameterError).
    scheduler
        Address of a dask.distributed scheduler to run the trials on instead.
    options, command_line
        What goes into each run.json (default options: ``analysis``, ``subject`` and ``plots``).
    quiet
        No progress bar.
    interrupt
        Called between steps; may raise (KeyboardInterrupt) to stop: committed trial folders stay (the
        exception's ``written`` attribute lists them), nothing is half-written, the pool's workers are killed,
        and summary.csv is left as it was.

    Returns
    -------
    BatchReport
        Each trial's summary row (``.trials``) and the worst of their exit codes (``.exit_code``).
    """
    from limbmodel.model.kernel import kernel_module
    from limbmodel.model.params import PAPER
    from limbmodel.model.subject import read_subject
    from limbmodel.pipeline import check_options

    check_backend(jobs, scheduler)
    check = interrupt or (lambda: None)
    out = Path(os.path.abspath(out))
    if out.exists() and not out.is_dir():
        raise OutputError(f"output '{out}' exists and is not a directory")
    analysis = dict(analysis or {})
    analysis["params"] = read_subject(subject) if subject is not None else analysis.get("params", PAPER)
    check_options(analysis.get("actuators", DEFAULT_ACTUATORS), analysis.get("load_scales", (1.0,)),
                  analysis.get("bounds"), analysis.get("singular_cond", DEFAULT_SINGULAR_COND))  # fmt: skip
    if options is None:
        options = {
            **{k: v for k, v in analysis.items() if k != "params"},
            "subject": subject,
            "plots": plots,
            "report": report,
        }
    kernel_module()  # a kernel built for another Pinocchio refuses the whole batch, not each trial
    options_json = run_record.options_record(options)
    subject_json = run_record.subject_record(subject, analysis["params"])
    planned, notes = plan_batch(trials, out, options_json, subject_json["sha256"], overwrite, resume, check)
    for note in notes:
        print(f"limbmodel: note: {note}", file=sys.stderr)
    refused = [p for p in planned if p.state == EXISTS]
    if refused:
        raise _refusal(refused, len(planned), resume)

    rows: dict[str, TrialSummary] = {}
    for p in planned:
        if p.state == BAD_INPUT:
            rows[p.folder] = TrialSummary(p.path, p.folder, "bad_input", EXIT_BAD_INPUT, p.frames, message=p.message)
        elif p.state == SKIPPED:
            rows[p.folder] = _skipped_row(p, out)
    todo = [p for p in planned if p.state == PENDING]
    by_folder = {p.folder: p for p in todo}
    n = jobs or default_jobs()
    in_pool = scheduler is None and n > 1 and len(todo) > 1
    # A pool worker reads its own trial (a few hundred bytes down the pipe, not the arrays); elsewhere the arrays go.
    job_list = [
        TrialJob(p.folder, None, analysis, p.path, p.sha256, options_json.get("inputs")) if in_pool
        else TrialJob(p.folder, p.trial, analysis)
        for p in todo
    ]
    writer = _TrialWriter(out, plots, report, overwrite, command_line or [], options, subject_json, check)
    progress = TrialProgress(len(job_list), quiet=quiet)
    if scheduler is not None and job_list:
        from limbmodel.batch.dask_backend import check_reachable

        check_reachable(scheduler)  # before anything is written
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create output directory '{out}': {e.strerror or e}") from e
    if scheduler is not None and job_list:  # every trial skipped or bad: no need of the cluster
        from limbmodel.batch.dask_backend import run_on_dask

        outcomes = run_on_dask(job_list, scheduler, check)
    else:
        outcomes = run_in_pool(job_list, n, check) if in_pool else run_in_process(job_list, check)
    try:
        with contextlib.closing(outcomes):  # an interrupt stops the workers now, not when the generator is freed
            for job, outcome in outcomes:
                rows[job.folder] = writer.write(by_folder[job.folder], outcome)
                progress.advance(job.folder)
        check()
    except KeyboardInterrupt as e:
        e.written = [f for f, r in rows.items() if r.status in ("ok", "flagged")]  # type: ignore[attr-defined]
        raise
    ordered = [rows[p.folder] for p in planned]
    try:
        summary_path = write_summary(out, ordered)
    except OutputError as e:  # the trial folders are written: say so, do not claim nothing changed
        return BatchReport(ordered, out / SUMMARY, notes, summary_error=str(e))
    return BatchReport(ordered, summary_path, notes)


class _TrialWriter:
    """Writes one finished trial's result set (a ResultSet per folder) and says how it went."""

    def __init__(self, out, plots, report, overwrite, command_line, options, subject_json, check):
        self.out, self.plots, self.report, self.overwrite, self.check = out, plots or report, report, overwrite, check
        self.command_line, self.options, self.subject_json = list(command_line), options, subject_json

    def write(self, planned: PlannedTrial, outcome: TrialOutcome | BaseException) -> TrialSummary:
        def row(status: str, code: int, message: str = "", counts=None, wall_s=None) -> TrialSummary:
            return TrialSummary(planned.path, planned.folder, status, code, planned.frames, counts or {}, message,
                                wall_s)  # fmt: skip

        if isinstance(outcome, KernelMismatchError):  # a worker's install, not the trial, is at fault
            return row("failed", EXIT_BAD_INPUT, f"{type(outcome).__name__}: {outcome}")
        if isinstance(outcome, LimbModelError):
            return row("bad_input", EXIT_BAD_INPUT, str(outcome))
        if isinstance(outcome, BaseException):
            return row("failed", EXIT_INTERNAL_ERROR, f"{type(outcome).__name__}: {outcome}")
        t0 = time.perf_counter()
        try:
            record = self._write_files(planned, outcome, t0)
        except (OutputBusyError, ResultsExistError) as e:
            return row("bad_input", EXIT_BAD_INPUT, str(e))
        except OutputError as e:
            return row("failed", EXIT_OUTPUT_FAILED, f"{e}; previous results untouched")
        except LimbModelError as e:
            return row("bad_input", EXIT_BAD_INPUT, str(e))
        failed = outcome.result.failed_frames(singular_is_failure=True)
        status, code = ("flagged", EXIT_FLAGGED) if failed else ("ok", EXIT_OK)
        return row(status, code, f"{failed} frames have no valid result" if failed else "", record["results"],
                   record["wall_s"])  # fmt: skip

    def _write_files(self, planned: PlannedTrial, outcome: TrialOutcome, t0: float) -> dict:
        result = outcome.result
        names = list(files.output_writers(result))
        if self.plots:
            from limbmodel.report.markdown import planned_report_files
            from limbmodel.report.plots import has_dynamics_comparison

            comparison = has_dynamics_comparison(result)
            muscles = bool(getattr(result, "muscles", None))
            names += planned_report_files(
                list(result.three), with_report=self.report, dynamics=comparison, muscles=muscles
            )
        before_each = lambda name: self.check()  # noqa: E731
        rs_args = (self.out / planned.folder, [*names, run_record.RUN_RECORD], self.overwrite)
        with files.ResultSet(*rs_args, parent_locked=True) as rs:  # run_batch holds the root's lock
            files.write_results(result, rs.stage, before_each=before_each)
            if self.plots:
                from limbmodel.report.markdown import write_figures_and_report

                write_figures_and_report(result, rs.stage, with_report=self.report, before_each=before_each,
                                         subject_path=self.subject_json["path"])  # fmt: skip
            record = run_record.build_run_record(
                files=names, statuses=files.output_statuses(result), command_line=self.command_line,
                options=self.options,
                subject=self.subject_json, trial_path=planned.path, trial_sha256=planned.sha256 or "",
                frames=len(result.trial), started_utc=outcome.started_utc,
                wall_s=outcome.compute_s + time.perf_counter() - t0, versions=outcome.versions, directory=rs.stage,
                conditioning=None if result.conditioning is None else result.conditioning.to_json(),
            )  # fmt: skip
            run_record.write_run_record(rs.stage, record)
            self.check()
            rs.commit()
        return record
