"""The table of log formats, and the choice of the one that reads a file.

Each format is one module of this package with one :class:`~.base.LogFormat` (its name,
description, magic bytes, suffixes, directory shape and factory) and one entry in
:data:`FORMATS`. :func:`detect` picks the format of a path: a directory by its shape, a
file by its magic bytes first, then by its suffix (whose reader then reports a damaged
file of that format); anything else is refused with one line that names the file, says
what it looks like (:func:`~.base.looks_like`) and lists the formats read
(:class:`~.base.UnrecognisedLogError`). :func:`open_source` opens the
:class:`~.base.LogSource` the grid assembly reads. docs/develop.md walks the addition of
a format.
"""

from __future__ import annotations

import mmap
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from confaudit._files import is_regular
from confaudit.errors import ImportDataError, LogError
from confaudit.logs.arrayfiles import ArrayFile
from confaudit.logs.sources import arrays, mcap, rosbags, ulog
from confaudit.logs.sources.base import (
    HEAD_BYTES,
    LogFormat,
    LogSource,
    NotThisFormat,
    SourceDamage,
    UnrecognisedLogError,
    looks_like,
    read_head,
    unrecognised,
)

__all__ = [
    "FORMATS",
    "LOG_SUFFIXES",
    "Detected",
    "LogFormat",
    "LogSource",
    "SourceDamage",
    "UnrecognisedLogError",
    "detect",
    "is_log_dir",
    "looks_like",
    "open_arrays",
    "open_bytes",
    "open_source",
    "recorder",
    "require_mcap",
]

#: Every format read, in the order detection tries them.
FORMATS: tuple[LogFormat, ...] = (
    mcap.FORMAT,
    rosbags.ROS1,
    rosbags.ROS2,
    ulog.FORMAT,
    arrays.FORMAT,
)


#: The suffixes of the files that are logs (a directory search collects these).
LOG_SUFFIXES: tuple[str, ...] = tuple(
    suffix for f in FORMATS if f.open is not None for suffix in f.suffixes
)


def recorder(metadata: Mapping[str, Mapping[str, str]]) -> str | None:
    """One line on the program that recorded a log, from its metadata records (by name),
    as the first format whose :attr:`~.base.LogFormat.describe` knows them says it;
    ``None`` when none does."""
    for f in FORMATS:
        said = f.describe(metadata) if f.describe is not None else None
        if said is not None:
            return said
    return None


def is_log_dir(path: Path) -> bool:
    """Whether the directory ``path`` is one log (a ROS 2 bag directory) of a format."""
    return any(f.directory is not None and f.directory(path) is not None for f in FORMATS)


@dataclass(frozen=True)
class Detected:
    """The format that reads a path, and the file or directory it reads (a ROS 2 bag
    directory in the MCAP storage is read as its one MCAP file)."""

    format: LogFormat
    path: Path


def detect(path: str | os.PathLike[str]) -> Detected:
    """The format of the log at ``path`` (see the module docstring).

    Raises
    ------
    LogError
        A path that cannot be read, a directory that is no log.
    UnrecognisedLogError
        A file of no format read.
    """
    try:
        p = Path(path)
        is_dir = p.is_dir()
    except (OSError, ValueError) as exc:  # a name the OS refuses (too long, a NUL byte)
        raise LogError(f"cannot read log {os.fspath(path)!r}: {exc}") from None
    if is_dir:
        for f in FORMATS:
            target = f.directory(p) if f.directory is not None else None
            if target is not None:
                return Detected(f, target)
        meta = p / "metadata.yaml"
        if os.path.lexists(meta) and not is_regular(meta):
            # a bag whose metadata is a device, a FIFO or a dangling link: say so
            kind = "a dangling symbolic link" if not meta.exists() else "not a regular file"
            raise LogError(f"cannot read log {p}: its metadata.yaml is {kind} (refused)")
        raise LogError(
            f"cannot read log {p}: a directory, and not a ROS 2 bag (no metadata.yaml, no "
            ".db3 file named after it)"
        )
    head = read_head(p)
    for f in FORMATS:
        if f.claims_magic(p, head):
            return Detected(f, p)
    suffix = p.suffix.lower()
    for f in FORMATS:
        if suffix in f.suffixes:
            return Detected(f, p)
    raise unrecognised(p, head, FORMATS)


def open_source(path: str | os.PathLike[str]) -> LogSource:
    """The :class:`LogSource` of the log at ``path``.

    Raises
    ------
    LogError
        As :func:`detect`; an array file (which ``confaudit import`` turns into a log); a
        log its format's reader cannot read.
    """
    found = detect(path)
    if found.format.open is None:
        raise LogError(
            f"{os.fspath(path)}: an array file ({found.path.suffix}), not a log: turn it "
            "into one with confaudit import"
        )
    try:
        return found.format.open(found.path)
    except NotThisFormat as exc:
        raise unrecognised(found.path, read_head(found.path), FORMATS, exc.detail) from None


def open_bytes(data: bytes, name: str = "<data>") -> LogSource:
    """The :class:`LogSource` of the bytes of an MCAP file (``name`` in messages)."""
    try:
        return mcap.open_bytes(data)
    except NotThisFormat as exc:
        raise unrecognised(name, bytes(data[:HEAD_BYTES]), FORMATS, exc.detail) from None


def require_mcap(path: str | os.PathLike[str], data: bytes | mmap.mmap) -> None:
    """Refuse the bytes of a file the streaming reader was given when they are no MCAP
    file (:func:`.mcap.check_head`), with the one-line message of :func:`detect`."""
    try:
        mcap.check_head(data)
    except NotThisFormat as exc:
        raise unrecognised(path, bytes(data[:HEAD_BYTES]), FORMATS, exc.detail) from None


def open_arrays(path: str | os.PathLike[str]) -> ArrayFile:
    """The named arrays of the array file at ``path``
    (:class:`~confaudit.logs.arrayfiles.ArrayFile`).

    Raises
    ------
    ImportDataError
        Not an array file: a log (audit it directly), or a file of no format read.
    """
    p = Path(path)
    try:
        found = detect(p)
    except UnrecognisedLogError:
        shown = repr(p.suffix) if p.suffix else "no extension"
        what = looks_like(read_head(p))
        raise ImportDataError(
            f"{p.name}: unknown file type ({shown}); confaudit reads "
            f"{', '.join(arrays.FORMAT.suffixes)}; it looks like {what}"
        ) from None
    except LogError as exc:
        raise ImportDataError(exc.detail) from None
    if found.format.arrays is None:
        raise ImportDataError(
            f"{os.fspath(path)}: a log ({found.format.description}), not an array file: "
            "audit it directly"
        )
    return found.format.arrays(found.path)
