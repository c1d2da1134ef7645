"""Batch cloning: a job file of (source, target) rows run on a Dask cluster.

``read_jobs`` reads the job file into one :class:`Job` per source; ``run_batch`` runs them on a
LocalCluster (or an existing cluster), each source tracked once and cloned onto all its targets
as ``aamclone clone`` would, target models built once and shared. Outputs are written
atomically with a record of what made them (``name.mp4.json``), so a rerun skips finished rows;
a row that fails lands in ``failed.csv`` with its reason. ``run_job`` runs one job in this
process, without Dask.
"""

from ._jobs import COLUMNS, ROW_SETTINGS, Job, JobRow, is_done, read_jobs, record_path
from ._run import BatchReport, dask_client, format_report, run_batch
from ._worker import (
    BatchOptions,
    JobResult,
    OutputResult,
    WorkerSetup,
    build_target,
    relax_malloc_trim,
    run_job,
)

__all__ = [
    "COLUMNS",
    "BatchOptions",
    "BatchReport",
    "Job",
    "JobResult",
    "JobRow",
    "OutputResult",
    "ROW_SETTINGS",
    "WorkerSetup",
    "build_target",
    "dask_client",
    "format_report",
    "is_done",
    "read_jobs",
    "record_path",
    "relax_malloc_trim",
    "run_batch",
    "run_job",
]
