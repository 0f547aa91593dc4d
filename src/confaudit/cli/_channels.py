"""The channel options of the commands that read a log (``audit``, ``batch``, ``identify``).

``--measurement``, ``--controller-state``, ``--actuator`` (each ``TOPIC[:FIELD]``), the
time window, the sample-time override, the clock (``--time``), the grid topic
(``--grid``) and the alignment rule (``--align``), turned into one
:class:`~confaudit.workflows.audit_file.Selection`.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from confaudit.workflows.audit_file import Selection

#: The choices of ``--time`` (:data:`confaudit.logs.logdata.Clock`).
CLOCKS = ("log", "publish", "header")
#: The choices of ``--align`` (:data:`confaudit.logs.grid.ALIGN_RULES`).
ALIGN_RULES = ("hold", "nearest")


def add_channel_options(p: argparse.ArgumentParser, *, window: bool) -> None:
    """The options naming the log's channels (and, with ``window``, ``--start``/``--end``)."""
    p.add_argument(
        "--measurement",
        action="append",
        metavar="TOPIC[:FIELD]",
        help="sensor channel (repeatable; concatenated in order; default /plant/y)",
    )
    p.add_argument(
        "--controller-state",
        metavar="TOPIC[:FIELD]",
        help="logged controller state (default /controller/xc when present)",
    )
    p.add_argument(
        "--actuator",
        metavar="TOPIC[:FIELD]",
        help="logged actuator signal (default /plant/u when present)",
    )
    if window:
        p.add_argument("--start", type=float, help="from this time (s after the log's start)")
        p.add_argument("--end", type=float, help="up to this time (s after the log's start)")
    p.add_argument("--sample-time", type=float, help="override the sample period (s)")
    p.add_argument(
        "--time",
        choices=CLOCKS,
        default="log",
        dest="clock",
        help="which time of each message places it on the sample grid: its log time "
        "(default), its publish time (MCAP), or the header.stamp inside it",
    )
    p.add_argument(
        "--grid",
        metavar="TOPIC[:FIELD]",
        help="topic whose message times make the sample grid (default: the first --measurement)",
    )
    p.add_argument(
        "--align",
        choices=ALIGN_RULES,
        default="hold",
        help="how the other channels are brought onto the grid: hold (default: the latest "
        "message, as a zero-order-hold actuator does) or nearest (the message nearest in "
        "time); neither bridges a dropout",
    )


def selection(args: argparse.Namespace) -> Selection:
    """The :class:`Selection` the options of :func:`add_channel_options` describe."""
    from confaudit.logs.read import parse_topic_field
    from confaudit.workflows.audit_file import Selection

    return Selection(
        measurement=tuple(parse_topic_field(t) for t in args.measurement or ()) or None,
        controller_state=None
        if args.controller_state is None
        else parse_topic_field(args.controller_state),
        actuator=None if args.actuator is None else parse_topic_field(args.actuator),
        start=getattr(args, "start", None),
        end=getattr(args, "end", None),
        sample_time=args.sample_time,
        clock=args.clock,
        grid=None if args.grid is None else parse_topic_field(args.grid),
        align=args.align,
    )
