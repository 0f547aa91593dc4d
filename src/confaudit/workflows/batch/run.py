"""Batch audits of many logs on a :class:`concurrent.futures.Executor`.

:func:`discover` turns files, directories (``*.mcap`` below them) and glob patterns into
:class:`LogInput` items with unique output names; :func:`run_batch` audits them and writes
one JSON per log (``OUT/<name>.json``: the audit JSON of docs/json.md plus ``error`` and a
``batch`` record) and, when asked, the per-log report and ``.rrd``; the summary is then
rebuilt from the per-log JSONs (:mod:`confaudit.workflows.batch.summary`).

* **Resume.** Each result records the SHA-256 of the log's bytes, the key of the model
  used (the canonical text's SHA-256 for ``--model``; ``attachment`` when the log's own
  ``model.toml`` is used, which the log's hash covers) and of the audit options. A later
  run skips a log whose three keys are unchanged and whose requested outputs exist;
  failed logs are always retried (their failure may have been transient). JSONs are
  written atomically by this process only, after the log's report and ``.rrd``, so a
  batch killed at any moment leaves complete results behind, and nothing else under
  their names.
* **Theory once per model.** :func:`confaudit.maths.theory.analyse` (the Riccati sequence over
  the horizon: ~0.7 s for the marginal K_I) depends on the model only. It runs once per
  distinct model, keyed by the canonical model text's SHA-256, as a task on the executor;
  the result is shared with every audit of that model (``audit_file(..., theory=...)``).
* **Executors.** :class:`Engine` pairs an executor with how a large object reaches the
  workers: in-process (``jobs=1``), a spawn-started ``ProcessPoolExecutor``, or a
  dask.distributed cluster (``Client(address).get_executor()``; shared objects are
  scattered once, not sent with each task). Workers read the logs by absolute path and
  write the reports and ``.rrd`` files, so on a cluster the logs and the output directory
  must be on a filesystem every worker sees under the same path.

Around it: :mod:`confaudit.workflows.batch.inputs` (discovery, names, hashes),
:mod:`confaudit.workflows.batch.engines` (executors), :mod:`confaudit.workflows.batch.tasks` (what runs on a
worker) and :mod:`confaudit.workflows.batch.summary`. No mathematics and no command-line code here.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from confaudit import _atomic
from confaudit._files import check_not_inputs, read_regular
from confaudit._version import __version__
from confaudit.audit.core import AuditOptions
from confaudit.errors import LogError, OutputError
from confaudit.limits import MAX_RESULT_BYTES
from confaudit.maths.access import AccessRequest
from confaudit.maths.theory import TheoryOptions, TheoryResult, analyse
from confaudit.model.records import Model
from confaudit.workflows.audit_file import Selection
from confaudit.workflows.audit_outputs import AuditOutputs
from confaudit.workflows.batch.engines import Engine, dask_engine, default_jobs, local_engine
from confaudit.workflows.batch.inputs import (
    LogInput,
    attached_model,
    discover,
    file_sha256,
    model_sha256,
    options_sha256,
)
from confaudit.workflows.batch.summary import (
    SUMMARY_FORMATS,
    SUMMARY_STEM,
    Summary,
    build_summary,
    write_summary,
)
from confaudit.workflows.batch.tasks import (
    AnalyseFn,
    AuditTask,
    ReportFormat,
    audit_chunk,
    message,
    theory_task,
)

__all__ = [
    "BatchOptions",
    "BatchResult",
    "Engine",
    "LogInput",
    "LogOutcome",
    "dask_engine",
    "default_jobs",
    "discover",
    "local_engine",
    "model_sha256",
    "run_batch",
]

Status = Literal["audited", "skipped", "failed"]
#: Model key recorded when the log's own ``model.toml`` attachment is the model.
ATTACHMENT_KEY = "attachment"


@dataclass(frozen=True)
class BatchOptions:
    """What every audit of the batch does (``model``: ``(Model, source)`` or the attachment)."""

    audit: AuditOptions = field(default_factory=AuditOptions)
    model: tuple[Model, str] | None = None
    report: ReportFormat | None = None
    rrd: bool = False
    force: bool = False
    #: The channels of every log (``None``: the layout's defaults, ``/plant/y`` ...).
    selection: Selection | None = None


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
    :func:`confaudit.maths.theory.analyse`; it runs once per distinct model and must be
    picklable for a process pool or cluster). ``on_plan(to_do, skipped)`` is called once
    the work is known, ``on_outcome`` after each log that is not skipped.
    """
    out = Path(out_dir)
    _make_dir(out, inputs, options)
    outcomes: dict[str, LogOutcome] = {}
    todo: list[_Planned] = []
    options_key = options_sha256(options.audit, options.selection)
    fixed_key = None if options.model is None else "sha256:" + model_sha256(options.model[0])
    for inp in inputs:
        try:
            digest = file_sha256(inp.path, inp.display)
        except LogError as exc:  # gone, unreadable, or not a regular file
            doc = _failure(inp, LogError(exc.detail.replace(str(inp.path), inp.display)))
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
    theories, computed = _theories(
        models, options.audit.theory, engine, analyse_fn, options.audit.access
    )
    for outcome in _audits(todo, models, theories, out, options, options_key, engine):
        outcomes[outcome.input.name] = outcome
        _write_doc(out, outcome)
        if on_outcome is not None:
            on_outcome(outcome)

    ordered = tuple(outcomes[i.name] for i in inputs)
    summary = build_summary([(o.input.display, o.input.name, o.doc) for o in ordered])
    files = write_summary(summary, out)
    return BatchResult(out, ordered, summary, tuple(files), computed)


