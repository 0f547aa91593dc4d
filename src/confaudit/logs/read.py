"""Read a log (any format of :mod:`confaudit.logs.sources`, intact or damaged) onto the
sample grid.

One call, :func:`read_log`, gives the auditor everything: the measurement ``y`` on the
grid ``k = round((t - t0)/Ts)`` (``t0`` the first log time of the first measurement topic,
several measurement topics concatenated column-wise in the order given), the controller
state and actuator channels on the same grid when present, the ``model.toml`` attachment,
the metadata records, and a :class:`DamageReport`. A grid point is usable only if every
measurement topic has a finite value there; elsewhere the whole row of ``y`` is NaN, so
the filters treat it as a prediction-only step. Damage is reported, never raised; only an
unusable log raises :class:`~confaudit.errors.LogError`.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Unpack

from confaudit.errors import LogError
from confaudit.logs.assemble import Assembler, ReadOptions, one_line
from confaudit.logs.logdata import (
    ChannelInfo,
    DamageReport,
    LogData,
    SourceInfo,
    TimeJitter,
    TopicField,
    parse_topic_field,
)
from confaudit.logs.sources import LogSource, open_bytes, open_source

__all__ = [
    "ChannelInfo",
    "DamageReport",
    "LogData",
    "ReadOptions",
    "SourceInfo",
    "TimeJitter",
    "TopicField",
    "parse_topic_field",
    "read_log",
    "read_log_bytes",
]


def read_log(path: str | os.PathLike[str], **options: Unpack[ReadOptions]) -> LogData:
    """Read the log at ``path`` onto its sample grid (``options``: :class:`ReadOptions`).

    ``path`` is a log of a format of :data:`confaudit.logs.sources.FORMATS`: an MCAP file,
    a ROS 2 bag (a bag directory or a ``.db3``) or a ROS 1 ``.bag``.

    Raises
    ------
    LogError
        Unreadable or empty file, a file of no format read
        (:class:`~confaudit.logs.sources.UnrecognisedLogError`), unknown topic, no usable
        measurement, a field that is missing/ambiguous/not numeric, or a width that
        disagrees.
    """
    return _read(lambda: open_source(path), options)


def read_log_bytes(data: bytes, **options: Unpack[ReadOptions]) -> LogData:
    """:func:`read_log` on the bytes of an MCAP file."""
    return _read(lambda: open_bytes(data), options)


def _read(opener: Callable[[], LogSource], options: ReadOptions) -> LogData:
    try:
        source = opener()
        return Assembler(source, options.get("allow_fast", True), options.get("clock", "log")).run(
            options
        )
    except LogError as exc:
        # Names in the message come from the file: keep it one printable line.
        raise type(exc)(one_line(exc.detail), parameter=exc.parameter, fix=exc.fix) from None
