"""Trials on an existing ``dask.distributed`` cluster (the optional ``[dask]`` extra).

The client (this process) has read and checked the trials; it sends each job (arrays, not
paths) to the cluster and gets the results back, so workers need no shared filesystem; only the
client writes files. A job that raises is retried once (``retries=1``). A job whose worker dies
is rescheduled by the scheduler up to its ``distributed.scheduler.allowed-failures`` setting
(Dask's default 3; set ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1`` where the scheduler
starts for "retry once"); after that it is reported failed (``KilledWorker``) and the batch goes on.
Dask counts a worker's death against every task that worker holds, running or queued behind it.
A trial that finished but whose result died with its worker before the client fetched it is
submitted again (up to :data:`LOST_RESUBMITS` times). Trials are prioritised in command-line order.
"""

from __future__ import annotations

import secrets
from collections import Counter
from collections.abc import Callable, Sequence
from types import ModuleType

from limbmodel.batch.local import Outcomes
from limbmodel.batch.worker import TrialJob, run_job
from limbmodel.errors import LimbModelError

DASK_MISSING = 'dask.distributed is not installed: pip install "limbmodel[dask]"'
CONNECT_TIMEOUT_S = 10.0
LOST_RESUBMITS = 3
"""Times a finished trial whose result was lost with its worker (before the client fetched it) is submitted again."""
_POLL_S = 0.5


class ClusterError(LimbModelError):
    """Dask is not installed, or the scheduler cannot be reached."""


def import_distributed() -> ModuleType:
    """The ``distributed`` package, or a ClusterError saying how to install it."""
    try:
        import distributed
    except ImportError:
        raise ClusterError(DASK_MISSING) from None
    return distributed


def run_on_dask(
    jobs: Sequence[TrialJob], address: str, check: Callable[[], None], connect_timeout_s: float = CONNECT_TIMEOUT_S
) -> Outcomes:
    """The jobs on the cluster whose scheduler is at ``address`` (e.g. tcp://HOST:8786), yielded as they finish."""
    distributed = import_distributed()
    check()
    try:
        client = distributed.Client(address, timeout=f"{connect_timeout_s}s", set_as_default=False)
    except Exception as e:  # a bad address (ValueError), a refused or timed-out connection (OSError)
        raise ClusterError(f"cannot reach the Dask scheduler at '{address}': {type(e).__name__}: {e}") from None
    run_id = secrets.token_hex(4)
    rank = {job.folder: i for i, job in enumerate(jobs)}
    futures: dict = {}  # every future submitted -> its job

    def submit(job: TrialJob):
        key = f"limbmodel-trial-{run_id}-{len(futures)}-{job.folder}"
        # Earlier trials first (higher priority): a worker runs its trials in command-line order.
        future = client.submit(run_job, job, key=key, retries=1, pure=False, priority=len(jobs) - rank[job.folder])
        futures[future] = job
        return future

    try:
        pending = [submit(job) for job in jobs]
        lost: Counter[str] = Counter()
        while pending:
            check()
            try:
                with client.as_current():  # wait() uses the current client; this one is not made the default
                    done, _ = distributed.wait(pending, timeout=_POLL_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue
            for f in [f for f in pending if f in done]:
                pending.remove(f)
                job = futures[f]
                if f.status == "lost" and lost[job.folder] < LOST_RESUBMITS:
                    lost[job.folder] += 1  # finished, but its worker died before the result was fetched
                    pending.append(submit(job))
                else:
                    yield job, _outcome(f)
                f.release()
    finally:
        if futures:
            client.cancel([f for f in futures if not f.done()])
        client.close()


def _outcome(future):
    """The job's outcome or its exception (a trial whose result the cluster lost or dropped, too)."""
    if future.status == "error":
        return future.exception()
    if future.status != "finished":
        return RuntimeError(f"the cluster lost the trial's result (task {future.status})")
    try:
        return future.result()
    except Exception as e:  # lost between the status and the fetch
        return e
