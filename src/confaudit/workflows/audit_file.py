"""Glue from files to an :class:`~confaudit.audit.core.AuditResult` (used by ``audit`` and ``batch``).

Reads the log, chooses the model (``--model`` if given, else the log's ``model.toml``
attachment), checks that the two agree in their dimensions, and audits. An operating
point stored in the log's metadata (``y_offset``, written by ``confaudit import``) is
given to a model that has none; a model whose own ``y_offset`` differs is refused. No
mathematics.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol, get_args

import numpy as np

from confaudit import _jit, limits
from confaudit._validate import frozen
from confaudit.audit.analyse import Tap
from confaudit.audit.attacker_audit import audit_with_attacker_model
from confaudit.audit.core import (
    AuditOptions,
    AuditResult,
    analyser,
    audit,
    audit_result,
    audit_theory,
)
from confaudit.errors import LogError, ModelError
from confaudit.logs.assemble import DEFAULT_MEASUREMENT, check_align
from confaudit.logs.grid import AlignRule
from confaudit.logs.importmeta import parse_y_offset_text
from confaudit.logs.logdata import Clock
from confaudit.logs.read import LogData, ReadOptions, TopicField, read_log
from confaudit.logs.sources import detect
from confaudit.logs.stream import GridPlan, LogStream, NotStreamable, read_streamed
from confaudit.maths.reference import KnownReference, hold_last, judge_setpoint, reference_response
from confaudit.maths.theory import TheoryResult
from confaudit.model.file import loads_model, open_model
from confaudit.model.records import Model
from confaudit.model.reference import Reference

#: Relative difference of two sample times that still counts as the same.
SAMPLE_TIME_RTOL = 1e-9


@dataclass(frozen=True)
class Selection:
    """Which channels of the log to use (``None``: our layout's defaults)."""

    measurement: tuple[TopicField, ...] | None = None
    controller_state: TopicField | None = None
    actuator: TopicField | None = None
    start: float | None = None
    end: float | None = None
    sample_time: float | None = None
    #: Which time of each message places it on the grid (``log``, ``publish``, ``header``).
    clock: Clock = "log"
    #: The logged setpoint ``r`` of a model with a ``[reference]`` (``--reference``).
    reference: TopicField | None = None
    #: The topic whose message times make the grid (``None``: the first measurement topic).
    grid: TopicField | None = None
    #: How the other channels are brought onto the grid (``hold``, ``nearest``).
    align: AlignRule = "hold"

    def __post_init__(self) -> None:
        clocks = get_args(Clock)
        if not isinstance(self.clock, str) or self.clock not in clocks:
            raise LogError(
                f"expected one of {', '.join(clocks)}, got {self.clock!r}", parameter="clock"
            )
        check_align(self.align)
        if self.sample_time is not None:
            limits.check_sample_time(self.sample_time, error=LogError, parameter="sample_time")


#: Told ``(samples audited, samples in all)`` as a streaming audit goes.
Progress = Callable[[int, int], None]


class RowWatch(Protocol):
    """Sees the logged actuator of the rows an audit reads, in order (e.g. to find the
    segments where ``u`` holds still in the same pass): :meth:`begin` at each pass over
    the log with the model audited, then :meth:`add` with each block of ``u``."""

    def begin(self, model: Model) -> None: ...
    def add(self, u: Any) -> None: ...


class StatedLog(Protocol):
    """What the model checks read of a log: its statements and its sample time."""

    @property
    def model_toml(self) -> str | None: ...
    @property
    def model_toml_problem(self) -> str | None: ...
    @property
    def sample_time(self) -> float: ...
    @property
    def sample_time_source(self) -> str: ...
    @property
    def y_offset(self) -> Any: ...


@dataclass(frozen=True)
class _Planned:
    """A log as a streaming pass plans it (:class:`StatedLog` before the rows are read)."""

    plan: GridPlan
    n_y: int

    @property
    def model_toml(self) -> str | None:
        return self.plan.model_toml

    @property
    def model_toml_problem(self) -> str | None:
        return self.plan.model_toml_problem

    @property
    def sample_time(self) -> float:
        return self.plan.sample_time

    @property
    def sample_time_source(self) -> str:
        return self.plan.sample_time_source

    @property
    def y_offset(self) -> Any:
        text = self.plan.metadata.get("confaudit", {}).get("y_offset")
        return None if text is None else parse_y_offset_text(text, self.n_y, LogError)


def load_audit_model(model_path: str | os.PathLike[str] | None) -> tuple[Model, str] | None:
    """The model of ``--model`` and where it came from, or ``None`` when not given."""
    if model_path is None:
        return None
    model, path = open_model(model_path)
    return model, str(path)


def model_from_log(log: StatedLog, log_path: str) -> tuple[Model, str]:
    """The model attached to the log as ``model.toml``."""
    if log.model_toml is None:
        if log.model_toml_problem is not None:
            raise LogError(
                f"{log_path}: its model.toml attachment is unreadable: {log.model_toml_problem}",
                fix="model",
            )
        raise LogError(f"{log_path}: the log has no model.toml attachment", fix="model")
    try:
        return loads_model(log.model_toml, source=f"{log_path}:model.toml"), "attachment model.toml"
    except ModelError as exc:
        raise LogError(
            f"{log_path}: its model.toml attachment is unusable ({exc})", fix="model"
        ) from None


def read_for_model(path: str | os.PathLike[str], model: Model | None, sel: Selection) -> LogData:
    """Read the log, checking its channels and its sample time against the model's.

    The model's sample time is a candidate for the log's, never an override: a log whose
    metadata (or message spacing) says otherwise is refused, unless the user gave the
    sample time explicitly (``sel.sample_time``).
    """
    log = read_log(path, **read_options(model, sel))
    if model is not None:
        check_sample_time(log, model, str(path))
    return log


def read_streaming(
    path: str | os.PathLike[str], sel: Selection, model: Model | None = None
) -> LogData:
    """:func:`read_for_model` by streaming passes where the file allows: the memory of the
    arrays only, not of the file and its decoded chunks (at 10^6 samples of a recorded log
    0.3 GB instead of 0.9); a log that cannot be streamed is read into memory."""
    target = _stream_target(path, sel)
    if target is not None:
        try:
            log = read_streamed(target, **read_options(model, sel))
        except NotStreamable:
            pass  # a log that cannot be read in order
        else:
            if model is not None:
                check_sample_time(log, model, str(path))
            return log
    return read_for_model(path, model, sel)


def read_options(model: Model | None, sel: Selection) -> ReadOptions:
    """The reader's options for ``sel``, with the widths and sample time of ``model``."""
    c = model.controller if model is not None else None
    return ReadOptions(
        measurement=list(sel.measurement) if sel.measurement else None,
        controller_state=sel.controller_state,
        actuator=sel.actuator,
        sample_time=sel.sample_time,
        model_sample_time=None if model is None else model.sample_time,
        start=sel.start,
        end=sel.end,
        clock=sel.clock,
        grid=sel.grid,
        align=sel.align,
        expected_dims=None if c is None else c.n_y,
        expected_xc_dims=None if c is None else c.n_c,
        expected_u_dims=None if c is None else c.n_u,
    )


def sample_times_agree(log: StatedLog, model: Model) -> bool:
    """The log's grid and the model's discretisation have the same sample time."""
    return abs(log.sample_time - model.sample_time) <= SAMPLE_TIME_RTOL * model.sample_time


def check_sample_time(log: StatedLog, model: Model, log_path: str) -> None:
    """Refuse a model whose sample time is not the log's (a verdict computed from the wrong
    model is worse than none), unless the log's was given explicitly."""
    if sample_times_agree(log, model) or log.sample_time_source == "argument":
        return
    raise LogError(
        f"{log_path}: the log's sample time is {log.sample_time:g} s (from its "
        f"{log.sample_time_source}) but the model's is {model.sample_time:g} s: the model "
        "does not describe this log",
        fix="sample_time",
    )


def audit_file(
    path: str | os.PathLike[str],
    *,
    model: tuple[Model, str] | None = None,
    selection: Selection | None = None,
    options: AuditOptions | None = None,
    theory: TheoryResult | None = None,
    keep_traces: bool = False,
    tap: Tap | None = None,
    progress: Progress | None = None,
    traces: bool = True,
    attacker: tuple[Model, str] | None = None,
    watch: RowWatch | None = None,
) -> AuditResult:
    """Read and audit the log at ``path``.

    ``model`` is ``(Model, source)`` from :func:`load_audit_model`, or ``None`` to use the
    log's attachment; ``theory`` may carry a verdict already computed for that model.
    The log streams past in bounded memory (:mod:`confaudit.logs.stream`; a log that cannot
    be read in order is read into memory); ``keep_traces`` reads it into memory and keeps
    every per-sample trace. ``tap`` sees every block of every decimated series (see
    :class:`~confaudit.audit.analyse.Analyser`); ``progress`` is told the samples audited
    and their number as the streaming audit goes. ``traces=False`` keeps no decimated
    traces (an audit for its JSON alone: no report or ``.rrd`` can be drawn from it).
    ``attacker`` is the attacker's own model (``--attacker-model``), given the log's
    operating point like the true model; its audit is read into memory (the true errors
    are a recursion over the log's whole sample pattern), as are ROS bags and logs placed
    on their publish or header times (the streaming reader places MCAP log times).
    ``watch`` sees the rows of ``u`` audited (:class:`RowWatch`).
    """
    sel = selection or Selection()
    opt = options or AuditOptions()
    with contextlib.suppress(OSError):
        _jit.expect_input(os.stat(path).st_size)  # a large log: compiled kernels at once
    # a logged setpoint is read in a second pass and removed from the arrays: in memory
    streams = not keep_traces and attacker is None and sel.reference is None
    target = _stream_target(path, sel) if streams else None
    if target is not None:
        try:
            return _streaming(
                target, model, sel, opt, theory, tap, progress, traces, str(Path(path)), watch
            )
        except NotStreamable:
            pass  # a log that cannot be read in order: read it into memory
    return _in_memory(path, model, sel, opt, theory, tap, attacker, keep_traces, traces, watch)


def _stream_target(path: str | os.PathLike[str], sel: Selection) -> Path | None:
    """The file a streaming pass reads for ``path`` (its format streams:
    :attr:`~confaudit.logs.sources.LogFormat.streams`), or ``None`` when it cannot."""
    if sel.clock != "log":
        return None
    first = sel.measurement[0] if sel.measurement else TopicField(DEFAULT_MEASUREMENT)
    if sel.grid is not None and (sel.grid.topic, sel.grid.field) not in (
        (first.topic, None),
        (first.topic, first.field),
    ):
        return None  # the grid of another topic: every measurement is aligned, in memory
    try:
        found = detect(path)
    except LogError:  # the in-memory reader says why, in one line
        return None
    return found.path if found.format.streams else None


def _in_memory(
    path: str | os.PathLike[str],
    model: tuple[Model, str] | None,
    sel: Selection,
    opt: AuditOptions,
    theory: TheoryResult | None,
    tap: Tap | None = None,
    attacker: tuple[Model, str] | None = None,
    keep_traces: bool = True,
    traces: bool = True,
    watch: RowWatch | None = None,
) -> AuditResult:
    """The audit of a log read into memory (``keep_traces``: with every per-sample trace;
    else its result holds what a streaming audit's does)."""
    p = str(Path(path))
    if model is None:
        # the attachment is needed before the dimensions can be checked: read twice only
        # when the attached model disagrees with the default topics' widths
        log = read_for_model(path, None, sel)
        chosen, source = model_from_log(log, p)
        log = _recheck(path, log, chosen, sel)
    else:
        chosen, source = model
        log = read_for_model(path, chosen, sel)
    chosen = with_log_offset(chosen, log, p)
    if watch is not None:
        watch.begin(chosen)
        if log.u is not None:
            watch.add(log.u)
    known: KnownReference | None = None
    if sel.reference is not None:
        theory = theory if theory is not None else audit_theory(chosen, opt.theory, opt.access)
        log, known = _without_reference(path, log, chosen, sel, opt, theory)
    _begin(tap, log.sample_time, log.t0_ns)
    if attacker is not None:
        return audit_with_attacker_model(
            log, chosen, with_log_offset(attacker[0], log, p), opt, log_path=p,
            model_source=source, attacker_source=attacker[1], theory=theory,
            keep_traces=keep_traces, traces=traces, tap=tap,
        )  # fmt: skip
    result = audit(
        log,
        chosen,
        opt,
        log_path=p,
        model_source=source,
        theory=theory,
        tap=tap,
        keep_traces=keep_traces,
        decimate=traces,
    )
    return result if known is None else replace(result, reference=known)


def check_reference(model: Model, sel: Selection) -> Reference | None:
    """The model's ``[reference]`` when ``sel`` names a logged setpoint (``None`` when it
    names none); a model without one says nothing of how the setpoint enters."""
    if sel.reference is None:
        return None
    if model.reference is None:
        raise ModelError(
            f"the model has no [reference] table: it says nothing of how the setpoint "
            f"{sel.reference} enters the controller",
            parameter="reference",
        )
    return model.reference


def _without_reference(
    path: str | os.PathLike[str],
    log: LogData,
    model: Model,
    sel: Selection,
    opt: AuditOptions,
    th: TheoryResult,
) -> tuple[LogData, KnownReference]:
    """The log with the known setpoint's part removed (:func:`reference_response`), and
    what the audit reports of it. ``r`` is read in a second pass as the actuator channel
    of the same measurement grid, so it lands on the same samples."""
    assert sel.reference is not None
    topic = str(sel.reference)
    ref = check_reference(model, sel)
    assert ref is not None
    options = read_options(None, replace(sel, controller_state=None, actuator=sel.reference))
    options["sample_time"] = log.sample_time
    second = read_log(path, **options)
    r = second.u
    if r is None or second.samples != log.samples or second.t0_ns != log.t0_ns:
        raise LogError(
            f"{topic}: the setpoint is not on the measurement's grid", parameter="reference"
        )
    if r.shape[1] != ref.n_r:
        raise LogError(
            f"{topic}: has {r.shape[1]} values per message but the model's reference has {ref.n_r}",
            parameter="reference",
        )
    if not np.any(np.all(np.isfinite(r), axis=1)):
        raise LogError(f"{topic}: no setpoint message in the audited window", parameter="reference")
    held, filled = hold_last(r)
    y_r, xc_r, u_r = reference_response(model, held)
    free = replace(
        log,
        y=frozen(log.y - y_r),
        xc=None if log.xc is None else frozen(log.xc - xc_r),
        u=None if log.u is None or u_r is None else frozen(log.u - u_r),
    )
    verdicts = judge_setpoint(
        model,
        th,
        opt.theory,
        paper_attacker=th.access is None or th.access.is_paper(model.controller.n_y),
    )
    return free, KnownReference(topic, filled, verdicts)


def _streaming(
    path: str | os.PathLike[str],
    model: tuple[Model, str] | None,
    sel: Selection,
    opt: AuditOptions,
    theory: TheoryResult | None,
    tap: Tap | None,
    progress: Progress | None = None,
    traces: bool = True,
    log_path: str | None = None,
    watch: RowWatch | None = None,
) -> AuditResult:
    """One pass over the file (two when the grid it planned did not hold, :mod:`.logs.stream`);
    ``log_path``: the path the user named (a ROS 2 bag directory holding the file)."""
    p = log_path if log_path is not None else str(Path(path))
    plan: GridPlan | None = None
    th = theory
    for _ in range(2):
        options = read_options(None if model is None else model[0], sel)
        with LogStream(path, options, plan) as stream:
            header = stream.header()
            if model is None:
                chosen, source = model_from_log(_Planned(header.plan, 0), p)
                c = chosen.controller
                options["expected_dims"] = c.n_y
                options["expected_xc_dims"] = c.n_c
                options["expected_u_dims"] = c.n_u
            else:
                chosen, source = model
            planned = _Planned(header.plan, chosen.controller.n_y)
            fits = sample_times_agree(planned, chosen) or planned.sample_time_source == "argument"
            chosen = with_log_offset(chosen, planned, p)
            if watch is not None:
                watch.begin(chosen)
            th = th if th is not None else audit_theory(chosen, opt.theory, opt.access)
            plan_ = header.plan
            # the window's first grid point on the log's clock (LogInfo.t0_ns of the pass)
            _begin(tap, plan_.sample_time, plan_.t0 + round(plan_.lo * plan_.sample_time * 1e9))
            an = analyser(
                chosen,
                th,
                opt,
                samples=header.window_samples,
                has_xc=header.plan.has_xc,
                has_u=header.plan.has_u,
                tap=tap,
                decimate=traces,
            )
            total = header.window_samples

            def add(y: Any, xc: Any, u: Any, an: Any = an, total: int = total) -> None:
                an.add(y, xc, u)
                if watch is not None and u is not None:
                    watch.add(u)
                if progress is not None:
                    progress(an.rows, total)

            # a model that does not fit the planned grid: the pass only checks the plan
            end = stream.run(add if fits else _discard)
        if end.info is not None:
            check_sample_time(end.info, chosen, p)
            return audit_result(an.finish(), end.info, chosen, th, log_path=p, model_source=source)
        plan = end.retry
    raise NotStreamable("the grid planned twice did not hold")


def _discard(*rows: Any) -> None:
    return None


def _begin(tap: Tap | None, sample_time: float, t0_ns: int) -> None:
    """A pass starts: what the tap saw of an earlier one is void (its ``begin``, if any;
    grid point 0 is at ``t0_ns`` on the log's clock)."""
    begin = getattr(tap, "begin", None)
    if begin is not None:
        begin(sample_time, t0_ns)


def with_log_offset(model: Model, log: StatedLog, log_path: str) -> Model:
    """``model`` with the operating point of the log's metadata when it has none of its own."""
    stated = log.y_offset
    own = model.controller.y_offset
    if stated is None:
        return model
    if own is None:
        return model.with_controller(replace(model.controller, y_offset=stated))
    # a rounding-sized difference (40 against 313.15 - 273.15) is no disagreement
    if own.shape != stated.shape or not np.allclose(own, stated, rtol=1e-9, atol=1e-12):
        raise ModelError(
            f"{log_path}: the log's metadata y_offset {stated.tolist()} differs from the "
            f"model's controller.y_offset {own.tolist()}"
        )
    return model


def _recheck(path: str | os.PathLike[str], log: LogData, model: Model, sel: Selection) -> LogData:
    c = model.controller
    dims_ok = log.y.shape[1] == c.n_y
    xc_ok = log.xc is None or log.xc.shape[1] == c.n_c
    u_ok = log.u is None or c.n_u is None or log.u.shape[1] == c.n_u
    if dims_ok and xc_ok and u_ok:
        check_sample_time(log, model, str(path))
        return log
    return read_for_model(path, model, sel)
