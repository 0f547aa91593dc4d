"""MCAP files (docs/log-layout.md): the salvage scan (:mod:`confaudit.logs.salvage`) behind
the :class:`~.base.LogSource` seam.

The streaming reader (:mod:`confaudit.logs.stream`) reads an MCAP file directly, block by
block in bounded memory; this source is the in-memory read (``keep_traces``, another clock,
a file the stream cannot read in order).
"""

from __future__ import annotations

import mmap
import os
from pathlib import Path

from confaudit._files import open_regular
from confaudit.errors import LogError
from confaudit.logs import records as rec
from confaudit.logs.salvage import damaged_magic, scan_file
from confaudit.logs.sources.base import LogFormat, NotThisFormat
from confaudit.logs.sources.scanned import ScanSource

NO_MAGIC = "not an MCAP file (the MCAP magic bytes are missing)"


def check_head(data: bytes | mmap.mmap) -> None:
    """Refuse bytes that are no MCAP file, damaged or not (a magic with a byte or two
    flipped, or a file cut inside the magic, is the scan's to report).

    Raises
    ------
    NotThisFormat
        Empty, or neither the MCAP magic nor a damaged one.
    """
    n = len(rec.MAGIC)
    head = bytes(data[:n])
    if not head:
        raise NotThisFormat("")
    if head == rec.MAGIC or (rec.MAGIC.startswith(head) and len(data) <= n):
        return
    if not damaged_magic(data):
        raise NotThisFormat(NO_MAGIC)


def open_bytes(data: bytes) -> ScanSource:
    """The source of an MCAP file's bytes."""
    check_head(data)
    return ScanSource(scan_file(bytes(data)), "mcap")


def open_mcap(path: Path) -> ScanSource:
    """The source of the MCAP file at ``path``, read into memory."""
    with open_regular(path, "log", LogError) as fh:
        try:
            data = fh.read()
        except OSError as exc:
            raise LogError(f"cannot read log {os.fspath(path)}: {exc.strerror or exc}") from None
    return open_bytes(data)


def single_mcap(path: Path) -> Path | None:
    """A ROS 2 bag directory in the MCAP storage with one file: that file."""
    from confaudit.logs.rosbag import is_bag_dir  # the bag readers: only for a directory

    mcaps = sorted(f for f in path.glob("*.mcap") if f.is_file())
    if is_bag_dir(path) and not any(path.glob("*.db3")) and len(mcaps) == 1:
        return mcaps[0]
    return None


FORMAT = LogFormat(
    name="mcap",
    description="MCAP (.mcap)",
    magic=(rec.MAGIC,),
    suffixes=(".mcap",),
    directory=single_mcap,
    open=open_mcap,
    streams=True,
)
