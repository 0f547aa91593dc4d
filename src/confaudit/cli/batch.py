"""``confaudit batch LOGS... --out DIR``: audit many logs, locally or on a Dask cluster."""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

from confaudit.cli._access import access_request, add_access_options
from confaudit.cli._channels import add_channel_options, selection
from confaudit.cli._progress import progress_bar
from confaudit.cli.check import add_theory_options, theory_options
from confaudit.outputs._format import count

if TYPE_CHECKING:
    from confaudit.workflows.batch.run import BatchResult, LogOutcome

_EPILOG = """\
Each log gives DIR/<name>.json (the audit JSON, or an "error" for a log that could not
be audited); then DIR/summary.{json,csv,md,html} list every log, worst first. A bad log
is a row with its error, never the end of the batch: the exit status is 0 unless the
command itself is wrong (2). Re-running with the same --out skips logs whose content,
model and options are unchanged (--force redoes them).

On a Dask cluster (--scheduler tcp://HOST:PORT) the workers read the logs and write the
reports and .rrd files by the absolute paths given here: put the logs and DIR on a
filesystem every worker mounts at the same path, and install confaudit on the workers.
"""


#: ``--strict`` and at least one log failed.
EXIT_FAILED_ROWS = 5


def _default_jobs() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def register(sub: Any) -> None:
    p = sub.add_parser(
        "batch",
        help="audit many logs (files, directories, globs) and summarise them, worst first",
        description="Audit every log given (directories: every *.mcap, *.bag, *.db3 and ROS 2 bag "
        "directory below them) on a "
        "local process pool or a Dask cluster, and write one JSON per log and a summary.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "logs",
        nargs="+",
        metavar="LOGS",
        help="MCAP files, ROS bags (.bag, .db3, bag directories), directories or globs",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="local worker processes (default: the CPUs available, here "
        f"{_default_jobs()}; 1, in-process, when the logs total less than 200 MB)",
    )
    p.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask distributed scheduler"
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the scheduler (default %(default)g)",
    )
    p.add_argument("--model", help="model file for every log (default: each log's model.toml)")
    p.add_argument("--report", choices=["md", "html"], help="also write a report per log")
    p.add_argument("--rrd", action="store_true", help="also write a Rerun .rrd per log")
    p.add_argument("--force", action="store_true", help="redo logs already audited in DIR")
    p.add_argument(
        "--strict",
        action="store_true",
        help=f"exit {EXIT_FAILED_ROWS} when any log failed (for CI; by default failed logs "
        "are rows of the summary and the exit status is 0)",
    )
    add_channel_options(p, window=True)
    add_access_options(p, against=False)
    add_theory_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from confaudit.audit.core import AuditOptions
    from confaudit.errors import ConfauditError
    from confaudit.workflows.audit_file import load_audit_model
    from confaudit.workflows.batch.run import (
        BatchOptions,
        dask_engine,
        default_jobs,
        discover,
        local_engine,
        run_batch,
    )

    if args.scheduler is not None and args.jobs is not None:
        raise ConfauditError("--jobs and --scheduler exclude each other (the cluster decides)")
    options = BatchOptions(
        audit=AuditOptions(theory=theory_options(args), access=access_request(args)),
        model=load_audit_model(args.model),
        report=args.report,
        rrd=args.rrd,
        force=args.force,
        selection=selection(args),
    )
    inputs = discover(args.logs)
    engine = (
        dask_engine(args.scheduler, timeout=args.connect_timeout)
        if args.scheduler is not None
        else local_engine(args.jobs if args.jobs is not None else default_jobs(inputs))
    )
    with engine, _progress() as (on_plan, on_outcome):
        result = run_batch(
            inputs, args.out, options, engine, on_plan=on_plan, on_outcome=on_outcome
        )
    print(_report(result, engine.description))
    return EXIT_FAILED_ROWS if args.strict and result.count("failed") else 0


def _report(result: BatchResult, where: str) -> str:
    from confaudit.workflows.batch.summary import text_table

    s = result.summary
    skipped = result.count("skipped")
    lines = [
        f"batch: {count(len(result.outcomes), 'log')} on {where}: {result.count('audited')} audited, "
        f"{skipped} skipped, {result.count('failed')} failed",
    ]
    if skipped:
        lines.append(
            f"  skipped: audited before into {result.out_dir} from the same log content, "
            "model and options (--force redoes them)"
        )
    lines.append(s.headline())
    for r in s.failed:
        lines.append(f"  FAILED {r.log}: {r.error}")
    table = text_table(s)
    if table:
        lines += ["worst first:", table]
    names = ", ".join(p.name for p in result.summary_files)
    lines.append(f"summary: {result.out_dir / 'summary.md'} ({names})")
    return "\n".join(lines)


Hooks = tuple[Callable[[int, int], None] | None, Callable[["LogOutcome"], None] | None]


@contextlib.contextmanager
def _progress() -> Iterator[Hooks]:
    """Logs audited and failed, as a bar on a terminal; no hooks otherwise."""
    with progress_bar(
        "auditing", "bar", "count", "{task.fields[failed]} failed", "elapsed", "remaining"
    ) as bar:
        if bar is None:
            yield None, None
            return
        task = bar.add_task("batch", total=None, failed=0)
        failed = 0

        def on_plan(todo: int, skipped: int) -> None:
            bar.update(task, total=todo)

        def on_outcome(outcome: LogOutcome) -> None:
            nonlocal failed
            if outcome.status == "skipped":
                return
            failed += outcome.status == "failed"
            bar.update(task, advance=1, failed=failed)

        yield on_plan, on_outcome
