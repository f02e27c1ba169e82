"""Trials on this machine: in this process (one job at a time), or a local pool of worker processes.

Each backend yields ``(job, outcome)`` as trials finish, where outcome is a
:class:`~limbmodel.batch.worker.TrialOutcome` or the exception the job raised; the caller (the
parent process) writes the files. ``check`` is called while waiting: it raises to interrupt.

The pool is this module's own, not :class:`concurrent.futures.ProcessPoolExecutor`: each worker
process has a pipe of its own, gets one job at a time (the trial's path and SHA-256, a few hundred
bytes; the worker reads the trial itself) only when it is idle, and sends back one outcome. The
parent runs no thread, so nothing can be left blocked writing into a full pipe when a batch is
interrupted: on an interrupt the parent kills its workers (SIGKILL; they write no files) and
returns at once. A worker dies with its parent: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux,
and everywhere a check of its parent's pid while it waits for a job.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import multiprocessing
import os
import pickle
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import Connection, wait

from limbmodel.batch.worker import TrialJob, TrialOutcome, run_job
from limbmodel.errors import LimbModelError

Outcomes = Iterator[tuple[TrialJob, "TrialOutcome | BaseException"]]

POOL_ATTEMPTS = 2
"""Times a trial is started when its worker process dies (the second time in a new worker)."""

_POLL_S = 0.2
"""Seconds the parent waits for a worker between two interrupt checks."""
PARENT_CHECK_S = 1.0
"""Seconds an idle worker waits for a job between two checks that its parent is alive."""
_STOP_S = 5.0
"""Seconds a worker gets to exit after the last job before it is killed."""
_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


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


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to SIGKILL this process when its parent dies; exit now if the parent is already gone."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no usable libc: the pid check below and in the job loop remains
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(0)


def _worker_init(environment: dict[str, str], parent_pid: int) -> None:
    """A pool worker dies with its parent, takes the parent's environment as it is now (a spawned one would
    have it, a fork server's dates from its start), leaves Ctrl-C to the parent (which stops the pool) and
    dies by SIGTERM."""
    _die_with_parent(parent_pid)
    os.environ.clear()
    os.environ.update(environment)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)


def _picklable(outcome: TrialOutcome | BaseException) -> bytes:
    """The outcome pickled; an exception that does not survive pickling is replaced by one that does."""
    try:
        data = pickle.dumps(outcome, protocol=pickle.HIGHEST_PROTOCOL)
        pickle.loads(data)  # an exception with a custom __init__ pickles but may not unpickle
        return data
    except Exception as e:  # noqa: BLE001  (whatever it is, the parent must get an outcome)
        if isinstance(outcome, LimbModelError):
            replacement: BaseException = LimbModelError(str(outcome))
        elif isinstance(outcome, BaseException):
            replacement = RuntimeError(f"{type(outcome).__name__}: {outcome}")
        else:
            replacement = RuntimeError(f"the trial's results cannot be sent to the parent: {type(e).__name__}: {e}")
        return pickle.dumps(replacement, protocol=pickle.HIGHEST_PROTOCOL)


def _worker_main(conn: Connection, environment: dict[str, str], parent_pid: int) -> None:
    """A pool worker: one job at a time from ``conn``, its outcome back; ends on None, or when the parent dies."""
    _worker_init(environment, parent_pid)
    while True:
        while not conn.poll(PARENT_CHECK_S):
            if os.getppid() != parent_pid:
                os._exit(0)
        try:
            job = conn.recv()
        except (EOFError, OSError):
            os._exit(0)
        if job is None:
            return
        try:
            outcome: TrialOutcome | BaseException = run_job(job)
        except Exception as e:
            outcome = e
        try:
            conn.send_bytes(_picklable(outcome))
        except OSError:  # the parent is gone
            os._exit(0)


def _context() -> multiprocessing.context.BaseContext:
    """fork where there is one: workers start with Pinocchio already imported (the parent has it).

    Workers are started only between trial writes, when the parent holds no result-set lock, so a
    forked worker inherits no lock; elsewhere (macOS, Windows) spawn.
    """
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() and sys.platform == "linux" else "spawn"
    return multiprocessing.get_context(method)


class _Worker:
    """One worker process, its end of the pipe, and the job it is running (None when idle)."""

    def __init__(self, context: multiprocessing.context.BaseContext):
        self.conn, child = context.Pipe(duplex=True)
        self.process = context.Process(
            target=_worker_main, args=(child, dict(os.environ), os.getpid()), daemon=True, name="limbmodel-worker"
        )
        self.process.start()
        child.close()
        self.job: TrialJob | None = None

    def send(self, job: TrialJob) -> None:
        """Give the worker ``job`` (if it has died, its death is found, and counted, as the job's)."""
        self.job = job
        with contextlib.suppress(OSError):
            self.conn.send(job)

    def stop(self, now: bool) -> None:
        """End the process: ``now`` kill it (SIGKILL), else ask it to exit and kill it if it does not."""
        if not now:
            with contextlib.suppress(OSError):
                self.conn.send(None)
            self.process.join(timeout=_STOP_S)
        if self.process.is_alive():
            self.process.kill()
        self.process.join()
        self.conn.close()
        self.process.close()


def run_in_pool(jobs: Sequence[TrialJob], n_workers: int, check: Callable[[], None]) -> Outcomes:
    """The jobs on a local pool of ``n_workers`` processes; each job runs whole in one worker.

    A worker is given a job only when it is idle. If a worker dies while it runs a job, that job
    is started once more in a new worker; a trial that kills its worker on every attempt is
    reported as :class:`WorkerDiedError`, and the other trials run on. When the consumer stops
    early (an interrupt, an error) the workers are killed at once.
    """
    context = _context()
    queue = deque(jobs)
    attempts: dict[str, int] = {}
    workers: list[_Worker] = []
    finished = False
    try:
        while queue or any(w.job is not None for w in workers):
            check()
            while queue and len(workers) < min(n_workers, len(jobs)):
                workers.append(_Worker(context))
            for w in [w for w in workers if w.job is None][: len(queue)]:
                w.send(queue.popleft())
            busy = {w.conn: w for w in workers if w.job is not None}
            sentinels = {w.process.sentinel: w for w in busy.values()}
            ready = wait([*busy, *sentinels], timeout=_POLL_S)
            done = dict.fromkeys(busy[r] for r in ready if r in busy)  # a result first, even if it exited since
            done.update(dict.fromkeys(sentinels[r] for r in ready if r in sentinels))
            for w in done:
                job = w.job
                assert job is not None
                w.job = None
                try:
                    data = w.conn.recv_bytes()
                except (EOFError, OSError):  # the worker died before it sent the whole outcome
                    workers.remove(w)
                    w.stop(now=True)
                    attempts[job.folder] = attempts.get(job.folder, 0) + 1
                    if attempts[job.folder] < POOL_ATTEMPTS:
                        queue.appendleft(job)
                        continue
                    yield job, WorkerDiedError(f"the worker process died on each of {POOL_ATTEMPTS} attempts")
                    continue
                try:
                    outcome: TrialOutcome | BaseException = pickle.loads(data)
                except Exception as e:  # noqa: BLE001  (checked in the worker; a failure here is reported, not raised)
                    outcome = RuntimeError(f"the trial's outcome could not be read back: {type(e).__name__}: {e}")
                yield job, outcome
        finished = True
    finally:
        for w in workers:
            w.stop(now=not finished)
