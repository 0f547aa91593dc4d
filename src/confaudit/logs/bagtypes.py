"""What a ROS bag holds, before it meets the grid: connections, messages, damage.

The bag readers (:mod:`.rosbag1_walk` for ROS 1 ``.bag`` files, :mod:`.rosbag2_db3` for
ROS 2 ``.db3`` databases, and the ``rosbags`` library's readers for intact bags) fill a
:class:`BagRead`; :mod:`.rosbag` turns it into the same in-memory
:class:`~confaudit.logs.salvage.Scan` that an MCAP file gives, so that decoding, grid
placement, windows, gaps and the damage report are the MCAP reader's, not a second copy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

BagKind = Literal["rosbag1", "rosbag2"]
#: How a connection's message definition is written: ROS 1 ``.msg`` text (with ``MSG:``
#: sections), ROS 2 ``.msg`` text, ROS 2 IDL, or none stored in the bag.
DefinitionFormat = Literal["ros1msg", "ros2msg", "ros2idl", ""]


@dataclass(frozen=True)
class BagConnection:
    """One topic connection of a bag (a topic may have several, e.g. ROS 1 publishers)."""

    id: int
    topic: str
    msgtype: str
    definition: str
    definition_format: DefinitionFormat
    #: ``ros1`` (ROS 1 serialisation) or ``cdr`` (ROS 2).
    serialization: str


@dataclass
class BagRead:
    """Everything read from one bag, and the damage met on the way.

    ``times`` are the bag's own time of each message (ROS 1: the record time; ROS 2: the
    ``timestamp`` column, when it was received), ns since the epoch. ``lost_spans`` are
    ``(start, end, connection ids)`` of data known to be lost (from an intact index or
    ``metadata.yaml``); ``chunks_*`` count ROS 1 chunks or, for a ``.db3``, database pages.
    """

    kind: BagKind
    connections: dict[int, BagConnection] = field(default_factory=dict)
    conn: list[int] = field(default_factory=list)
    times: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)
    damaged: bool = False
    truncated: bool = False
    summary_intact: bool = True
    chunks_total: int | None = None
    chunks_lost: int = 0
    lost_spans: list[tuple[int, int, frozenset[int]]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    #: Messages dropped because their time is no unsigned 64-bit count of nanoseconds
    #: (SQLite stores any type in a column: a negative, REAL or text ``timestamp``).
    bad_times: int = 0

    def add(self, conn: int, time: int, payload: bytes) -> None:
        self.conn.append(conn)
        self.times.append(time)
        self.payloads.append(payload)

    def note_bad_times(self) -> None:
        """Report the messages dropped for their time (damage), once, when there are any."""
        if self.bad_times:
            self.damaged = True
            self.notes.append(
                f"{self.bad_times} messages whose time is no unsigned 64-bit count of "
                "nanoseconds were dropped"
            )


def is_log_time(value: object) -> bool:
    """Whether a bag's message time ``value`` is a log time: an integer in ``0 .. 2**64 - 1``
    (not a float, however integral, not a negative number)."""
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 1 << 64
