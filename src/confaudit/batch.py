"""Batch audits of many logs on a :class:`concurrent.futures.Executor` (issue 8).

:func:`discover` turns files, directories (``*.mcap`` below them) and glob patterns into
:class:`LogInput` items with unique output names; :func:`run_batch` audits them and writes
one JSON per log (``OUT/<name>.json``: the audit JSON of DESIGN.md plus ``error`` and a
``batch`` record) and, when asked, the per-log report and ``.rrd``; the summary is then
rebuilt from the per-log JSONs (:mod:`confaudit.batch_summary`).

* **Resume.** Each result records the SHA-256 of the log's bytes, the key of the model
  used (the canonical text's SHA-256 for ``--model``; ``attachment`` when the log's own
  ``model.toml`` is used, which the log's hash covers) and of the audit options. A later
  run skips a log whose three keys are unchanged and whose requested outputs exist;
  failed logs are always retried (their failure may have been transient). JSONs are
  written atomically by this process only, after the log's report and ``.rrd``, so a
  batch killed at any moment leaves complete results behind, and nothing else under
  their names.
* **Theory once per model.** :func:`confaudit.theory.analyse` (the Riccati sequence over
  the horizon: ~0.7 s for the marginal K_I) depends on the model only. It runs once per
  distinct model, keyed by the canonical model text's SHA-256, as a task on the executor;
  the result is shared with every audit of that model (``audit_file(..., theory=...)``).
* **Executors.** :class:`Engine` pairs an executor with how a large object reaches the
  workers: in-process (``jobs=1``), a spawn-started ``ProcessPoolExecutor``, or a
  dask.distributed cluster (``Client(address).get_executor()``; shared objects are
  scattered once, not sent with each task). Workers read the logs by absolute path and
  write the reports and ``.rrd`` files, so on a cluster the logs and the output directory
  must be on a filesystem every worker sees under the same path.

No mathematics and no command-line code here.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import hashlib
import importlib
import json
import multiprocessing
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from glob import glob
from pathlib import Path
from typing import Any, Literal, TypeVar

from confaudit import __version__, _atomic
from confaudit.audit import AuditOptions
from confaudit.batch_summary import Summary, build_summary, write_summary
from confaudit.errors import ClusterError, ConfauditError, LogError, OutputError
from confaudit.model import Model
from confaudit.modelfile import dumps_model, loads_model
from confaudit.theory import TheoryOptions, TheoryResult, analyse

ReportFormat = Literal["md", "html"]
Status = Literal["audited", "skipped", "failed"]
AnalyseFn = Callable[[Model, TheoryOptions], TheoryResult]
T = TypeVar("T")

#: Output stems that would clash with the summary files.
RESERVED_NAMES = frozenset({"summary"})
#: Model key recorded when the log's own ``model.toml`` attachment is the model.
ATTACHMENT_KEY = "attachment"
_GLOB_MAGIC = frozenset("*?[")
#: How far into a log without a summary :func:`attached_model` looks for ``model.toml``.
ATTACHMENT_SCAN_BYTES = 8 * 1024 * 1024
#: Most logs one task of a process pool audits.
MAX_CHUNK = 16
#: Below this total log size the default is to audit in-process (see :func:`default_jobs`).
SMALL_BATCH_BYTES = 200 * 1024 * 1024


@dataclass(frozen=True)
class LogInput:
    """One log of the batch: ``path`` (absolute) is read, ``display`` is shown, and the
    results are ``OUT/<name>.json`` (``name`` unique within the batch)."""

    path: Path
    display: str
    name: str


@dataclass(frozen=True)
class BatchOptions:
    """What every audit of the batch does (``model``: ``(Model, source)`` or the attachment)."""

    audit: AuditOptions = field(default_factory=AuditOptions)
    model: tuple[Model, str] | None = None
    report: ReportFormat | None = None
    rrd: bool = False
    force: bool = False


@dataclass(frozen=True)
class LogOutcome:
    """What became of one log: its per-log JSON document and whether it was redone."""

    input: LogInput
    status: Status
    doc: Mapping[str, Any]

    @property
    def error(self) -> str | None:
        err = self.doc.get("error")
        return None if err is None else str(err)


@dataclass(frozen=True)
class BatchResult:
    """The outcome of :func:`run_batch`."""

    out_dir: Path
    outcomes: tuple[LogOutcome, ...]
    summary: Summary
    summary_files: tuple[Path, ...]
    theories_computed: int

    def count(self, status: Status) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def failed(self) -> tuple[LogOutcome, ...]:
        return tuple(o for o in self.outcomes if o.status == "failed")


# --- discovery -------------------------------------------------------------------------


def discover(specs: Sequence[str | os.PathLike[str]]) -> list[LogInput]:
    """Files as given, ``*.mcap`` below directories (recursively, sorted), glob matches.

    A path that does not exist and a pattern that matches nothing stay in the list (their
    row will say so). The same file named twice is audited once. Raises
    :class:`~confaudit.errors.LogError` when nothing at all is given.
    """
    found: list[tuple[Path, str]] = []
    for spec in specs:
        text = os.fspath(spec)
        if Path(text).is_dir():
            found += [(p, str(p)) for p in sorted(Path(text).rglob("*.mcap")) if p.is_file()]
        elif Path(text).exists() or not (_GLOB_MAGIC & set(text)):
            found.append((Path(text), text))
        else:
            matches = sorted(glob(text, recursive=True))
            if not matches:
                found.append((Path(text), text))
            for m in matches:
                p = Path(m)
                if p.is_dir():
                    found += [(q, str(q)) for q in sorted(p.rglob("*.mcap")) if q.is_file()]
                else:
                    found.append((p, m))
    seen: set[Path] = set()
    unique: list[tuple[Path, str]] = []
    for p, shown in found:
        resolved = p.resolve()
        if resolved not in seen:
            seen.add(resolved)
            unique.append((resolved, shown))
    if not unique:
        raise LogError("no logs found: give MCAP files, directories or glob patterns")
    return [LogInput(p, shown, n) for (p, shown), n in zip(unique, _names(unique), strict=True)]


def _stem(path: Path) -> str:
    name = path.name
    return name[: -len(".mcap")] if name.lower().endswith(".mcap") else name


def _names(items: Sequence[tuple[Path, str]]) -> list[str]:
    """The basename without ``.mcap``; where that collides (case-insensitively, as on some
    filesystems) or is reserved, the stem plus 8 hex digits of the path's SHA-256, which
    keeps a log's name stable from one run to the next."""
    stems = [_stem(p) for p, _ in items]
    count = Counter(s.casefold() for s in stems)
    names = []
    for (p, _), s in zip(items, stems, strict=True):
        if count[s.casefold()] > 1 or s.casefold() in RESERVED_NAMES or not s:
            s = f"{s}-{hashlib.sha256(str(p).encode()).hexdigest()[:8]}"
        names.append(s)
    if len({n.casefold() for n in names}) != len(names):  # a file literally named stem-<hash>
        names = [f"{n}-{i}" for i, n in enumerate(names)]
    return names


