"""Read an MCAP log (ours or foreign, intact or damaged) onto the sample grid.

One call, :func:`read_log`, gives the auditor everything: the measurement ``y`` on the
grid ``k = round((t - t0)/Ts)`` (``t0`` the first log time of the first measurement topic,
several measurement topics concatenated column-wise in the order given), the controller
state and actuator channels on the same grid when present, the ``model.toml`` attachment,
the metadata records, and a :class:`DamageReport`. A grid point is usable only if every
measurement topic has a finite value there; elsewhere the whole row of ``y`` is NaN, so
the filters treat it as a prediction-only step (Issue 4, item 2). Damage is reported,
never raised; only an unusable log raises :class:`~confaudit.errors.LogError`.
"""

from __future__ import annotations

import os
from typing import Unpack

from confaudit._files import open_regular
from confaudit.errors import LogError
from confaudit.logs.assemble import Assembler, ReadOptions, one_line
from confaudit.logs.logdata import (
    ChannelInfo,
    DamageReport,
    LogData,
    SourceInfo,
    TopicField,
    parse_topic_field,
)
from confaudit.logs.salvage import scan_file

__all__ = [
    "ChannelInfo",
    "DamageReport",
    "LogData",
    "ReadOptions",
    "SourceInfo",
    "TopicField",
    "parse_topic_field",
    "read_log",
    "read_log_bytes",
]


def read_log(path: str | os.PathLike[str], **options: Unpack[ReadOptions]) -> LogData:
    """Read the MCAP log at ``path`` onto its sample grid (``options``: :class:`ReadOptions`).

    Raises
    ------
    LogError
        Unreadable, empty or non-MCAP file, unknown topic, no usable measurement, a
        field that is missing/ambiguous/not numeric, or a width that disagrees.
    """
    with open_regular(path, "log", LogError) as fh:
        try:
            data = fh.read()
        except OSError as exc:
            raise LogError(f"cannot read log {os.fspath(path)}: {exc.strerror or exc}") from None
    return read_log_bytes(data, **options)


def read_log_bytes(data: bytes, **options: Unpack[ReadOptions]) -> LogData:
    """:func:`read_log` on the bytes of a file."""
    try:
        scan = scan_file(bytes(data))
        return Assembler(scan, options.get("allow_fast", True)).run(options)
    except LogError as exc:
        # Names in the message come from the file: keep it one printable line.
        raise LogError(one_line(exc.detail), parameter=exc.parameter, fix=exc.fix) from None
