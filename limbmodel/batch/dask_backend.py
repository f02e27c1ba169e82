"""Trials on an existing ``dask.distributed`` cluster (the optional ``[dask]`` extra).

The client (this process) has read and checked the trials; it sends each job (arrays, not
paths) to the cluster and gets the results back, so workers need no shared filesystem; only the
client writes files. A job that raises is retried once (``retries=1``). A job whose worker dies
is rescheduled by the scheduler up to its ``distributed.scheduler.allowed-failures`` setting
(Dask's default 3; set ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1`` where the scheduler
starts for "retry once"); after that it is reported failed (``KilledWorker``) and the batch goes on.
Dask counts a worker's death against every task that worker holds, running or queued; with
``distributed.scheduler.worker-saturation`` 1.0 a worker holds only the trials it is running.
"""

from __future__ import annotations

import secrets
from collections.abc import Callable, Sequence
from types import ModuleType

from limbmodel.batch.local import Outcomes
from limbmodel.batch.worker import TrialJob, run_job
from limbmodel.errors import LimbModelError

DASK_MISSING = 'dask.distributed is not installed: pip install "limbmodel[dask]"'
CONNECT_TIMEOUT_S = 10.0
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
    futures = {}
    try:
        for job in jobs:
            key = f"limbmodel-trial-{run_id}-{len(futures)}-{job.folder}"
            futures[client.submit(run_job, job, key=key, retries=1, pure=False)] = job
        pending = list(futures)
        while pending:
            check()
            try:
                with client.as_current():  # wait() uses the current client; this one is not made the default
                    done, not_done = distributed.wait(pending, timeout=_POLL_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue
            for f in sorted(done, key=lambda f: pending.index(f)):
                yield futures[f], _outcome(f)
                f.release()
            pending = [f for f in pending if f in not_done]
    finally:
        if futures:
            client.cancel([f for f in futures if not f.done()])
        client.close()


def _outcome(future):
    """The job's outcome or its exception (a trial the cluster dropped, e.g. on a scheduler restart, too)."""
    if future.status == "finished":
        return future.result()
    if future.status == "error":
        return future.exception()
    return RuntimeError(f"the cluster dropped the trial (task {future.status})")