# --- keys ------------------------------------------------------------------------------


def file_sha256(path: Path) -> str:
    """SHA-256 of the file's bytes (read in blocks)."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def model_sha256(model: Model) -> str:
    """SHA-256 of the model's canonical text (:func:`~confaudit.modelfile.dumps_model`)."""
    return hashlib.sha256(dumps_model(model).encode("utf-8")).hexdigest()


def options_sha256(options: AuditOptions) -> str:
    """SHA-256 of the audit options (a change invalidates earlier results)."""
    doc = {**asdict(options), "theory": asdict(options.theory)}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def attached_model(path: Path) -> Model | None:
    """The log's ``model.toml`` attachment, or ``None`` when it cannot be found cheaply.

    Through the summary's attachment index; for a log without a usable summary (cut
    short), by walking records from the start without decompressing chunks, for at most
    :data:`ATTACHMENT_SCAN_BYTES` (the recorder writes the attachment first). ``None``
    leaves the model to the audit, which salvages the file and reports why.
    """
    from mcap.reader import make_reader
    from mcap.records import Attachment
    from mcap.stream_reader import StreamReader

    data: bytes | None = None
    # damage shows in many exception types: any of them means "look further"
    with contextlib.suppress(Exception), open(path, "rb") as fh:
        for att in make_reader(fh).iter_attachments():
            if att.name == "model.toml":
                data = att.data
                break
        else:
            return None  # an intact summary without the attachment
    if data is None:
        with contextlib.suppress(Exception), open(path, "rb") as fh:
            for record in StreamReader(fh, emit_chunks=True, record_size_limit=1 << 26).records:
                if isinstance(record, Attachment) and record.name == "model.toml":
                    data = record.data
                    break
                if fh.tell() > ATTACHMENT_SCAN_BYTES:
                    break
    if data is None:
        return None
    try:
        return loads_model(data.decode("utf-8"))
    except (UnicodeDecodeError, ConfauditError):
        return None


