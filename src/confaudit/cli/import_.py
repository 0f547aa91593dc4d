"""``confaudit import FILE [FILE...] -o LOG.mcap --y NAME[,NAME...] [--sample-time TS]
[--time-column NAME]``: array files to a log."""

from __future__ import annotations

import argparse
from typing import Any

#: The values of confaudit.logs.schemas.Encoding, spelt out so that parsing imports nothing.
ENCODINGS = ("protobuf", "ros2", "json")
#: The units of ``--time-column`` (confaudit.workflows.import_.TIME_UNITS).
TIME_UNITS = ("s", "ms", "us", "ns")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "import",
        help="turn a .mat/.npz/.csv file of samples into a log of confaudit's layout",
        description="Read the arrays (or csv columns) named for y, xc, u and x and write an "
        "MCAP log of confaudit's layout (topics /plant/y, /controller/xc, /plant/u, /plant/x "
        "as present), with metadata naming the source file and its SHA-256. Either "
        "orientation is accepted (samples x channels or channels x samples; the axis that "
        "matches the common sample count is time). Non-finite entries are kept as gaps.",
    )
    p.add_argument(
        "file",
        nargs="+",
        help="array file: .mat (MATLAB v4-v7), .npz, or .csv with a header row (several: "
        "joined on --time-column)",
    )
    p.add_argument("-o", "--output", required=True, metavar="LOG.mcap", help="log to write")
    for role, what in (
        ("y", "measurement"),
        ("xc", "controller state"),
        ("u", "actuator signal"),
        ("x", "plant state"),
    ):
        p.add_argument(
            f"--{role}",
            metavar="NAME[,NAME...]",
            help=f"{what}: array name(s) or csv column(s), concatenated in order",
        )
    p.add_argument(
        "--sample-time",
        type=float,
        metavar="TS",
        help="sample period in seconds (required without --time-column: array files do "
        "not store it; a --model gives its own)",
    )
    p.add_argument(
        "--time-column",
        metavar="NAME",
        help="array or csv column of each file holding its rows' times: rows are placed by "
        "them (gaps kept as missing samples), several files joined on them",
    )
    p.add_argument(
        "--time-unit",
        choices=TIME_UNITS,
        default="s",
        help="unit of --time-column (default %(default)s)",
    )
    p.add_argument(
        "--align",
        choices=("hold", "nearest"),
        default="hold",
        help="with --time-column: how the columns of the other files are brought onto the "
        "measurement's times (default %(default)s, as for audit)",
    )
    p.add_argument(
        "--start-time",
        default="0",
        metavar="ISO8601|NS",
        help="time of sample 0: ISO 8601 (UTC if no zone) or ns since 1970 (default 0)",
    )
    p.add_argument(
        "--y-offset",
        metavar="V[,V...]",
        help="operating point: the controller sees y - y_offset (one value for every channel, "
        "or one per channel); stored in the log's metadata for identify and audit",
    )
    p.add_argument(
        "--encoding",
        choices=ENCODINGS,
        default="protobuf",
        help="channel encoding (default %(default)s)",
    )
    p.add_argument("--model", help="model file to attach as model.toml (default: none)")
    p.add_argument("--force", action="store_true", help="overwrite LOG.mcap if it exists")
    p.set_defaults(func=run)


def _names(text: str | None) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip()) if text else ()


def run(args: argparse.Namespace) -> int:
    from confaudit._files import check_not_inputs
    from confaudit.logs.schemas import Encoding
    from confaudit.model.file import open_model
    from confaudit.workflows.import_ import import_file, parse_start_time, parse_values

    opened = open_model(args.model) if args.model else None
    model = opened[0] if opened else None
    check_not_inputs([("output", args.output)], [*args.file, *([opened[1]] if opened else [])])
    report = import_file(
        args.file,
        args.output,
        selection={
            "y": _names(args.y),
            "xc": _names(args.xc),
            "u": _names(args.u),
            "x": _names(args.x),
        },
        sample_time=args.sample_time,
        t0_ns=parse_start_time(args.start_time),
        y_offset=parse_values(args.y_offset, "--y-offset") if args.y_offset else None,
        encoding=Encoding(args.encoding),
        model=model,
        force=args.force,
        time_column=args.time_column,
        time_unit=args.time_unit,
        align=args.align,
    )
    for line in report.data.describe():
        print(line)
    w = report.written
    src = report.data.source
    offset = "none" if report.y_offset is None else str(report.y_offset.tolist())
    print(
        f"wrote {report.target}: {w.samples} samples at Ts = {report.sample_time:g} s, "
        f"{w.messages} messages ({w.encoding.value}); y_offset {offset}; "
        f"model {'attached' if model is not None else 'none'}"
    )
    for f in report.data.sources or (src,):
        print(f"source {f.name} sha256 {f.sha256}")
    return 0
