"""The log-source seam: what a format gives the reader, how a format is registered, and
what a file that no format reads is said to be.

A :class:`LogSource` is one opened log. The grid assembly (:class:`.assemble.Assembler`)
asks it for the topics, the times (ns) and values of each selected ``TOPIC[:FIELD]``
(:class:`~confaudit.logs.decode.Series`), the damage met while opening it
(:class:`SourceDamage`), its attachments and metadata; it never sees the bytes. A
:class:`LogFormat` is one row of the table of formats (:mod:`confaudit.logs.sources`): its
name, a description, how it is recognised (magic bytes, suffixes, a directory's shape) and
the factory that opens it. No mathematics here.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from confaudit.errors import LogError

if TYPE_CHECKING:  # annotations only: the seam itself imports no reader
    from confaudit.logs.arrayfiles import ArrayFile
    from confaudit.logs.decode import Series
    from confaudit.logs.logdata import ChannelInfo, Clock
    from confaudit.logs.salvage import LostSpan

#: Bytes of a file's head that detection and :func:`looks_like` read.
HEAD_BYTES = 4096


@dataclass(frozen=True)
class SourceDamage:
    """What a source met while opening its file, independent of the channels chosen
    (the per-channel counts are the assembly's).

    ``lost_spans`` are time ranges known to be lost, each with the ids of the channels it
    held (empty: every channel; :meth:`LogSource.topic_ids` maps a topic to its ids).
    """

    damaged: bool = False
    summary_intact: bool = True
    chunks_total: int | None = None
    chunks_lost: int = 0
    crc_failures: int = 0
    truncated: bool = False
    lost_spans: Sequence[LostSpan] = ()
    notes: Sequence[str] = ()


class LogSource(Protocol):
    """One opened log, as the grid assembly reads it.

    A format implements these; the assembly turns them into a
    :class:`~confaudit.logs.logdata.LogData` (sample time, ``t0``, grid, window, damage
    report), the same for every format.
    """

    #: The :attr:`LogFormat.name` of the format that opened it.
    format: str
    #: The container recorded in the damage report's profile ("" when none applies).
    profile: str

    def topics(self) -> Sequence[str]:
        """Every topic of the log, sorted."""
        ...

    def series(self, topic: str, field: str | None, *, clock: Clock, allow_fast: bool) -> Series:
        """The times (ns, on ``clock``) and values of ``topic`` at ``field`` (``None``:
        the default field of its type), in file order; messages that cannot be decoded
        are counted in :attr:`Series.undecodable`, never raised.

        Raises
        ------
        LogError
            A field that is missing, ambiguous or not numeric; a clock the log lacks.
        """
        ...

    def topic_ids(self, topic: str) -> set[int]:
        """The channel ids of ``topic`` (what :attr:`SourceDamage.lost_spans` name)."""
        ...

    def damage(self) -> SourceDamage:
        """The damage met while opening the file."""
        ...

    def attachment(self, name: str) -> tuple[bytes | None, str | None]:
        """The attachment called ``name`` (``None`` when absent) and, when one was found
        but is unusable, why."""
        ...

    def metadata(self) -> Sequence[tuple[str, Mapping[str, str]]]:
        """The log's named metadata records, in file order (a name may repeat)."""
        ...

    def channels(self) -> tuple[ChannelInfo, ...]:
        """Every channel, by id, with its type and message count."""
        ...


#: Opens the log at a path (a file or a directory) as a :class:`LogSource`.
Opener = Callable[[Path], LogSource]


@dataclass(frozen=True)
class LogFormat:
    """One row of the table of formats.

    Attributes
    ----------
    name
        Short name (``mcap``, ``rosbag1``).
    description
        What the one-line refusal of an unrecognised file lists, e.g. ``MCAP (.mcap)``.
    magic
        Byte strings one of which a file of this format starts with.
    suffixes
        Lower-case file suffixes claimed when the magic does not decide (the format's
        reader then says what is wrong with a damaged file).
    sniff
        Extra test on ``(path, head)`` after a magic matched (``None``: the magic decides).
    directory
        For a directory that is a log of this format, what its reader reads (the
        directory, or a file in it); ``None`` for any other directory.
    open
        The factory of its :class:`LogSource`; ``None`` for a format that holds arrays,
        not a log (read by ``confaudit import``).
    streams
        Whether the streaming reader (:mod:`confaudit.logs.stream`) reads the file in
        bounded memory; else the audit reads the source into memory.
    arrays
        For an array format: the reader of its named arrays (an
        :class:`~confaudit.logs.arrayfiles.ArrayFile`).
    describe
        One line on the recorder of a log of this format from the log's metadata records
        (by name), or ``None`` when they are not this format's; what the text summary and
        the report print as ``recorder``.
    """

    name: str
    description: str
    magic: tuple[bytes, ...] = ()
    suffixes: tuple[str, ...] = ()
    sniff: Callable[[Path, bytes], bool] | None = None
    directory: Callable[[Path], Path | None] | None = None
    open: Opener | None = None
    arrays: Callable[[Path], ArrayFile] | None = None
    streams: bool = False
    describe: Callable[[Mapping[str, Mapping[str, str]]], str | None] | None = None

    def claims_magic(self, path: Path, head: bytes) -> bool:
        return any(head.startswith(m) for m in self.magic) and (
            self.sniff is None or self.sniff(path, head)
        )


class NotThisFormat(LogError):
    """Raised by a format's opener for a file that is not of its format at all (not a
    damaged one): the table turns it into an :class:`UnrecognisedLogError`. The message
    is what the format found (``not an MCAP file (...)``; empty for an empty file)."""


class UnrecognisedLogError(LogError):
    """A file that no registered format reads: the message names the file, says what it
    looks like and lists the formats read."""


def read_head(path: str | os.PathLike[str], n: int = HEAD_BYTES) -> bytes:
    """The first ``n`` bytes of a regular file (a FIFO is refused, never read)."""
    from confaudit._files import open_regular

    with open_regular(path, "log", LogError) as fh:
        try:
            return fh.read(n)
        except OSError as exc:
            raise LogError(f"cannot read log {os.fspath(path)}: {exc.strerror or exc}") from None


LFS_POINTER = b"version https://git-lfs.github.com/spec/v1"
ULOG_MAGIC = b"ULog\x01\x12\x35"
GZIP_MAGIC = b"\x1f\x8b"
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
_MAT73 = b"MATLAB 7.3 MAT-file"
_TEXT_CONTROLS = frozenset("\t\n\r\f\v")


def looks_like(head: bytes) -> str:
    """What a file starting with ``head`` looks like, as a noun phrase."""
    if not head:
        return "an empty file"
    if head.startswith(LFS_POINTER):
        return "a git LFS pointer, not the file it stands for (fetch it: git lfs pull)"
    if head.startswith(b"PK\x05\x06"):
        return "an empty zip archive"
    if head.startswith(b"PK\x03\x04"):
        return "a zip archive (a .npz is one: name it so to import it)"
    if head.startswith(GZIP_MAGIC):
        return "gzip-compressed data (decompress it first)"
    if head.startswith(_MAT73) or head.startswith(HDF5_MAGIC) or head[512:520] == HDF5_MAGIC:
        return "an HDF5 file (a MATLAB v7.3 .mat is one: save with -v7 to import it)"
    if head.startswith(SQLITE_MAGIC):
        return "an SQLite database that is not a ROS 2 bag (no topics and messages tables)"
    text = _text(head)
    if text is not None:
        first = text.strip().splitlines()[0] if text.strip() else ""
        shown = f" beginning {first[:40]!r}" if first else " of blank lines"
        return f"a text file{shown}"
    return f"unknown binary data (first bytes {head[:8].hex(' ')})"


def _text(head: bytes) -> str | None:
    """``head`` as text when it is printable UTF-8 (a character cut at the end aside)."""
    for cut in range(4):
        try:
            text = head[: len(head) - cut].decode("utf-8")
            break
        except UnicodeDecodeError:
            continue
    else:
        return None
    if all(c.isprintable() or c in _TEXT_CONTROLS for c in text):
        return text
    return None


def unrecognised(
    path: str | os.PathLike[str], head: bytes, formats: Sequence[LogFormat], lead: str = ""
) -> UnrecognisedLogError:
    """The one-line refusal of a file no format reads (``lead``: what the format its
    suffix claims found wrong, e.g. ``not an MCAP file (...)``)."""
    what = looks_like(head)
    said = f"{lead or 'not an MCAP file, nor a log of another format read'}: "
    if not head:
        said = "empty file: " if not lead else said
        what = "nothing to read"
    else:
        what = f"it looks like {what}"
    read = "; ".join(f.description for f in formats)
    text = f"{os.fspath(path)}: {said}{what}; confaudit reads {read}"
    # the name and the text shown come from the file: one printable line
    return UnrecognisedLogError("".join(c if c.isprintable() else repr(c)[1:-1] for c in text))
