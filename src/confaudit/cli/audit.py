"""``confaudit audit LOG.mcap``: replay a log's measurements through the attacker's estimators."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from confaudit.cli._access import access_request, add_access_options
from confaudit.cli._channels import add_channel_options, selection
from confaudit.cli._progress import progress_bar
from confaudit.cli._segments import EXIT_CANNOT_ANSWER, add_segment_options, segment_options
from confaudit.cli.check import add_attacker_model_option, add_theory_options, theory_options

if TYPE_CHECKING:
    from confaudit.workflows.audit_file import Selection

EXIT_LEAK = 3
#: The model does not fit the log (with ``--fail-on-mismatch``).
EXIT_MISMATCH = 4


class _EstimatorsOption(argparse.Action):
    """``--estimators NAMES``: its help lists the registered estimators when it is shown
    (the registry loads numba: not at start-up)."""

    @property
    def help(self) -> str:
        from confaudit.maths.estimators import registry

        return f"comma-separated subset of {','.join(registry.names())}"

    @help.setter
    def help(self, value: str | None) -> None:
        pass  # the help is the registry's

    def __call__(
        self, parser: Any, namespace: argparse.Namespace, values: Any, option: Any = None
    ) -> None:
        setattr(namespace, self.dest, values)


def register(sub: Any) -> None:
    p = sub.add_parser("audit", help="audit a log: does a listener on the sensor channel learn xc?")
    p.add_argument(
        "log",
        help="MCAP log (ours, or a foreign ROS 2 / protobuf / JSON one), or a ROS bag (a ROS 2 "
        "bag directory or .db3, a ROS 1 .bag)",
    )
    p.add_argument("--model", help="model file (default: the log's model.toml attachment)")
    add_attacker_model_option(p)
    add_channel_options(p, window=True)
    add_segment_options(p)
    p.add_argument(
        "--reference",
        metavar="TOPIC[:FIELD]",
        help="the logged setpoint r of a model with a [reference]: the attacker knows it "
        "(the log is read in memory, twice)",
    )
    p.add_argument("--estimators", action=_EstimatorsOption)
    p.add_argument(
        "--cross-check",
        nargs="?",
        type=int,
        const=10_000,
        metavar="N",
        help="also replay the first N samples (default 10000) through filterpy's KalmanFilter, "
        "an independent implementation, and fail (exit 2) if the kalman estimate differs by "
        "more than 1e-8 relative",
    )
    p.add_argument("--json", metavar="OUT.json", help="write the audit JSON here")
    p.add_argument(
        "--report",
        metavar="OUT.md|OUT.html",
        help="write the report: Markdown with PNG plots beside it, or one self-contained HTML page",
    )
    p.add_argument("--rrd", metavar="OUT.rrd", help="write a Rerun recording of the traces")
    add_access_options(p)
    p.add_argument(
        "--mcap-out",
        metavar="AUDIT.mcap",
        help="write the traces, the replayed channels and the verdict as an MCAP file "
        "(JSON messages with JSON Schemas, on the log's clock) for Foxglove",
    )
    p.add_argument(
        "--foxglove-layout",
        metavar="OUT.json",
        help="write a Foxglove layout with the plots of the .rrd's blueprint, on the "
        "topics of --mcap-out",
    )
    p.add_argument(
        "--rrd-detail",
        choices=("lean", "full"),
        default="lean",
        help="lean (default): every trace at full resolution where that is cheap, else as "
        "the min/max envelope of at most 32768 buckets (a 10^6-sample audit in tens of MB); "
        "full: every sample of every trace (about 400 bytes a sample)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite the output files (--json, --report and its PNG files, --rrd, "
        "--mcap-out, --foxglove-layout) if they exist; never the log or the model read",
    )
    p.add_argument(
        "--fail-on-leak",
        action="store_true",
        help="exit 3 when the verdict is leaks or leaks-slowly (see --against)",
    )
    p.add_argument(
        "--fail-on-mismatch",
        action="store_true",
        help="exit 4 when the model does not fit the log (the consistency test fails); "
        "checked before --fail-on-leak",
    )
    add_theory_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from confaudit.audit.core import AuditOptions
    from confaudit.audit.segmented import CannotAnswer
    from confaudit.maths.estimators.replay import parse_estimators
    from confaudit.outputs.text import audit_summary
    from confaudit.workflows.audit_file import load_audit_model
    from confaudit.workflows.audit_outputs import AuditOutputs, write_audit_outputs
    from confaudit.workflows.segments import audit_segments

    options = AuditOptions(
        theory=theory_options(args),
        estimators=parse_estimators(args.estimators),
        cross_check=args.cross_check,
        access=access_request(args),
    )
    outputs = AuditOutputs(
        json=_path(args.json),
        report=_path(args.report),
        rrd=_path(args.rrd),
        rrd_detail=args.rrd_detail,
        mcap=_path(args.mcap_out),
        foxglove_layout=_path(args.foxglove_layout),
    )
    model = load_audit_model(args.model)
    attacker = load_audit_model(args.attacker_model)
    inputs = [args.log] + [m[1] for m in (model, attacker) if m is not None]
    outputs.check(force=args.force, inputs=inputs)
    stream = outputs.rrd_stream()
    try:
        with progress_bar("auditing", "bar", "percent", "remaining") as bar:
            task = None if bar is None else bar.add_task("audit", total=None)

            def advance(done: int, total: int) -> None:
                if bar is not None and task is not None:
                    bar.update(task, completed=done, total=total)

            result = audit_segments(
                args.log,
                model=model,
                selection=_with_reference(selection(args), args.reference),
                segment_options=segment_options(args),
                options=options,
                attacker=attacker,
                tap=stream,
                progress=advance if bar is not None else None,
                # the audit MCAP holds every sample of every trace
                keep_traces=outputs.mcap is not None,
                # the JSON alone needs no traces: only a report or a lean .rrd draws them
                traces=outputs.report is not None or (outputs.rrd is not None and stream is None),
            )
        if isinstance(result, CannotAnswer):
            if stream is not None:
                stream.abandon()
            return _cannot_answer(result, outputs, args.force)
        written = write_audit_outputs(result, outputs, stream)
    except BaseException:
        if stream is not None:
            stream.abandon()
        raise
    print(audit_summary(result))
    if written.report:
        n = len(written.report) - 1
        extra = f" (and {n} PNG files beside it)" if n else ""
        print(f"report: {written.report[0]}{extra}")
    if written.rrd is not None:
        print(f"recording: {written.rrd} (open it with: confaudit view {written.rrd})")
    if written.mcap is not None:
        print(f"audit MCAP: {written.mcap} (open it in Foxglove, alone or beside the log)")
    if written.foxglove_layout is not None:
        print(f"Foxglove layout: {written.foxglove_layout}")
    if args.fail_on_mismatch and result.consistency.passed is False:
        return EXIT_MISMATCH
    return EXIT_LEAK if args.fail_on_leak and result.leaks_against(args.against) else 0


def _cannot_answer(result: Any, outputs: Any, force: bool) -> int:
    from confaudit.outputs.segments_text import cannot_answer_summary
    from confaudit.workflows.audit_outputs import write_cannot_answer

    print(cannot_answer_summary(result))
    skipped = write_cannot_answer(result, outputs, force=force)
    if skipped:
        print(f"not written (no audit to show): {', '.join(str(p) for p in skipped)}")
    return EXIT_CANNOT_ANSWER


def _with_reference(sel: Selection, reference: str | None) -> Selection:
    from dataclasses import replace

    from confaudit.logs.read import parse_topic_field

    return sel if reference is None else replace(sel, reference=parse_topic_field(reference))


def _path(arg: str | None) -> Path | None:
    return None if arg is None else Path(arg)
