"""The Python API: what the command line does, for a notebook (docs/api.md).

Each function returns the record the command line renders, with ``to_json()`` giving the
keys of its ``--json`` output: :func:`check` a
:class:`~confaudit.maths.theory.TheoryResult` (``confaudit check``), :func:`audit_log` and
:func:`audit_arrays` an :class:`~confaudit.audit.core.AuditResult` (``confaudit audit``).
:func:`audit_arrays` audits arrays in memory through the very path an MCAP log takes
(:meth:`LogData.from_arrays <confaudit.logs.logdata.LogData.from_arrays>`, then
:func:`~confaudit.audit.core.audit`), so it gives the numbers the same data give as a log.

Models come from a file or a bundled name (:func:`load_model`), or from python-control
``StateSpace`` objects or arrays (:meth:`Model.from_statespace
<confaudit.model.records.Model.from_statespace>`). Errors are
:class:`~confaudit.errors.ConfauditError` subclasses whose message names the argument.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Literal, get_args

import numpy.typing as npt

from confaudit.audit.core import AuditOptions, AuditResult, audit
from confaudit.audit.segmented import CannotAnswer
from confaudit.errors import LogError, ModelError, RecordError
from confaudit.logs.grid import AlignRule
from confaudit.logs.logdata import Clock, LogData, TopicField, parse_topic_field
from confaudit.logs.schemas import Encoding
from confaudit.logs.write import WriteResult
from confaudit.maths.estimators.replay import EstimatorName, parse_estimators
from confaudit.maths.riccati import Backend
from confaudit.maths.segments import MIN_ACTIVE_FRACTION
from confaudit.maths.simulate import Block
from confaudit.maths.simulate import simulate as _simulate
from confaudit.maths.theory import TheoryOptions, TheoryResult
from confaudit.model import file
from confaudit.model.channels import tap_spec
from confaudit.model.records import Model
from confaudit.workflows.access import AccessRequest, check_model
from confaudit.workflows.audit_file import Selection
from confaudit.workflows.record import record as _record
from confaudit.workflows.segments import SegmentOptions, audit_segments

__all__ = [
    "EncodingName",
    "EstimatorName",
    "ModelLike",
    "audit_arrays",
    "audit_log",
    "check",
    "load_model",
    "record",
    "simulate",
]

#: Channel encodings of :func:`record` (``confaudit record --encoding``).
EncodingName = Literal["protobuf", "ros2", "json"]
#: A :class:`Model`, a model file, or the name of a bundled model (``three-tank-KS``).
ModelLike = Model | str | os.PathLike[str]
#: ``model_source`` of an audit whose model was given as an object.
IN_MEMORY_MODEL = "in-memory model"
#: ``log`` of an audit of arrays (there is no file).
ARRAYS_LOG = "<arrays>"


def load_model(path_or_name: str | os.PathLike[str]) -> Model:
    """Read the model file at ``path_or_name``, or the bundled model of that name.

    Parameters
    ----------
    path_or_name
        A TOML model file (docs/model-file.md), or ``three-tank-KS``, ``three-tank-KU``,
        ``three-tank-KI`` (``.toml`` optional): the paper's Section 5 models.

    Raises
    ------
    ModelError
        The file is missing or malformed (the message names the key).
    """
    return file.load_model(file.resolve_model_path(path_or_name))


def check(
    model: ModelLike,
    *,
    sensors: str | Sequence[int] | None = None,
    actuators: str | Sequence[int] | None = None,
    estimate: Literal["predictor", "filter", "smoother"] = "predictor",
    lag: int = 50,
    epsilon: float = 1e-3,
    min_residual: float = 0.01,
    unit_circle_tol: float = 1e-9,
    horizon: int = 10**6,
    backend: Backend = "numba",
) -> TheoryResult:
    """The verdict from the model alone, as ``confaudit check`` gives it.

    Theorem 1 / Corollary 1 and Propositions 2-4 of the paper: can a listener on the sensor
    channel estimate the controller state perfectly, and how fast.

    Parameters
    ----------
    model
        A :class:`Model`, a model file or a bundled model's name.
    sensors, actuators
        The attacker's taps (docs/attackers.md): rows of ``y`` and of ``u`` as 0-based
        indices, channel names, ``"all"`` or ``"none"``; default every sensor, no actuator.
    estimate, lag
        ``"predictor"`` (the paper's), ``"filter"`` or ``"smoother"`` with fixed lag ``lag``.
    epsilon
        ``leak_time`` is the first ``k`` with ``tr Sc(k) <= epsilon * prior_trace``; in (0, 1).
    min_residual
        ``partial`` rather than ``confidential`` below this ``residual_ratio``; in (0, 1).
    unit_circle_tol
        ``|rho(Ac) - 1|`` within this counts as a mode on the unit circle; in [0, 0.5).
    horizon
        Steps of the Riccati recursion (the paper ran ``10**6``); at least 1.
    backend
        Engine of the recursion: ``"numba"`` or the ``"numpy"`` reference.

    Returns
    -------
    TheoryResult
        ``verdict``, ``leak_time``, ``attacker_error_trace``, ...; ``to_json()`` is what
        ``confaudit check --json`` prints.

    Raises
    ------
    ModelError
        A malformed model, or an option out of range.
    TheoryError
        A matrix equation could not be solved to the required accuracy.
    """
    options = _theory_options(epsilon, min_residual, unit_circle_tol, horizon, backend)
    request = _request(sensors, actuators, estimate, lag)
    return check_model(_model(model)[0], request, options).result


def audit_log(
    path: str | os.PathLike[str],
    model: ModelLike | None = None,
    *,
    measurement: str | Sequence[str] | None = None,
    controller_state: str | None = None,
    actuator: str | None = None,
    start: float | None = None,
    end: float | None = None,
    sample_time: float | None = None,
    clock: Clock = "log",
    grid: str | None = None,
    align: AlignRule = "hold",
    estimators: Sequence[EstimatorName] | str | None = None,
    sensors: str | Sequence[int] | None = None,
    actuators: str | Sequence[int] | None = None,
    estimate: Literal["predictor", "filter", "smoother"] = "predictor",
    lag: int = 50,
    epsilon: float = 1e-3,
    min_residual: float = 0.01,
    unit_circle_tol: float = 1e-9,
    horizon: int = 10**6,
    backend: Backend = "numba",
    keep_traces: bool = False,
    active: str | Sequence[str] = (),
    inactive: str | Sequence[str] = (),
    min_active: float = MIN_ACTIVE_FRACTION,
    whole_log: bool = False,
) -> AuditResult | CannotAnswer:
    """Audit a log, as ``confaudit audit LOG`` does.

    Parameters
    ----------
    path
        The log: an MCAP file, ours (``confaudit record``/``import``) or a foreign ROS 2,
        protobuf or JSON one, or a ROS bag (a ROS 2 bag directory or ``.db3``, a ROS 1
        ``.bag``), intact or damaged (docs/log-layout.md).
    model
        A :class:`Model`, a model file or a bundled name; ``None`` uses the log's
        ``model.toml`` attachment.
    measurement
        Sensor channel(s) ``TOPIC[:FIELD]``, several concatenated in order (default
        ``/plant/y``).
    controller_state, actuator
        ``TOPIC[:FIELD]`` of the logged controller state and actuator signal (default
        ``/controller/xc`` and ``/plant/u`` when the log has them).
    start, end
        Audit only this window, in seconds after the log's first sample (inclusive).
    sample_time
        Override the sample period (seconds; default the model's).
    clock
        ``"log"``, ``"publish"`` or ``"header"``: which time of each message places it on
        the sample grid (``--time``).
    grid
        ``TOPIC[:FIELD]`` whose message times make the sample grid (``--grid``; default
        the first measurement topic).
    align
        ``"hold"`` or ``"nearest"``: how the other channels are brought onto the grid
        (``--align``; docs/log-layout.md, "Channels at different rates").
    estimators
        A subset of ``"kalman"``, ``"observer"``, ``"replica"`` (a list, or one string
        ``"kalman,observer"``); default every one the model allows.
    sensors, actuators, estimate, lag
        The attacker, as for :func:`check`: only the tapped channels are replayed and
        ``kalman`` is the optimal estimator of that kind.
    epsilon, min_residual, unit_circle_tol, horizon, backend
        As for :func:`check`.
    keep_traces
        Read the log into memory and keep every per-sample trace (``result.log.y``,
        ``result.estimators[name].trace``, ``.error``, ...). By default the log streams
        past in bounded memory and the result holds the numbers and the decimated traces
        (``result.series``) only; the numbers are the same either way.
    active, inactive, min_active, whole_log
        Where the loop is the model (``--active``, ``--inactive``, ``--min-active``,
        ``--whole-log``; docs/commands.md): ``TOPIC:FIELD`` flags, nonzero for active
        (``active``) or inactive (``inactive``). The audit reads the longest segment where
        the controller is active and its output neither at a limit nor held constant.

    Returns
    -------
    AuditResult or CannotAnswer
        The verdict beside what the log shows (``result.segments``: the segments, when the
        log was segmented); :class:`~confaudit.audit.segmented.CannotAnswer` when too
        little of the log follows the model. ``to_json()`` is the ``--json`` output.

    Raises
    ------
    LogError
        The log is unreadable, lacks a topic, has no usable measurement, or its channels'
        widths disagree with the model.
    ModelError
        A malformed model, an estimator the model does not allow, an option out of range.
    """
    for name, flag in (("keep_traces", keep_traces), ("whole_log", whole_log)):
        if not isinstance(flag, bool):
            raise ModelError(f"expected True or False, got {flag!r:.60}", parameter=name)
    if not isinstance(min_active, int | float) or isinstance(min_active, bool):
        raise ModelError(
            f"must be a fraction in [0, 1], got {min_active!r:.60}", parameter="min_active"
        )
    selection = Selection(
        measurement=_topics(measurement),
        controller_state=_topic(controller_state, "controller_state"),
        actuator=_topic(actuator, "actuator"),
        start=start,
        end=end,
        sample_time=sample_time,
        clock=clock,
        grid=_topic(grid, "grid"),
        align=align,
    )
    options = AuditOptions(
        theory=_theory_options(epsilon, min_residual, unit_circle_tol, horizon, backend),
        estimators=_estimators(estimators),
        access=_request(sensors, actuators, estimate, lag),
    )
    chosen = None if model is None else _model(model)
    segments = SegmentOptions(
        active=_topics(active) or (),
        inactive=_topics(inactive) or (),
        min_active=min_active,
        whole_log=whole_log,
    )
    return audit_segments(
        path,
        model=chosen,
        selection=selection,
        segment_options=segments,
        options=options,
        keep_traces=keep_traces,
    )


def audit_arrays(
    y: npt.ArrayLike,
    model: ModelLike,
    xc: npt.ArrayLike | None = None,
    u: npt.ArrayLike | None = None,
    *,
    sample_time: float | None = None,
    t0_ns: int = 0,
    estimators: Sequence[EstimatorName] | str | None = None,
    epsilon: float = 1e-3,
    min_residual: float = 0.01,
    unit_circle_tol: float = 1e-9,
    horizon: int = 10**6,
    backend: Backend = "numba",
) -> AuditResult:
    """Audit arrays in memory: row ``k`` is sample ``k``, as a log's grid would hold it.

    The numbers are those of :func:`audit_log` on an MCAP log of the same arrays: the
    arrays become the :class:`~confaudit.logs.logdata.LogData` the reader would give
    (:meth:`~confaudit.logs.logdata.LogData.from_arrays`) and take the same audit.

    Parameters
    ----------
    y
        ``(samples, n_y)`` measurements (what a listener on the sensor channel sees); a
        row with any NaN or infinity is a missing sample, as a gap in a log.
    model
        A :class:`Model`, a model file or a bundled name.
    xc, u
        ``(samples, n_c)`` controller states and ``(samples, n_u)`` actuator signals, when
        known (NaN where absent): the audit measures the estimators' errors against them.
    sample_time
        Seconds between rows (default the model's).
    t0_ns
        Time of row 0 in nanoseconds (reported as ``t0_ns``).
    estimators, epsilon, min_residual, unit_circle_tol, horizon, backend
        As for :func:`audit_log`.

    Returns
    -------
    AuditResult
        As :func:`audit_log`'s; its ``log`` is ``"<arrays>"``.

    Raises
    ------
    ArrayError
        Arrays of the wrong shape (widths other than the model's, different lengths, not
        2-D), not real numbers, or without one usable row of ``y``.
    ModelError
        As for :func:`audit_log`.
    """
    m, source = _model(model)
    c = m.controller
    log = LogData.from_arrays(
        y,
        xc,
        u,
        sample_time=m.sample_time if sample_time is None else sample_time,
        t0_ns=t0_ns,
        expected_dims=c.n_y,
        expected_xc_dims=c.n_c,
        expected_u_dims=c.n_u,
    )
    options = AuditOptions(
        theory=_theory_options(epsilon, min_residual, unit_circle_tol, horizon, backend),
        estimators=_estimators(estimators),
    )
    return audit(log, m, options, log_path=ARRAYS_LOG, model_source=source)


def simulate(model: ModelLike, steps: int, *, seed: int = 0) -> Block:
    """Simulate the closed loop of eqs. (1)-(2) for ``steps`` samples, as ``record`` does.

    The run starts in steady state (Assumption 3) and draws its noise from
    ``numpy.random.default_rng(seed)``: the same ``seed`` gives the same samples as
    ``confaudit record --seed``.

    Returns
    -------
    Block
        ``y``, ``u``, ``x``, ``xc``: ``(steps, n)`` arrays, row ``k`` sample ``k``.

    Raises
    ------
    ModelError
        The model has no plant or no actuator map, or its closed loop is unstable.
    RecordError
        ``steps`` or ``seed`` out of range.
    """
    return _simulate(_model(model)[0], steps, seed)


def record(
    model: ModelLike,
    path: str | os.PathLike[str],
    steps: int,
    *,
    seed: int = 0,
    encoding: EncodingName = "protobuf",
    t0_ns: int = 0,
    force: bool = False,
) -> WriteResult:
    """Simulate ``steps`` samples and write them as an MCAP log, as ``confaudit record``.

    The log has the layout of docs/log-layout.md with the model attached, and is written
    atomically (never a partial file at ``path``).

    Raises
    ------
    ModelError
        As for :func:`simulate`.
    RecordError
        ``steps``, ``seed`` or ``t0_ns`` out of range, an unknown ``encoding``.
    OutputError
        ``path`` exists (without ``force``) or cannot be written.
    """
    if not isinstance(encoding, str) or encoding not in get_args(EncodingName):
        raise RecordError(f"encoding: expected protobuf, ros2 or json, got {encoding!r}")
    return _record(
        _model(model)[0],
        path,
        steps=steps,
        seed=seed,
        encoding=Encoding(encoding),
        t0_ns=t0_ns,
        force=force,
    )


def _model(model: ModelLike) -> tuple[Model, str]:
    """The model and where it came from (the audit's ``model_source``)."""
    if isinstance(model, Model):
        return model, IN_MEMORY_MODEL
    if isinstance(model, str | os.PathLike):
        loaded, path = file.open_model(model)
        return loaded, str(path)
    raise ModelError(
        f"expected a Model, a model file or a bundled name, got {type(model).__name__}",
        parameter="model",
    )


def _request(
    sensors: str | Sequence[int] | None,
    actuators: str | Sequence[int] | None,
    estimate: str,
    lag: int,
) -> AccessRequest:
    return AccessRequest(
        tap_spec(sensors, "sensors"),
        tap_spec(actuators, "actuators"),
        estimate,
        lag,
    )


def _theory_options(
    epsilon: float, min_residual: float, unit_circle_tol: float, horizon: int, backend: Backend
) -> TheoryOptions:
    """The options of the verdict (:class:`TheoryOptions` checks them, as for the CLI)."""
    return TheoryOptions(
        epsilon=epsilon,
        min_residual=min_residual,
        unit_circle_tol=unit_circle_tol,
        horizon=horizon,
        backend=backend,
    )


def _estimators(
    names: Sequence[EstimatorName] | str | None,
) -> tuple[EstimatorName, ...] | None:
    return parse_estimators(names)


def _topic(value: str | None, parameter: str) -> TopicField | None:
    """``TOPIC[:FIELD]`` parsed as the command line parses it (``None`` stays ``None``)."""
    if value is None:
        return None
    if not isinstance(value, str):
        raise LogError(f"expected TOPIC[:FIELD], got {value!r}", parameter=parameter)
    return parse_topic_field(value)


def _topics(measurement: str | Sequence[str] | None) -> tuple[TopicField, ...] | None:
    if measurement is None:
        return None
    if not isinstance(measurement, str | list | tuple):
        raise LogError(
            f"expected TOPIC[:FIELD] or a list of them, got {type(measurement).__name__}"
        )
    items = [measurement] if isinstance(measurement, str) else list(measurement)
    return tuple(parse_topic_field(t) for t in items) or None
