"""``confaudit demo [--out DIR] [--quick]``: reproduce the paper's Section 5."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from confaudit.cli._progress import progress_bar
from confaudit.cli._threads import single_threaded_blas

if TYPE_CHECKING:
    from confaudit.workflows.demo.config import DemoResult
    from confaudit.workflows.demo.run import Progress


def register(sub: Any) -> None:
    p = sub.add_parser(
        "demo",
        help="reproduce the paper's Section 5 (three-tank K_S, K_U, K_I, defence) end to end",
        description="Record, audit and plot the paper's three-tank experiments: K_S leaks, "
        "K_U does not, K_I leaks slowly (10^6 steps), and noise injection stops the leak. "
        "Writes logs, audits, reports, Rerun recordings, Figures 2-4 and a table of the "
        "paper's numbers beside ours.",
    )
    p.add_argument(
        "--out", default="demo-out", metavar="DIR", help="output directory (default %(default)s)"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="short logs (K_I 20,000 samples instead of 10^6): seconds, not a minute",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    single_threaded_blas()
    from confaudit.workflows.demo import DemoConfig, run_demo
    from confaudit.workflows.demo.beyond import facts_text
    from confaudit.workflows.demo.table import markdown_table

    config = DemoConfig.quick() if args.quick else DemoConfig()
    with _progress() as on_progress:
        result = run_demo(args.out, config, progress=on_progress)
    print("Umsonst & Sandberg, Section 5: the paper beside confaudit")
    print(markdown_table(result.rows))
    print()
    if result.beyond is not None:
        print("Beyond the paper: taps and estimates (docs/attackers.md)")
        print(facts_text(result.beyond))
        print(f"  figure: {result.beyond.figure}")
        print()
    print(_where(result))
    return 0


def _where(r: DemoResult) -> str:
    from confaudit.workflows.demo.index import headline

    verdict = headline(r)
    lines = [
        f"{verdict}; done in {r.elapsed_s:.0f} s. Results in {r.out_dir}/:",
        f"  {r.index_html} (and {r.index.name}): the table, Figures 2-4, the section beyond "
        "the paper and links to the rest;",
        f"    open it in a browser: xdg-open {r.index_html}",
        f"  figures: {', '.join(str(p) for p in r.figures)}",
        *(
            [f"  {r.robustness.report_html}: how much model knowledge the leaks need"]
            if r.robustness is not None
            else []
        ),
        f"  {r.summary}: the verdict of every log",
    ]
    html = [p for p in r.reports if p.suffix == ".html"]
    if html:
        lines.append(f"  per-log reports: {', '.join(str(p) for p in html)}")
    if r.recordings:
        ki = next((p for p in r.recordings if p.stem == "ki"), r.recordings[0])
        sizes = ", ".join(f"{p.name} ({_size(p)})" for p in r.recordings)
        lines.append(f"  Rerun recordings in {ki.parent}: {sizes}")
        lines.append(f"    open one in the Rerun viewer: rerun {ki}")
    return "\n".join(lines)


def _size(path: Path) -> str:
    try:
        n = float(path.stat().st_size)
    except OSError:
        return "missing"
    for unit in ("B", "kB", "MB"):
        if n < 1000:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"


@contextlib.contextmanager
def _progress() -> Iterator[Progress | None]:
    """The demo's stages, one bar each, kept on screen when done; nothing off a terminal."""
    with progress_bar(
        "{task.description:<60}", "bar", "percent", "elapsed", transient=False
    ) as bar:
        if bar is None:
            yield None
            return
        tasks: dict[str, tuple[Any, int]] = {}

        def update(what: str, done: int, total: int) -> None:
            total = max(total, 1)
            if what not in tasks:
                for task_id, task_total in tasks.values():  # earlier stages are over
                    bar.update(task_id, completed=task_total)
                tasks[what] = (bar.add_task(what, total=total), total)
            bar.update(tasks[what][0], completed=done, total=total)

        yield update
