"""ROS bags (:mod:`confaudit.logs.rosbag`) behind the :class:`~.base.LogSource` seam: a
ROS 1 ``.bag`` file, and a ROS 2 bag (its directory or one ``.db3``).

The readers (and ``sqlite3``, ``lz4``) are imported when a bag is opened or probed: an
audit of an MCAP file never loads them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from confaudit._files import open_regular
from confaudit.errors import LogError
from confaudit.logs.sources.base import LogFormat, Opener
from confaudit.logs.sources.scanned import ScanSource

if TYPE_CHECKING:
    from confaudit.logs.bagtypes import BagKind

#: The first bytes of a ROS 1 bag and of an SQLite database (a ROS 2 ``.db3``): those of
#: :mod:`confaudit.logs.rosbag1_walk` and :mod:`confaudit.logs.rosbag2_db3`, which
#: ``tests/test_startup.py`` holds them to.
ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"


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


def _opener(kind: BagKind) -> Opener:
    def open_bag(path: Path) -> ScanSource:
        from confaudit.logs.rosbag import read_bag

        _check_regular_parts(path)
        return ScanSource(read_bag(kind, path), kind)

    return open_bag


def _is_ros2_db3(path: Path, head: bytes) -> bool:
    """An SQLite database is a ROS 2 bag when it has rosbag2's tables."""
    import sqlite3

    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    except (sqlite3.Error, ValueError, OSError):
        return False
    con.text_factory = bytes  # names in a damaged file need not be UTF-8
    try:
        rows = con.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall()
    except (sqlite3.Error, ValueError, MemoryError, OverflowError):  # a damaged schema
        return False
    finally:
        con.close()
    return {b"topics", b"messages"} <= {r[0] for r in rows}


def _bag_dir(path: Path) -> Path | None:
    from confaudit.logs.rosbag import is_bag_dir

    return path if is_bag_dir(path) else None


ROS1 = LogFormat(
    name="rosbag1",
    description="ROS 1 bags (.bag)",
    magic=(ROS1_MAGIC,),
    suffixes=(".bag",),
    open=_opener("rosbag1"),
)

ROS2 = LogFormat(
    name="rosbag2",
    description="ROS 2 bags (a bag directory or a .db3)",
    magic=(SQLITE_MAGIC,),
    sniff=_is_ros2_db3,
    suffixes=(".db3",),
    directory=_bag_dir,
    open=_opener("rosbag2"),
)
