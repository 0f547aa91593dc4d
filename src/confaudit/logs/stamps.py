"""The time a message says it was taken: its ``header.stamp`` (or a ``timestamp`` field).

ROS messages with a ``std_msgs/Header`` carry ``header.stamp`` (``sec``/``nanosec`` in
ROS 2, ``secs``/``nsecs`` in ROS 1 JSON dumps); Foxglove's schemas carry a top-level
``timestamp`` (``google.protobuf.Timestamp``: ``seconds``/``nanos``, or JSON
``sec``/``nsec``). The first of ``header.stamp`` and ``timestamp`` that a decoded message
has is its stamp.
"""

from __future__ import annotations

from typing import Any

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
