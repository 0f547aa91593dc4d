"""The time a message says it was taken: its ``header.stamp`` (or a ``timestamp`` field).

ROS messages with a ``std_msgs/Header`` carry ``header.stamp`` (``sec``/``nanosec`` in
ROS 2, ``secs``/``nsecs`` in ROS 1 JSON dumps); Foxglove's schemas carry a top-level
``timestamp`` (``google.protobuf.Timestamp``: ``seconds``/``nanos``, or JSON
``sec``/``nsec``). The first of ``header.stamp`` and ``timestamp`` that a decoded message
has is its stamp.

:func:`check_stamps` tells whether a topic's stamps can place it on the sample grid at
all: a header whose stamp is never set reads as zero, a stamp copied from one message to
the next holds one value, and a stamp clock that is reset goes backwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from confaudit.logs.fastpath import I64Array
from confaudit.logs.fields import Kind

#: Where a stamp may be, in the order tried.
STAMP_PATHS = (("header", "stamp"), ("timestamp",))
_SECONDS = ("sec", "secs", "seconds")
_NANOS = ("nanosec", "nsec", "nsecs", "nanos")


def _get(obj: Any, name: str, kind: Kind) -> Any:
    if kind == "json":
        return obj.get(name) if isinstance(obj, dict) else None
    if kind == "protobuf":
        # an unset sub-message reads as its default: only a present field counts
        try:
            if not obj.HasField(name):
                return None
        except (ValueError, AttributeError):
            pass
    return getattr(obj, name, None)


def _integer(v: Any) -> int | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int):
        return v
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return None


def stamp_ns(message: Any, kind: Kind) -> int | None:
    """The stamp of one decoded message in ns, or ``None`` when it has none."""
    for path in STAMP_PATHS:
        node = message
        for part in path:
            node = _get(node, part, kind) if node is not None else None
        if node is None:
            continue
        sec = next((s for n in _SECONDS if (s := _integer(_get(node, n, kind))) is not None), None)
        nsec = next((s for n in _NANOS if (s := _integer(_get(node, n, kind))) is not None), None)
        if sec is not None and nsec is not None:
            return sec * 1_000_000_000 + nsec
    return None


@dataclass(frozen=True)
class StampCheck:
    """What one topic's ``header.stamp`` values say about the clock that wrote them.

    Counted in file order (the order the recorder received the messages): ``zero``
    stamps (a header never filled in), ``repeated`` ones (equal to the previous non-zero
    stamp) and ``backwards`` ones (earlier than the latest non-zero stamp before them).
    A stamp clock that is sound gives none of the three; a few zero stamps are messages
    without a time (left out as missing), but stamps that are all zero, all one value, or
    that go backwards cannot place the topic on a grid.
    """

    topic: str
    messages: int
    zero: int
    repeated: int
    backwards: int
    distinct: int

    def problem(self) -> str | None:
        """Why the stamps cannot place the topic (``None``: they can)."""
        n = self.messages
        if n == 0:
            return None
        if self.zero == n:
            return f"its {n} header stamps are all zero (never set)"
        if self.distinct == 1 and n - self.zero > 1:
            return f"its {n - self.zero} non-zero header stamps all hold one value"
        if self.backwards:
            return f"{self.backwards} of its {n} header stamps go backwards in time"
        return None

    def to_json(self) -> dict[str, Any]:
        return {
            "messages": self.messages,
            "zero": self.zero,
            "repeated": self.repeated,
            "backwards": self.backwards,
        }


def check_stamps(topic: str, stamps: I64Array) -> StampCheck:
    """The :class:`StampCheck` of ``stamps`` (ns, one per message in file order)."""
    s = np.asarray(stamps, np.int64)
    nonzero = s[s != 0]
    if nonzero.size > 1:
        latest = np.maximum.accumulate(nonzero)[:-1]
        after = nonzero[1:]
        repeated = int(np.count_nonzero(after == nonzero[:-1]))
        backwards = int(np.count_nonzero(after < latest))
    else:
        repeated = backwards = 0
    return StampCheck(
        topic=topic,
        messages=int(s.size),
        zero=int(s.size - nonzero.size),
        repeated=repeated,
        backwards=backwards,
        distinct=int(np.unique(nonzero).size),
    )
