"""Where a batch runs: an executor, how many tasks in flight, how large objects travel.

:class:`Engine` wraps a :class:`concurrent.futures.Executor`: in-process
(:class:`InlineExecutor`, ``--jobs 1``), a spawn-started ``ProcessPoolExecutor``, or a
dask.distributed cluster through ``Client(address).get_executor()``, where shared objects
(the theory of a model) are scattered once instead of travelling with every task. dask is
imported only when a cluster is asked for.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import importlib
import multiprocessing
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from confaudit.errors import ClusterError
from confaudit.limits import check_jobs
from confaudit.workflows.batch.inputs import LogInput

T = TypeVar("T")
#: Most logs one task of a process pool audits.
MAX_CHUNK = 16
#: Below this total log size the default is to audit in-process (see :func:`default_jobs`).
SMALL_BATCH_BYTES = 200 * 1024 * 1024


class InlineExecutor(cf.Executor):
    """Runs each task in the calling process when it is submitted (``--jobs 1``)."""

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> cf.Future[T]:
        fut: cf.Future[T] = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # a future carries any failure to its reader
            fut.set_exception(exc)
        return fut


@dataclass
class Engine:
    """An executor, how many tasks to keep in flight, and how to share large objects.

    ``share(obj)`` returns what to pass as a task argument so that the task receives
    ``obj``: the object itself for local executors, a scattered dask future on a cluster
    (sent to each worker once, so a cluster needs no chunking).
    """

    executor: cf.Executor
    slots: int
    description: str
    share: Callable[[Any], Any] = lambda obj: obj
    on_close: Callable[[], None] | None = None
    workers: int = 1
    chunking: bool = False

    def chunk_size(self, logs: int) -> int:
        """Logs per task. A process pool pickles a task's arguments, the theory included
        (~8 MB for the default horizon of 10^6), so it gets runs of logs, about four
        tasks per worker, at most :data:`MAX_CHUNK` logs each (the work a kill can lose)."""
        if not self.chunking:
            return 1
        return max(1, min(MAX_CHUNK, -(-logs // (4 * self.workers))))

    def close(self, *, interrupted: bool = False) -> None:
        """Shut the executor down; after an interrupt (a stop signal), without waiting: the
        workers of a process pool are terminated, so that the command stops within a
        second rather than after the audits in flight (a resumed batch redoes them)."""
        if isinstance(self.executor, cf.ProcessPoolExecutor):
            # queued audits are dropped rather than run to the end
            if interrupted:
                workers = list(getattr(self.executor, "_processes", {}).values())
                self.executor.shutdown(wait=False, cancel_futures=True)
                for proc in workers:
                    with contextlib.suppress(Exception):
                        proc.terminate()
                for proc in workers:
                    with contextlib.suppress(Exception):
                        proc.join(1.0)
            else:
                self.executor.shutdown(wait=True, cancel_futures=True)
        else:
            self.executor.shutdown(wait=not interrupted)
        if self.on_close is not None:
            self.on_close()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, kind: type[BaseException] | None, *exc: object) -> None:
        stopped = kind is not None and not issubclass(kind, Exception)
        self.close(interrupted=stopped)


def default_jobs(inputs: Sequence[LogInput]) -> int:
    """The CPUs available, or 1 (in-process) for a batch whose logs total less than
    :data:`SMALL_BATCH_BYTES`: starting workers (spawn, imports, numba's cache) costs about
    1.5 s, which a pool only earns back on a few seconds of work."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    total = 0
    for i in inputs:
        with contextlib.suppress(OSError):
            total += i.path.stat().st_size
    return 1 if total < SMALL_BATCH_BYTES else max(1, cpus or 1)


def local_engine(jobs: int, *, pool: bool | None = None) -> Engine:
    """In-process for ``jobs == 1`` (unless ``pool``), else a process pool of ``jobs``.

    Workers are started by ``spawn``: the parent may hold threads (a progress bar), and
    forking a threaded process can deadlock.
    """
    check_jobs(jobs)
    if not (pool if pool is not None else jobs > 1):
        return Engine(InlineExecutor(), 1, "in-process")
    ctx = multiprocessing.get_context("spawn")
    ex = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx)
    return Engine(ex, 2 * jobs, f"process pool of {jobs}", workers=jobs, chunking=True)


def dask_engine(address: str, *, timeout: float = 10.0) -> Engine:
    """A dask.distributed cluster at ``address`` (``tcp://HOST:PORT``).

    Raises
    ------
    ClusterError
        dask.distributed is not installed, the address is malformed, or the scheduler
        does not answer within ``timeout`` seconds.
    """
    try:
        # untyped library: used through Any
        distributed: Any = importlib.import_module("distributed")
    except ImportError:
        raise ClusterError(
            "a Dask scheduler needs dask.distributed, which is not installed: "
            "pip install 'confaudit[dask]'",
            parameter="scheduler",
        ) from None
    _check_address(distributed, address)
    if not (isinstance(timeout, int | float) and 0 < timeout < 1e6):
        raise ClusterError(
            f"must be a number of seconds in (0, 1e6), got {timeout!r}", parameter="connect_timeout"
        )
    try:
        client = distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise ClusterError(
            f"{address}: cannot connect to a Dask scheduler within {timeout:g} s ({reason})",
            parameter="scheduler",
        ) from None
    threads = sum(client.nthreads().values())

    def share(obj: Any) -> Any:
        return client.scatter(obj, hash=False)

    return Engine(
        client.get_executor(pure=False),
        max(4, 2 * threads),
        f"Dask cluster at {address} ({threads} worker threads)",
        share=share,
        on_close=client.close,
    )


def _check_address(distributed: Any, address: str) -> None:
    """Refuse a malformed address before a ``Client`` exists: a client whose start failed
    prints a traceback from its finaliser at exit (``Client.__del__``)."""
    try:
        scheme, location = distributed.comm.parse_address(address)
        host, port = distributed.comm.parse_host_port(location) if scheme != "inproc" else ("", 0)
    except (ValueError, TypeError) as exc:
        raise ClusterError(
            f"{address}: not a scheduler address such as tcp://HOST:8786 ({exc})",
            parameter="scheduler",
        ) from None
    if scheme != "inproc" and (not host or any(c.isspace() for c in host) or not 0 < port < 65536):
        raise ClusterError(
            f"{address}: not a scheduler address such as tcp://HOST:8786", parameter="scheduler"
        )
