"""Batch audits of many logs on an executor (in-process, a process pool or Dask): inputs
(:mod:`.inputs`), engines (:mod:`.engines`), the worker's task (:mod:`.tasks`), the run
(:mod:`.run`) and the summary (:mod:`.summary`).
"""

from confaudit.workflows.batch.run import (
    BatchOptions,
    BatchResult,
    LogOutcome,
    run_batch,
)

__all__ = [
    "BatchOptions",
    "BatchResult",
    "LogOutcome",
    "run_batch",
]
