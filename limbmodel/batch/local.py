"""Trials on this machine: in this process (one job at a time), or a local process pool.

Each backend yields ``(job, outcome)`` as trials finish, where outcome is a
:class:`~limbmodel.batch.worker.TrialOutcome` or the exception the job raised; the caller (the
parent process) writes the files. ``check`` is called while waiting: it raises to interrupt.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from limbmodel.batch.worker import TrialJob, TrialOutcome, run_job

Outcomes = Iterator[tuple[TrialJob, "TrialOutcome | BaseException"]]

POOL_ATTEMPTS = 2
"""Times a trial is started when its worker process dies (the second time in a pool of its own)."""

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


def _worker_init(environment: dict[str, str]) -> None:
    """A pool worker takes the parent's environment as it is now (a spawned one would have it, a fork
    server's dates from its start), leaves Ctrl-C to the parent (which stops the pool) and dies by SIGTERM."""
    os.environ.clear()
    os.environ.update(environment)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)


def _context() -> multiprocessing.context.BaseContext:
    """fork where there is one: workers start with Pinocchio already imported (the parent has it).

    A pool is created only between trial writes, when the parent holds no result-set lock, so a
    forked worker inherits no lock; elsewhere (macOS, Windows) spawn.
    """
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() and sys.platform == "linux" else "spawn"
    return multiprocessing.get_context(method)


def _stop(pool: ProcessPoolExecutor, now: bool) -> None:
    """Shut the pool down: after the last job, cleanly; ``now`` (interrupted), cancel queued jobs and end the
    worker processes it started (a worker ended while sending a result can leave the pool's manager thread
    waiting, so this is for interrupts only)."""
    if not now:
        pool.shutdown(wait=True)
        return
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5)


def run_in_pool(jobs: Sequence[TrialJob], n_workers: int, check: Callable[[], None]) -> Outcomes:
    """The jobs on a local process pool of ``n_workers``; each job runs whole in one worker.

    If a worker process dies, the pool breaks: every job it had not finished is started once
    more, each in a pool of its own (``n_workers`` at a time), so a trial that kills its worker
    again is told apart from the others and reported as :class:`WorkerDiedError`.
    """
    pool = _pool(min(n_workers, len(jobs)))
    broken = yield from _run(jobs, [pool] * len(jobs), check)
    for start in range(0, len(broken), n_workers):
        chunk = broken[start : start + n_workers]
        died = yield from _run(chunk, [_pool(1) for _ in chunk], check)
        for job in died:
            yield job, WorkerDiedError(f"the worker process died on each of {POOL_ATTEMPTS} attempts")


def _pool(n_workers: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(
        max_workers=n_workers, mp_context=_context(), initializer=_worker_init, initargs=(dict(os.environ),)
    )


def _run(jobs: Sequence[TrialJob], pools: Sequence[ProcessPoolExecutor], check: Callable[[], None]):
    """Run ``jobs[i]`` on ``pools[i]``; yield outcomes as they come; return the jobs whose pool broke."""
    broken: list[TrialJob] = []
    try:
        futures: dict[Future, TrialJob] = {p.submit(run_job, job): job for job, p in zip(jobs, pools, strict=True)}
        order = {f: i for i, f in enumerate(futures)}
        pending = set(futures)
        while pending:
            check()
            done, pending = wait(pending, timeout=_POLL_S, return_when=FIRST_COMPLETED)
            for f in sorted(done, key=order.__getitem__):
                error = f.exception()
                if isinstance(error, BrokenProcessPool):
                    broken.append(futures[f])
                else:
                    yield futures[f], error if error is not None else f.result()
    except BaseException:
        for pool in dict.fromkeys(pools):
            _stop(pool, now=True)
        raise
    for pool in dict.fromkeys(pools):
        _stop(pool, now=False)
    return broken
