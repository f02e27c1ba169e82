"""run_batch: many trials, each into its own result folder, and a summary.csv (the ``batch`` command's API)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from limbmodel.batch.local import default_jobs, run_in_pool, run_in_process
from limbmodel.batch.plan import BAD_INPUT, PENDING, SKIPPED, PlannedTrial, plan_batch
from limbmodel.batch.progress import TrialProgress
from limbmodel.batch.summary import TrialSummary, write_summary
from limbmodel.batch.worker import TrialJob, TrialOutcome
from limbmodel.errors import LimbModelError, OutputBusyError, OutputError, ResultsExistError
from limbmodel.io import files, run_record
from limbmodel.names import DEFAULT_ACTUATORS, DEFAULT_SINGULAR_COND

EXIT_OK, EXIT_FLAGGED, EXIT_BAD_INPUT, EXIT_OUTPUT_FAILED, EXIT_INTERNAL_ERROR = 0, 1, 2, 3, 4


@dataclass
class BatchReport:
    """What a batch did: one :class:`TrialSummary` per trial (command-line order) and summary.csv's path."""

    trials: list[TrialSummary]
    summary_path: Path
    notes: list[str]

    @property
    def exit_code(self) -> int:
        """The worst of the trials' exit codes (0 ok, 1 frames flagged, 2 bad input, 3 output failed, 4 error)."""
        return max((t.exit_code for t in self.trials), default=EXIT_OK)

    def describe(self) -> str:
        """One line: how many trials ended in each status, and where the summary is."""
        counts = Counter(t.status for t in self.trials)
        states = ", ".join(f"{n} {s}" for s, n in counts.items())
        return f"batch: {len(self.trials)} trials ({states}); summary in {self.summary_path}"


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

    ``analysis``: keyword arguments of :func:`limbmodel.analyze` (actuators, load_scales, weights,
    bounds, singular_cond, params...); ``subject`` (a TOML file) sets ``params`` (default the paper's).
    Every trial is read and checked first; a bad one is reported in the summary, the others run.
    ``jobs`` trials run at once in a local process pool (default: the CPU cores), or on the
    dask.distributed cluster at ``scheduler``. ``resume`` skips a trial whose folder's run.json
    shows the same trial bytes, options and subject. ``options`` (default: ``analysis``, ``subject``
    and ``plots``) and ``command_line`` go into each run.json. ``interrupt`` is called between
    steps and may raise (KeyboardInterrupt) to stop: committed trial folders stay, nothing is
    half-written, and summary.csv is left as it was. Only this process writes files.
    """
    from limbmodel.model.params import PAPER
    from limbmodel.model.subject import read_subject
    from limbmodel.pipeline import check_options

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
    options_json = run_record.options_record(options)
    subject_json = run_record.subject_record(subject, analysis["params"])
    planned, notes = plan_batch(trials, out, options_json, subject_json["sha256"], overwrite, resume, check)
    for note in notes:
        print(f"limbmodel: note: {note}", file=sys.stderr)

    rows: dict[str, TrialSummary] = {}
    for p in planned:
        if p.state == BAD_INPUT:
            rows[p.folder] = TrialSummary(p.path, p.folder, "bad_input", EXIT_BAD_INPUT, p.frames, message=p.message)
        elif p.state == SKIPPED:
            previous = run_record.read_run_record(out / p.folder) or {}
            counts = previous.get("results", {})
            rows[p.folder] = TrialSummary(p.path, p.folder, "skipped", EXIT_OK, p.frames, counts, p.message)
    todo = [p for p in planned if p.state == PENDING]
    by_folder = {p.folder: p for p in todo}
    job_list = [TrialJob(p.folder, p.trial, analysis) for p in todo]
    writer = _TrialWriter(out, plots, report, overwrite, command_line or [], options, subject_json, check)
    progress = TrialProgress(len(job_list), quiet=quiet)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create output directory '{out}': {e.strerror or e}") from e
    if scheduler is not None:
        from limbmodel.batch.dask_backend import run_on_dask

        outcomes = run_on_dask(job_list, scheduler, check)
    else:
        n = jobs or default_jobs()
        outcomes = run_in_process(job_list, check) if n == 1 or len(job_list) <= 1 else run_in_pool(job_list, n, check)
    for job, outcome in outcomes:
        rows[job.folder] = writer.write(by_folder[job.folder], outcome)
        progress.advance(job.folder)
    check()
    ordered = [rows[p.folder] for p in planned]
    return BatchReport(ordered, write_summary(out, ordered), notes)


class _TrialWriter:
    """Writes one finished trial's result set (a ResultSet per folder) and says how it went."""

    def __init__(self, out, plots, report, overwrite, command_line, options, subject_json, check):
        self.out, self.plots, self.report, self.overwrite, self.check = out, plots or report, report, overwrite, check
        self.command_line, self.options, self.subject_json = list(command_line), options, subject_json

    def write(self, planned: PlannedTrial, outcome: TrialOutcome | BaseException) -> TrialSummary:
        def row(status: str, code: int, message: str = "", counts=None, wall_s=None) -> TrialSummary:
            return TrialSummary(planned.path, planned.folder, status, code, planned.frames, counts or {}, message,
                                wall_s)  # fmt: skip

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
        with files.ResultSet(self.out / planned.folder, [*names, run_record.RUN_RECORD], self.overwrite) as rs:
            files.write_results(result, rs.stage, before_each=before_each)
            if self.plots:
                from limbmodel.report.markdown import write_figures_and_report

                write_figures_and_report(result, rs.stage, with_report=self.report, before_each=before_each)
            record = run_record.build_run_record(
                files=names, statuses=files.output_statuses(result), command_line=self.command_line,
                options=self.options,
                subject=self.subject_json, trial_path=planned.path, trial_sha256=planned.sha256 or "",
                frames=len(result.trial), started_utc=outcome.started_utc,
                wall_s=outcome.compute_s + time.perf_counter() - t0, versions=outcome.versions,
            )  # fmt: skip
            run_record.write_run_record(rs.stage, record)
            self.check()
            rs.commit()
        return record
