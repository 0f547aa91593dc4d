"""The options that say where the loop is the model (``audit``, ``identify``)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from confaudit.workflows.segments import SegmentOptions

#: Exit status of a log that cannot answer (too little of it follows the model).
EXIT_CANNOT_ANSWER = 6


def add_segment_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--active",
        action="append",
        metavar="TOPIC:FIELD",
        help="a field saying where the controller runs (nonzero: active; each message holds "
        "until the next; repeatable: all must say active); inactive samples are left out",
    )
    p.add_argument(
        "--inactive",
        action="append",
        metavar="TOPIC:FIELD",
        help="a field saying where the controller does not run as modelled (nonzero: "
        "inactive, e.g. landed; repeatable)",
    )
    p.add_argument(
        "--min-active",
        type=float,
        default=0.5,
        metavar="FRACTION",
        help="the least fraction of the log (and at least 100 samples) the longest segment "
        "where the loop follows the model must hold, else the log cannot answer (default 0.5)",
    )
    p.add_argument(
        "--whole-log",
        action="store_true",
        help="use every sample: look for no inactive, saturated or constant segment",
    )


def segment_options(args: argparse.Namespace) -> SegmentOptions:
    from confaudit.logs.read import parse_topic_field
    from confaudit.workflows.segments import SegmentOptions

    return SegmentOptions(
        active=tuple(parse_topic_field(t) for t in args.active or ()),
        inactive=tuple(parse_topic_field(t) for t in args.inactive or ()),
        min_active=args.min_active,
        whole_log=args.whole_log,
    )
