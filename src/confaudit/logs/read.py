"""Read an MCAP log (ours or foreign, intact or damaged) onto the sample grid.

One call, :func:`read_log`, gives the auditor everything: the measurement ``y`` on the
grid ``k = round((t - t0)/Ts)`` (``t0`` the first log time of the first measurement topic,
several measurement topics concatenated column-wise in the order given), the controller
state and actuator channels on the same grid when present, the ``model.toml`` attachment,
the metadata records, and a :class:`DamageReport`. A grid point is usable only if every
measurement topic has a finite value there; elsewhere the whole row of ``y`` is NaN, so
the filters treat it as a prediction-only step. Damage is reported,
never raised; only an unusable log raises :class:`~confaudit.errors.LogError`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Unpack

from confaudit._files import open_regular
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
from confaudit.logs.rosbag import bag_target, read_bag
from confaudit.logs.salvage import Scan, scan_file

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

    ``path`` is an MCAP file, a ROS 2 bag (a bag directory or a ``.db3``) or a ROS 1
    ``.bag`` (:mod:`confaudit.logs.rosbag`).

    Raises
    ------
    LogError
        Unreadable, empty or non-MCAP file, unknown topic, no usable measurement, a
        field that is missing/ambiguous/not numeric, or a width that disagrees.
    """
    try:
        target = bag_target(path)
    except (OSError, ValueError) as exc:  # a name the OS refuses (too long, a NUL byte)
        raise LogError(f"cannot read log {os.fspath(path)!r}: {exc}") from None
    if target is not None:
        _check_regular_parts(target[1])
    if target is not None and target[0] != "mcap":
        try:
            scan = read_bag(target[0], target[1])
            return _assembler(scan, options).run(options)
        except LogError as exc:
            raise LogError(one_line(exc.detail), parameter=exc.parameter, fix=exc.fix) from None
    if target is not None:
        path = target[1]
    with open_regular(path, "log", LogError) as fh:
        try:
            data = fh.read()
        except OSError as exc:
            raise LogError(f"cannot read log {os.fspath(path)}: {exc.strerror or exc}") from None
    return read_log_bytes(data, **options)


def _check_regular_parts(path: Path) -> None:
    """A bag file, or the files of a bag directory that a reader opens, must be regular
    files: a FIFO among them would block the read forever."""
    if path.is_dir():
        parts = [p for p in sorted(path.iterdir()) if p.suffix in (".db3", ".mcap", ".yaml")]
    else:
        parts = [path]
    for part in parts:
        with open_regular(part, "log", LogError):
            pass


def read_log_bytes(data: bytes, **options: Unpack[ReadOptions]) -> LogData:
    """:func:`read_log` on the bytes of a file."""
    try:
        scan = scan_file(bytes(data))
        return _assembler(scan, options).run(options)
    except LogError as exc:
        # Names in the message come from the file: keep it one printable line.
        raise LogError(one_line(exc.detail), parameter=exc.parameter, fix=exc.fix) from None


def _assembler(scan: Scan, options: ReadOptions) -> Assembler:
    return Assembler(scan, options.get("allow_fast", True), options.get("clock", "log"))