# --- engines ---------------------------------------------------------------------------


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

    def close(self) -> None:
        if isinstance(self.executor, cf.ProcessPoolExecutor):
            # after an interrupt, queued audits are dropped rather than run to the end
            self.executor.shutdown(wait=True, cancel_futures=True)
        else:
            self.executor.shutdown(wait=True)
        if self.on_close is not None:
            self.on_close()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
    if jobs < 1:
        raise ConfauditError(f"--jobs: must be >= 1, got {jobs}")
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
            "--scheduler needs dask.distributed, which is not installed: "
            "pip install 'confaudit[dask]'"
        ) from None
    try:
        client = distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise ClusterError(
            f"--scheduler {address}: cannot connect to a Dask scheduler within "
            f"{timeout:g} s ({reason})"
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


# --- tasks (run on the workers) --------------------------------------------------------


@dataclass(frozen=True)
class AuditTask:
    """One log's work, as shipped to a worker."""

    source: str
    display: str
    name: str
    out_dir: str
    model: tuple[Model, str] | None
    options: AuditOptions
    report: ReportFormat | None
    rrd: bool


def theory_task(analyse_fn: AnalyseFn, model: Model, options: TheoryOptions) -> TheoryResult:
    """The model-only part of every audit of ``model`` (computed once per model)."""
    return analyse_fn(model, options)


def audit_task(task: AuditTask, theory: TheoryResult | None) -> dict[str, Any]:
    """Audit one log and write its report/``.rrd``; the JSON document, never an exception.

    Any failure becomes the document's ``error`` (a one-line message): one bad log must
    not end the batch, whatever it raises.
    """
    from confaudit.pipeline import audit_file

    start = time.perf_counter()
    outputs: dict[str, Any] = {}
    used: str | None = None
    doc: dict[str, Any]
    try:
        result = audit_file(task.source, model=task.model, options=task.options, theory=theory)
    except Exception as exc:
        doc = {"log": task.source, "verdict": None, "error": _message(exc)}
        doc["error_type"] = type(exc).__name__
    else:
        doc = {**result.to_json(), "error": None}
        used = model_sha256(result.model)
        out = Path(task.out_dir)
        try:
            if task.rrd:
                from confaudit.rrd import write_rrd  # type: ignore[import-not-found,unused-ignore]

                write_rrd(result, out / f"{task.name}.rrd")
                outputs["rrd"] = f"{task.name}.rrd"
            if task.report is not None:
                from confaudit.report import write_report  # type: ignore[import-not-found,unused-ignore]

                paths = write_report(result, out / f"{task.name}.{task.report}")
                outputs["report"] = [_relative(p, out) for p in paths]
        except Exception as exc:
            doc["error"] = f"audited, but writing its outputs failed: {_message(exc)}"
            doc["error_type"] = type(exc).__name__
    doc["batch"] = {
        "model_sha256": used,
        "outputs": outputs,
        "elapsed_s": round(time.perf_counter() - start, 6),
    }
    return doc


def audit_chunk(tasks: Sequence[AuditTask], theory: TheoryResult | None) -> list[dict[str, Any]]:
    """:func:`audit_task` for logs of one model, which share one copy of its theory."""
    return [audit_task(t, theory) for t in tasks]


def _relative(p: Path | str, root: Path) -> str:
    path = Path(p)
    with contextlib.suppress(ValueError):
        return str(path.resolve().relative_to(root.resolve()))
    return str(path)


def _message(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if isinstance(exc, ConfauditError):
        return text or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


# --- the batch -------------------------------------------------------------------------

EventFn = Callable[[LogOutcome], None]


@dataclass(frozen=True)
class _Planned:
    input: LogInput
    log_sha256: str
    model_key: str


def run_batch(
    inputs: Sequence[LogInput],
    out_dir: str | os.PathLike[str],
    options: BatchOptions,
    engine: Engine,
    *,
    analyse_fn: AnalyseFn = analyse,
    on_plan: Callable[[int, int], None] | None = None,
    on_outcome: EventFn | None = None,
) -> BatchResult:
    """Audit ``inputs`` on ``engine`` into ``out_dir`` and write the summary.

    ``analyse_fn`` computes the theory of one model (default
    :func:`confaudit.theory.analyse`; it runs once per distinct model and must be
    picklable for a process pool or cluster). ``on_plan(to_do, skipped)`` is called once
    the work is known, ``on_outcome`` after each log that is not skipped.
    """
    out = Path(out_dir)
    _make_dir(out)
    outcomes: dict[str, LogOutcome] = {}
    todo: list[_Planned] = []
    options_key = options_sha256(options.audit)
    fixed_key = None if options.model is None else "sha256:" + model_sha256(options.model[0])
    for inp in inputs:
        try:
            digest = file_sha256(inp.path)
        except OSError as exc:
            reason = "no such file" if isinstance(exc, FileNotFoundError) else exc.strerror
            doc = _failure(inp, LogError(f"cannot read log {inp.display}: {reason or exc}"))
            outcomes[inp.name] = LogOutcome(inp, "failed", _stamp(doc, None, None, options_key))
            continue
        key = fixed_key or ATTACHMENT_KEY
        previous = None if options.force else _previous(out, inp, digest, key, options_key, options)
        if previous is not None:
            outcomes[inp.name] = LogOutcome(inp, "skipped", previous)
        else:
            todo.append(_Planned(inp, digest, key))
    skipped = sum(o.status == "skipped" for o in outcomes.values())
    if on_plan is not None:
        on_plan(len(inputs) - skipped, skipped)
    for o in outcomes.values():
        if o.status != "skipped":
            _write_doc(out, o)
            if on_outcome is not None:
                on_outcome(o)

    models = _models(todo, options)
    theories, computed = _theories(models, options.audit.theory, engine, analyse_fn)
    for outcome in _audits(todo, models, theories, out, options, options_key, engine):
        outcomes[outcome.input.name] = outcome
        _write_doc(out, outcome)
        if on_outcome is not None:
            on_outcome(outcome)

    ordered = tuple(outcomes[i.name] for i in inputs)
    summary = build_summary([(o.input.display, o.input.name, o.doc) for o in ordered])
    files = write_summary(summary, out)
    return BatchResult(out, ordered, summary, tuple(files), computed)


def _make_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create the directory ({exc.strerror})") from None
    _atomic.check_writable(out / "summary.json")


def _previous(
    out: Path, inp: LogInput, digest: str, key: str, options_key: str, options: BatchOptions
) -> dict[str, Any] | None:
    """The earlier result for this log when it is still valid, else ``None``."""
    try:
        doc = json.loads((out / f"{inp.name}.json").read_text(encoding="utf-8"))
        b = doc["batch"]
        valid = (
            doc.get("error") is None
            and b["log_sha256"] == digest
            and b["model_key"] == key
            and b["options_sha256"] == options_key
        )
        outputs = b.get("outputs", {})
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not valid:
        return None
    wanted = []
    if options.rrd:
        wanted += [outputs.get("rrd")] if outputs.get("rrd") else [None]
    if options.report is not None:
        report = outputs.get("report") or [None]
        if not str(report[0]).endswith(f".{options.report}"):
            return None
        wanted += report
    if any(w is None or not (out / w).exists() for w in wanted):
        return None
    return dict(doc)


def _models(todo: Sequence[_Planned], options: BatchOptions) -> dict[str, Model]:
    """Model per log name: ``--model``'s, else the attachment read here (when readable)."""
    if options.model is not None:
        return {p.input.name: options.model[0] for p in todo}
    found = {}
    for p in todo:
        m = attached_model(p.input.path)
        if m is not None:
            found[p.input.name] = m
    return found


def _theories(
    models: Mapping[str, Model],
    options: TheoryOptions,
    engine: Engine,
    analyse_fn: AnalyseFn,
) -> tuple[dict[str, cf.Future[TheoryResult]], int]:
    """One theory task per distinct model (by canonical text), keyed by that text's hash."""
    distinct: dict[str, Model] = {}
    for m in models.values():
        distinct.setdefault(model_sha256(m), m)
    futures = {
        h: engine.executor.submit(theory_task, analyse_fn, m, options) for h, m in distinct.items()
    }
    return futures, len(futures)


def _chunks(
    todo: Sequence[_Planned], models: Mapping[str, Model], size: int
) -> list[list[_Planned]]:
    """Logs of one model in runs of at most ``size`` (a task ships its theory once)."""
    groups: dict[str | None, list[_Planned]] = {}
    for p in todo:
        m = models.get(p.input.name)
        groups.setdefault(None if m is None else model_sha256(m), []).append(p)
    out = []
    for key, group in groups.items():
        step = 1 if key is None else size
        out += [group[i : i + step] for i in range(0, len(group), step)]
    return out


def _audits(
    todo: Sequence[_Planned],
    models: Mapping[str, Model],
    theories: Mapping[str, cf.Future[TheoryResult]],
    out: Path,
    options: BatchOptions,
    options_key: str,
    engine: Engine,
) -> Iterator[LogOutcome]:
    """Submit the audits with at most ``engine.slots`` tasks in flight; yield each log's
    outcome as its task ends."""
    shared: dict[str, Any] = {}
    source = options.model[1] if options.model is not None else "attachment model.toml"

    def submit(chunk: list[_Planned]) -> cf.Future[list[dict[str, Any]]]:
        m = models.get(chunk[0].input.name)
        theory = None
        if m is not None:
            h = model_sha256(m)
            if h not in shared:
                shared[h] = engine.share(theories[h].result())
            theory = shared[h]
        tasks = tuple(
            AuditTask(
                source=str(p.input.path),
                display=p.input.display,
                name=p.input.name,
                out_dir=str(out.resolve()),
                model=None if m is None else (m, source),  # None: the task reads the attachment
                options=options.audit,
                report=options.report,
                rrd=options.rrd,
            )
            for p in chunk
        )
        return engine.executor.submit(audit_chunk, tasks, theory)

    pending: dict[cf.Future[list[dict[str, Any]]], list[_Planned]] = {}
    queue = iter(_chunks(todo, models, engine.chunk_size(len(todo))))
    while True:
        while len(pending) < engine.slots:
            chunk = next(queue, None)
            if chunk is None:
                break
            try:
                pending[submit(chunk)] = chunk
            except Exception as exc:  # its theory failed, or the executor broke
                for p in chunk:
                    yield _outcome(p, _failure(p.input, exc), options_key)
        if not pending:
            return
        done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
        for fut in done:
            chunk = pending.pop(fut)
            try:
                docs = fut.result()
            except Exception as exc:  # the worker died or the cluster lost the task
                docs = [_failure(p.input, exc) for p in chunk]
            for p, doc in zip(chunk, docs, strict=True):
                yield _outcome(p, doc, options_key)


def _failure(inp: LogInput, exc: BaseException) -> dict[str, Any]:
    if isinstance(exc, BrokenProcessPool):
        msg = f"a worker process died ({_message(exc)}); rerun to retry"
    else:
        msg = _message(exc)
    return {
        "log": str(inp.path),
        "verdict": None,
        "error": msg,
        "error_type": type(exc).__name__,
        "batch": {"outputs": {}},
    }


def _outcome(p: _Planned, doc: dict[str, Any], options_key: str) -> LogOutcome:
    stamped = _stamp(doc, p.log_sha256, p.model_key, options_key)
    return LogOutcome(p.input, "failed" if stamped.get("error") else "audited", stamped)


def _stamp(
    doc: dict[str, Any], log_sha: str | None, model_key: str | None, options_key: str
) -> dict[str, Any]:
    batch = dict(doc.get("batch", {}))
    batch.update(
        log_sha256=log_sha,
        model_key=model_key,
        options_sha256=options_key,
        confaudit_version=__version__,
    )
    return {**doc, "batch": batch}


def _write_doc(out: Path, outcome: LogOutcome) -> None:
    text = json.dumps(outcome.doc, indent=2) + "\n"
    _atomic.write_text(out / f"{outcome.input.name}.json", text)
