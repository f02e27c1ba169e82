"""Many trials at once: ``limbmodel batch`` and :func:`run_batch`.

- :mod:`~limbmodel.batch.plan`: folder names, every trial read and checked before any work, ``--resume``.
- :mod:`~limbmodel.batch.worker`: the work of one trial (arrays in, arrays out), run anywhere.
- :mod:`~limbmodel.batch.local`: in this process, or a local process pool (``--jobs``).
- :mod:`~limbmodel.batch.dask_backend`: an existing dask.distributed cluster (``--scheduler``).
- :mod:`~limbmodel.batch.summary`: summary.csv.
- :mod:`~limbmodel.batch.runner`: :func:`run_batch`, which ties them together; only it writes files.
"""

from limbmodel.batch.dask_backend import ClusterError
from limbmodel.batch.local import WorkerDiedError
from limbmodel.batch.plan import PlannedTrial, folder_names, plan_batch
from limbmodel.batch.runner import BatchReport, run_batch
from limbmodel.batch.summary import SUMMARY, TRIAL_STATES, TrialSummary
from limbmodel.batch.worker import TrialJob, TrialOutcome, run_job

__all__ = [
    "SUMMARY",
    "TRIAL_STATES",
    "BatchReport",
    "ClusterError",
    "PlannedTrial",
    "TrialJob",
    "TrialOutcome",
    "TrialSummary",
    "WorkerDiedError",
    "folder_names",
    "plan_batch",
    "run_batch",
    "run_job",
]
