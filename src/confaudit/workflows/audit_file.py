"""Glue from files to an :class:`~confaudit.audit.core.AuditResult` (used by ``audit`` and ``batch``).

Reads the log, chooses the model (``--model`` if given, else the log's ``model.toml``
attachment), checks that the two agree in their dimensions, and audits. An operating
point stored in the log's metadata (``y_offset``, written by ``confaudit import``) is
given to a model that has none; a model whose own ``y_offset`` differs is refused. No
mathematics.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from confaudit.audit.attacker_audit import audit_with_attacker_model
from confaudit.audit.core import AuditOptions, AuditResult, audit
from confaudit.errors import LogError, ModelError
from confaudit.logs.logdata import Clock
from confaudit.logs.read import LogData, TopicField, read_log
from confaudit.maths.theory import TheoryResult
from confaudit.model.file import loads_model, open_model
from confaudit.model.records import Model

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


def load_audit_model(model_path: str | os.PathLike[str] | None) -> tuple[Model, str] | None:
    """The model of ``--model`` and where it came from, or ``None`` when not given."""
    if model_path is None:
        return None
    model, path = open_model(model_path)
    return model, str(path)


def model_from_log(log: LogData, log_path: str) -> tuple[Model, str]:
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
    c = model.controller if model is not None else None
    log = read_log(
        path,
        measurement=list(sel.measurement) if sel.measurement else None,
        controller_state=sel.controller_state,
        actuator=sel.actuator,
        sample_time=sel.sample_time,
        model_sample_time=None if model is None else model.sample_time,
        start=sel.start,
        end=sel.end,
        clock=sel.clock,
        expected_dims=None if c is None else c.n_y,
        expected_xc_dims=None if c is None else c.n_c,
        expected_u_dims=None if c is None else c.n_u,
    )
    if model is not None:
        check_sample_time(log, model, str(path))
    return log


def sample_times_agree(log: LogData, model: Model) -> bool:
    """The log's grid and the model's discretisation have the same sample time."""
    return abs(log.sample_time - model.sample_time) <= SAMPLE_TIME_RTOL * model.sample_time


def check_sample_time(log: LogData, model: Model, log_path: str) -> None:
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
    attacker: tuple[Model, str] | None = None,
) -> AuditResult:
    """Read and audit the log at ``path``.

    ``model`` is ``(Model, source)`` from :func:`load_audit_model`, or ``None`` to use the
    log's attachment; ``theory`` may carry a verdict already computed for that model.
    ``attacker`` is the attacker's own model (``--attacker-model``), given the log's
    operating point like the true model.
    """
    sel = selection or Selection()
    p = str(Path(path))
    if model is None:
        # the attachment is needed before the dimensions can be checked: read twice only
        # in the rare case that the first read's defaults disagree with the model
        log = read_for_model(path, None, sel)
        chosen, source = model_from_log(log, p)
        log = _recheck(path, log, chosen, sel)
    else:
        chosen, source = model
        log = read_for_model(path, chosen, sel)
    chosen = with_log_offset(chosen, log, p)
    if attacker is None:
        return audit(log, chosen, options, log_path=p, model_source=source, theory=theory)
    return audit_with_attacker_model(
        log, chosen, with_log_offset(attacker[0], log, p), options, log_path=p,
        model_source=source, attacker_source=attacker[1], theory=theory,
    )  # fmt: skip


def with_log_offset(model: Model, log: LogData, log_path: str) -> Model:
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
