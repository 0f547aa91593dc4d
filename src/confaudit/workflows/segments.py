"""Audit the part of a log where the loop is the model, or say that the log cannot answer.

The samples where the controller is inactive (``--active TOPIC:FIELD`` zero,
``--inactive TOPIC:FIELD`` nonzero), saturated or holds its output still
(:func:`confaudit.maths.segments.find_segments`, with the model file's
``[actuator_limits]``) are found during the audit itself: the streaming audit hands each
block of ``u`` to a :class:`~confaudit.maths.segments.SegmentScan`, which keeps only the
runs, and the activity flags are read from their own topics. A log with nothing to
exclude is thus read once, its audit as without segments. Otherwise the audit reads the
longest remaining segment alone, as a time window of the log, and its result carries the
segments; when that segment is too short, the answer is
:class:`~confaudit.audit.segmented.CannotAnswer`. Where the scan cannot tell (a channel
with very many runs, a sample within rounding of the whole log's tolerance) and for an
identification (:func:`segment_log`), the log's arrays are read and segmented whole. A
log with neither an actuator nor an activity flag has nothing to segment and is audited
whole. No mathematics.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from confaudit.audit.core import AuditResult
from confaudit.audit.segmented import CannotAnswer
from confaudit.logs.active import active_on_grid
from confaudit.logs.assemble import window
from confaudit.logs.read import LogData, TopicField
from confaudit.maths.segments import (
    MIN_ACTIVE_FRACTION,
    Segmentation,
    SegmentScan,
    find_segments,
    segmentation,
    true_runs,
)
from confaudit.model.records import Model
from confaudit.workflows.audit_file import (
    Selection,
    audit_file,
    check_reference,
    check_sample_time,
    model_from_log,
    read_streaming,
)


@dataclass(frozen=True)
class SegmentOptions:
    """How to segment a log: the activity flags, the least active fraction, or not at all.

    A sample is active when every ``active`` flag is nonzero and every ``inactive`` flag
    is zero there.
    """

    active: tuple[TopicField, ...] = ()
    inactive: tuple[TopicField, ...] = ()
    min_active: float = MIN_ACTIVE_FRACTION
    #: Audit every sample, looking for no segment.
    whole_log: bool = False


@dataclass(frozen=True)
class Segmented:
    """A log's segments, the model chosen for it (``None`` for an identification) and the
    selection of the audited part."""

    model: Model | None
    model_source: str | None
    log: LogData
    segments: Segmentation
    selection: Selection | None  # None: the log cannot answer


def segment_log(
    path: str | os.PathLike[str],
    model: tuple[Model, str] | None,
    sel: Selection,
    opts: SegmentOptions,
    *,
    attachment: bool = True,
) -> Segmented | None:
    """The segments of the log at ``path`` within ``sel``'s window, or ``None`` when there
    is nothing to segment (``opts.whole_log``, or no actuator and no activity flag).

    ``model`` ``None``: the log's ``model.toml`` attachment, or, with ``attachment``
    false (an identification, which makes the model), none: limits are then detected.
    """
    if opts.whole_log:
        return None
    p = str(Path(path))
    whole = replace(sel, start=None, end=None)
    chosen: Model | None
    source: str | None
    if model is None and not attachment:
        chosen, source = None, None
        log = read_streaming(path, whole)
    elif model is None:
        log = read_streaming(path, whole)
        chosen, source = model_from_log(log, p)
        if not _fits(log, chosen):
            log = read_streaming(path, whole, chosen)
    else:
        chosen, source = model
        log = read_streaming(path, whole, chosen)
    if chosen is not None:
        check_sample_time(log, chosen, p)
    if log.u is None and not (opts.active or opts.inactive):
        return None
    ts = log.sample_time
    lo, hi = window(sel.start, sel.end, ts, log.samples)
    flag = None
    for tf, wanted in [(tf, True) for tf in opts.active] + [(tf, False) for tf in opts.inactive]:
        on = active_on_grid(
            path, tf, t0_ns=log.t0_ns, sample_time=ts, samples=log.samples, clock=sel.clock
        )[lo:hi]
        on = on if wanted else ~on
        flag = on if flag is None else flag & on
    flags = [str(tf) for tf in opts.active] + [f"not {tf}" for tf in opts.inactive]
    lim = None if chosen is None else chosen.actuator_limits
    use_limits = lim is not None and log.u is not None and lim.n_u == log.u.shape[1]
    seg = find_segments(
        hi - lo,
        None if log.u is None else log.u[lo:hi],
        flag,
        lower=lim.lower if use_limits and lim is not None else None,
        upper=lim.upper if use_limits and lim is not None else None,
        min_active=opts.min_active,
    )
    seg = replace(
        seg,
        t0_ns=log.t0_ns + round(lo * ts * 1e9),
        sample_time=ts,
        active_flag=" and ".join(flags) or None,
    )
    audited = None
    if seg.audited is not None:
        a, b = seg.audited
        # a quarter sample inside the grid points: the window's rounding keeps [a, b)
        audited = replace(sel, start=(lo + a - 0.25) * ts, end=(lo + b - 0.75) * ts)
    return Segmented(chosen, source, log, seg, audited)


def _fits(log: LogData, model: Model) -> bool:
    """The log was read with the widths the model needs (else it is read again with them)."""
    c = model.controller
    return (
        log.y.shape[1] == c.n_y
        and (log.xc is None or log.xc.shape[1] == c.n_c)
        and (log.u is None or c.n_u is None or log.u.shape[1] == c.n_u)
    )


class _Watch:
    """The :class:`~confaudit.workflows.audit_file.RowWatch` of an audit: the scan of its
    ``u``, with the limits of the model audited (of as many channels as ``u`` has)."""

    def __init__(self) -> None:
        self.model: Model | None = None
        self.scan: SegmentScan | None = None

    def begin(self, model: Model) -> None:
        self.model, self.scan = model, None

    def add(self, u: Any) -> None:
        if self.scan is None:
            n_u = u.shape[1] if u.ndim == 2 else 1
            lim = None if self.model is None else self.model.actuator_limits
            use = lim is not None and lim.n_u == n_u
            self.scan = SegmentScan(
                n_u,
                lower=lim.lower if use and lim is not None else None,
                upper=lim.upper if use and lim is not None else None,
            )
        self.scan.add(u)


def audit_segments(
    path: str | os.PathLike[str],
    *,
    model: tuple[Model, str] | None = None,
    selection: Selection | None = None,
    segment_options: SegmentOptions | None = None,
    **audit_kwargs: Any,
) -> AuditResult | CannotAnswer:
    """:func:`~confaudit.workflows.audit_file.audit_file` on the longest segment where the
    loop is the model, its result carrying the segments (the plain audit of the log when
    nothing is excluded, from the one pass that found so); :class:`CannotAnswer` when that
    segment is too short. ``audit_kwargs`` are :func:`audit_file`'s."""
    sel = selection or Selection()
    opts = segment_options or SegmentOptions()
    if opts.whole_log:
        return audit_file(path, model=model, selection=sel, **audit_kwargs)
    watch = _Watch()
    result = audit_file(path, model=model, selection=sel, watch=watch, **audit_kwargs)
    flags = [(tf, True) for tf in opts.active] + [(tf, False) for tf in opts.inactive]
    if watch.scan is None and not flags:  # nothing to segment
        return result
    info = result.log
    inactive = []
    if flags:
        on = None
        for tf, wanted in flags:
            one = active_on_grid(
                path,
                tf,
                t0_ns=info.t0_ns,
                sample_time=info.sample_time,
                samples=info.samples,
                clock=sel.clock,
            )
            one = one if wanted else ~one
            on = one if on is None else on & one
        assert on is not None
        inactive = true_runs(~on)
    if watch.scan is None:
        seg: Segmentation | None = segmentation(
            info.samples, inactive, [], [], min_active=opts.min_active
        )
    else:
        assert watch.scan.rows == info.samples
        seg = watch.scan.result(inactive, min_active=opts.min_active)
    windowed = sel.start is not None or sel.end is not None
    if seg is None or (not seg.can_answer and windowed):
        # the scan cannot tell, or the answer names the whole log: read its arrays
        return _from_arrays(path, model, sel, opts, audit_kwargs)
    if seg.whole_log:
        return result
    names = [str(tf) for tf in opts.active] + [f"not {tf}" for tf in opts.inactive]
    ts = info.sample_time
    seg = replace(seg, t0_ns=info.t0_ns, sample_time=ts, active_flag=" and ".join(names) or None)
    if seg.audited is None:
        described = info.info if isinstance(info, LogData) else info  # not its arrays
        return CannotAnswer(str(Path(path)), result.model, result.model_source, described, seg)
    lo = 0 if sel.start is None else window(sel.start, None, ts, sys.maxsize)[0]
    a, b = seg.audited
    # a quarter sample inside the grid points: the window's rounding keeps [a, b)
    audited = replace(sel, start=(lo + a - 0.25) * ts, end=(lo + b - 0.75) * ts)
    return replace(audit_file(path, model=model, selection=audited, **audit_kwargs), segments=seg)


def _from_arrays(
    path: str | os.PathLike[str],
    model: tuple[Model, str] | None,
    sel: Selection,
    opts: SegmentOptions,
    audit_kwargs: dict[str, Any],
) -> AuditResult | CannotAnswer:
    """:func:`audit_segments` from the segments of the log's arrays (:func:`segment_log`)."""
    found = segment_log(path, model, sel, opts)
    if found is None:
        return audit_file(path, model=model, selection=sel, **audit_kwargs)
    if found.model is None or found.model_source is None:  # not with an attachment asked for
        return audit_file(path, model=model, selection=sel, **audit_kwargs)
    chosen = (found.model, found.model_source)
    check_reference(found.model, sel)  # before any answer: a setpoint the model cannot take
    if found.selection is None:
        return CannotAnswer(str(Path(path)), *chosen, found.log.info, found.segments)
    if found.segments.whole_log:  # the audit of the log as it is, as without segments
        return audit_file(path, model=chosen, selection=sel, **audit_kwargs)
    result = audit_file(path, model=chosen, selection=found.selection, **audit_kwargs)
    return replace(result, segments=found.segments)