#: The file that marks a directory as a batch's own (its files may be replaced on resume).
MARKER = ".confaudit-batch"


def planned_files(out: Path, inputs: Sequence[LogInput], options: BatchOptions) -> list[Path]:
    """Every file a batch of ``inputs`` may write into ``out``."""
    files = [out / f"{SUMMARY_STEM}.{ext}" for ext in SUMMARY_FORMATS]
    for inp in inputs:
        planned = AuditOutputs.beside(
            out / inp.name, json=True, report=options.report, rrd=options.rrd
        )
        files += [p for _, p in planned.named()]
    return files


def _earlier_summary(out: Path) -> bool:
    """``out`` holds the ``summary.json`` of a batch (from before the mark existed)."""
    try:
        raw = read_regular(out / "summary.json", "summary", OutputError, max_bytes=MAX_RESULT_BYTES)
        doc = json.loads(raw.decode("utf-8"))
    except (OutputError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and {"logs", "failed", "rows"} <= doc.keys()


def _make_dir(out: Path, inputs: Sequence[LogInput], options: BatchOptions) -> None:
    """Create ``out`` or check it: never a file an input is, and (without ``force``) no
    existing file replaced unless ``out`` is a batch's own (it holds :data:`MARKER` or an
    earlier ``summary.json``)."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a directory", parameter="out")
    files = planned_files(out, inputs, options)
    check_not_inputs([("out", p) for p in files], [i.path for i in inputs])
    own = (out / MARKER).is_file() or _earlier_summary(out)
    if out.is_dir() and not own and not options.force:
        taken = [p.name for p in files if os.path.lexists(p)]
        if taken:
            shown = ", ".join(taken[:3]) + (f" and {len(taken) - 3} more" if len(taken) > 3 else "")
            raise OutputError(
                f"{out}: holds files a batch did not write that it would replace ({shown})",
                parameter="out",
                fix="force",
            )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"{out}: cannot create the directory ({exc.strerror})", parameter="out"
        ) from None
    _atomic.check_writable(out / "summary.json")
    if not (out / MARKER).is_file():
        _atomic.write_text(out / MARKER, "a confaudit batch writes its results here\n")


def _previous(
    out: Path, inp: LogInput, digest: str, key: str, options_key: str, options: BatchOptions
) -> dict[str, Any] | None:
    """The earlier result for this log when it is still valid, else ``None``."""
    try:
        raw = read_regular(
            out / f"{inp.name}.json", "result", OutputError, max_bytes=MAX_RESULT_BYTES
        )
        doc = json.loads(raw.decode("utf-8"))
        b = doc["batch"]
        valid = (
            doc.get("error") is None
            and b["log_sha256"] == digest
            and b["model_key"] == key
            and b["options_sha256"] == options_key
        )
        outputs = b.get("outputs", {})
    except (OutputError, ValueError, KeyError, TypeError, AttributeError, RecursionError):
        return None  # no usable earlier result (missing, not ours, malformed, nested deep)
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
    access: AccessRequest | None = None,
) -> tuple[dict[str, cf.Future[TheoryResult]], int]:
    """One theory task per distinct model (by canonical text), keyed by that text's hash."""
    distinct: dict[str, Model] = {}
    for m in models.values():
        distinct.setdefault(model_sha256(m), m)
    futures = {
        h: engine.executor.submit(theory_task, analyse_fn, m, options, access)
        for h, m in distinct.items()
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
                selection=options.selection,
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
        msg = f"a worker process died ({message(exc)}); rerun to retry"
    else:
        msg = message(exc)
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
