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

The address is checked for its form before any connection (:func:`check_address`); a TCP
connection to it is tried, and the scheduler asked for its identity, each bounded by
:data:`CONNECT_TIMEOUT_S`, before a Client is made (a Client waits for ever on a peer that accepts and
never answers), so a wrong address fails in a line, fast. While it waits, the client asks the
scheduler how many workers it has: once there has been none for :data:`NO_WORKERS_GRACE_S` seconds,
the trials not finished are reported failed (:class:`NoWorkersError`) instead of waiting for ever.
"""

from __future__ import annotations

import asyncio
import math
import secrets
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

from limbmodel.batch.local import Outcomes
from limbmodel.batch.worker import TrialJob, run_job
from limbmodel.errors import LimbModelError

DASK_MISSING = 'dask.distributed is not installed: pip install "limbmodel[dask]"'
CONNECT_TIMEOUT_S = 5.0
"""Seconds allowed to connect to the scheduler (the TCP probe, then the Client)."""
NO_WORKERS_GRACE_S = 60.0
"""Seconds the batch waits while the scheduler has no worker before it fails the trials not finished."""
_WORKER_CHECK_S = 2.0
"""Seconds between two questions to the scheduler about its workers."""
SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")
"""Address schemes of dask.distributed; an address without one is tcp."""
_PROBED = ("tcp", "tls", "ws", "wss")  # the schemes that run over TCP: a plain connect tells whether anyone listens
LOST_RESUBMITS = 3
"""Times a finished trial whose result was lost with its worker (before the client fetched it) is submitted again."""
_POLL_S = 0.5


class ClusterError(LimbModelError):
    """Dask is not installed, the scheduler's address is malformed, or the scheduler cannot be reached."""


class NoWorkersError(RuntimeError):
    """The scheduler had no worker for :data:`NO_WORKERS_GRACE_S` seconds: the trial was not analysed."""


def check_address(address: str) -> tuple[str, str, int | None]:
    """(scheme, host, port) of a scheduler address such as ``tcp://HOST:8786`` or ``HOST:8786`` (tcp), or a
    ClusterError saying which form is expected. ``inproc://`` addresses have no port (None)."""
    form = "give SCHEME://HOST:PORT or HOST:PORT, e.g. tcp://127.0.0.1:8786"
    text = str(address).strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    if scheme not in SCHEMES:
        raise ClusterError(f"'{address}' is not a Dask scheduler address: unknown scheme '{scheme}' ({form})")
    if scheme == "inproc":
        if not rest:
            raise ClusterError(f"'{address}' is not a Dask scheduler address ({form})")
        return scheme, rest, None
    host, colon, port_text = rest.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host  # [IPv6]:PORT
    if not colon or not host or "/" in host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ClusterError(f"'{address}' is not a Dask scheduler address ({form})")
    return scheme, host, int(port_text)


def check_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """A ClusterError, fast, if dask.distributed is missing, the address is malformed, nothing accepts a TCP
    connection there within ``timeout_s`` (for the schemes that run over TCP), or what is there does not
    answer as a Dask scheduler within ``timeout_s`` (a distributed.Client would wait for ever)."""
    distributed = import_distributed()
    scheme, host, port = check_address(address)
    if scheme in _PROBED and port is not None:
        try:
            socket.create_connection((host, port), timeout=timeout_s).close()
        except OSError as e:
            reason = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
            raise ClusterError(f"cannot reach the Dask scheduler at '{address}': {reason}") from None
    answer: list = []
    # In a thread of its own: asyncio.run needs a thread with no running event loop (run_batch may be called
    # from one, e.g. in Jupyter); wait_for bounds the handshake, the join is only a backstop.
    thread = threading.Thread(target=lambda: answer.append(_identity(distributed, address, timeout_s)), daemon=True)
    thread.start()
    thread.join(timeout_s + 5.0)
    reply = answer[0] if answer else TimeoutError()
    if isinstance(reply, BaseException):
        reason = "timed out" if isinstance(reply, TimeoutError) else f"{type(reply).__name__}: {reply}"
        raise ClusterError(f"no Dask scheduler answers at '{address}' within {timeout_s:g} s ({reason})")
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise ClusterError(f"'{address}' answers, but not as a Dask scheduler")


def _identity(distributed: ModuleType, address: str, timeout_s: float) -> Any:
    """The scheduler's answer to 'identity' (a dict), or the exception that stopped the exchange."""

    async def ask():
        comm = await distributed.comm.connect(address, timeout=timeout_s)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            await comm.close()

    try:
        return asyncio.run(asyncio.wait_for(ask(), timeout_s))
    except BaseException as e:  # noqa: BLE001  (reported by the caller, whatever it is)
        return e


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
    check_reachable(address, connect_timeout_s)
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
        workers = _WorkerWatch(client)
        while pending:
            check()
            if workers.gone_for() > NO_WORKERS_GRACE_S:
                error = NoWorkersError(
                    f"the Dask scheduler at '{address}' had no worker for {NO_WORKERS_GRACE_S:g} s; trial not analysed"
                )
                for f in pending:
                    yield futures[f], error
                return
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


class _WorkerWatch:
    """How long the scheduler has had no worker (asked every :data:`_WORKER_CHECK_S` seconds)."""

    def __init__(self, client):
        self.client, self.asked, self.since = client, -math.inf, None

    def gone_for(self) -> float:
        """Seconds since the scheduler was first seen without a worker (0 while it has one)."""
        now = time.monotonic()
        if now - self.asked >= _WORKER_CHECK_S:
            self.asked = now
            try:
                info = self.client.scheduler_info(n_workers=1)
                n = info.get("n_workers", len(info.get("workers", {})))
            except Exception:  # noqa: BLE001  (a scheduler that does not answer counts as having no worker)
                n = 0
            if n:
                self.since = None
            elif self.since is None:
                self.since = now
                print(f"limbmodel: note: the Dask scheduler has no worker; waiting up to {NO_WORKERS_GRACE_S:g} s",
                      file=sys.stderr)  # fmt: skip
        return 0.0 if self.since is None else now - self.since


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
