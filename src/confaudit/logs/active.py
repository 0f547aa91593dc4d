"""An activity flag (``--active TOPIC:FIELD``) held onto a log's sample grid.

A topic that says whether the controller runs (PX4's ``actuator_armed:armed``, a mode
switch) is published when it changes or at a low rate, not once a sample: each message
holds from its grid point ``round((t - t0)/Ts)`` until the next message's (a zero-order
hold). A value is active when it is finite and nonzero (any column); grid points before
the first message are inactive, as nothing says the controller runs there. Reading only;
the segments it marks are :mod:`confaudit.maths.segments`'.
"""

from __future__ import annotations

import os

import numpy as np
import numpy.typing as npt

from confaudit.errors import LogError
from confaudit.logs.assemble import one_line
from confaudit.logs.logdata import Clock, TopicField
from confaudit.logs.sources import open_source


def active_on_grid(
    path: str | os.PathLike[str],
    flag: TopicField,
    *,
    t0_ns: int,
    sample_time: float,
    samples: int,
    clock: Clock = "log",
) -> npt.NDArray[np.bool_]:
    """``(samples,)``: whether ``flag`` says active at each grid point ``t0 + k Ts``.

    Raises
    ------
    LogError
        The topic is not in the log, its field is missing or not numeric, or it has no
        decodable message.
    """
    source = open_source(path)
    topics = list(source.topics())
    if flag.topic not in topics:
        raise LogError(
            one_line(
                f"activity topic {flag.topic} is not in the log (topics: {', '.join(topics)})"
            ),
            parameter="active",
        )
    try:
        series = source.series(flag.topic, flag.field, clock=clock, allow_fast=True)
    except LogError as exc:
        raise LogError(one_line(exc.detail), parameter="active") from None
    values = np.asarray(series.values, dtype=np.float64)
    times = np.asarray(series.times, dtype=np.int64)
    decoded = np.isfinite(values).all(axis=1) if values.ndim == 2 else np.isfinite(values)
    if not decoded.any():
        raise LogError(f"activity topic {flag} has no decodable message", parameter="active")
    values, times = values[decoded], times[decoded]
    order = np.argsort(times, kind="stable")
    values, times = values[order], times[order]
    on = np.any(values != 0.0, axis=1) if values.ndim == 2 else values != 0.0
    ts_ns = sample_time * 1e9
    k = np.rint((times - t0_ns) / ts_ns).astype(np.int64)
    # the last message at or before each grid point decides it
    last = np.searchsorted(k, np.arange(samples, dtype=np.int64), side="right") - 1
    out: npt.NDArray[np.bool_] = (last >= 0) & on[np.maximum(last, 0)]
    return out
