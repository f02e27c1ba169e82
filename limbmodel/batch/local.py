"""Trials on this machine: in this process (one job at a time), or a local process pool.

Each backend yields ``(job, outcome)`` as trials finish, where outcome is a
:class:`~limbmodel.batch.worker.TrialOutcome` or the exception the job raised; the caller (the
parent process) writes the files. ``check`` is called while waiting: it raises to interrupt.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from limbmodel.batch.worker import TrialJob, TrialOutcome, run_job

Outcomes = Iterator[tuple[TrialJob, "TrialOutcome | BaseException"]]

POOL_ATTEMPTS = 2
"""Times a trial is started in a pool whose worker process died (the pool is rebuilt in between)."""

_POLL_S = 0.2


class WorkerDiedError(RuntimeError):
    """The process analysing a trial died (killed, out of memory) on every attempt."""


def default_jobs() -> int:
    """The number of CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return os.cpu_count() or 1


def run_in_process(jobs: Sequence[TrialJob], check: Callable[[], None]) -> Outcomes:
    """One job after another in this process; ``check`` also runs between frames."""
    for job in jobs:
        check()
        try:
            outcome: TrialOutcome | BaseException = run_job(job, progress=lambda *_: check())
        except Exception as e:
            outcome = e
        yield job, outcome


def _worker_init() -> None:
    """A pool worker leaves Ctrl-C to the parent (which stops the pool) and dies by SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)


def _context() -> multiprocessing.context.BaseContext:
    """forkserver where there is one: workers inherit no open files (result-set locks) from the parent."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["limbmodel.batch.worker", "limbmodel.pipeline"])
    return ctx


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop the pool now: cancel queued jobs and end the worker processes it started."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5)


def run_in_pool(jobs: Sequence[TrialJob], n_workers: int, check: Callable[[], None]) -> Outcomes:
    """The jobs on a local process pool of ``n_workers``; each job runs whole in one worker.

    If a worker process dies, the pool breaks and every unfinished job is started again in a
    new pool, up to :data:`POOL_ATTEMPTS` times; then it is reported as :class:`WorkerDiedError`.
    """
    remaining = list(jobs)
    for attempt in range(1, POOL_ATTEMPTS + 1):
        broken: list[TrialJob] = []
        pool = ProcessPoolExecutor(max_workers=min(n_workers, len(remaining)), mp_context=_context(),
                                   initializer=_worker_init)  # fmt: skip
        try:
            futures: dict[Future, TrialJob] = {pool.submit(run_job, job): job for job in remaining}
            pending = set(futures)
            while pending:
                check()
                done, pending = wait(pending, timeout=_POLL_S, return_when=FIRST_COMPLETED)
                for f in sorted(done, key=lambda f: remaining.index(futures[f])):
                    error = f.exception()
                    if isinstance(error, BrokenProcessPool):
                        broken.append(futures[f])
                    else:
                        yield futures[f], error if error is not None else f.result()
        finally:
            _stop(pool)
        if not broken:
            return
        if attempt == POOL_ATTEMPTS:
            for job in broken:
                yield job, WorkerDiedError(f"the worker process died on each of {POOL_ATTEMPTS} attempts")
            return
        remaining = broken
