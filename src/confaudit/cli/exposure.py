"""``confaudit exposure MODEL``: every tap set, the minimal leaking ones, what to protect."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from confaudit.cli.check import add_theory_options, theory_options

ESTIMATES = ("predictor", "filter", "smoother", "all")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "exposure", help="every set of tapped channels: which leak xc, which to protect"
    )
    p.add_argument("model", help="model file (TOML), or a bundled name such as three-tank-KU.toml")
    p.add_argument(
        "--estimate",
        action="append",
        choices=ESTIMATES,
        help="the attacker: predictor (the paper's, default), filter, smoother, or all; "
        "repeatable (the first one's keys lead the JSON)",
    )
    p.add_argument("--lag", type=int, default=50, help="the smoother's fixed lag (default 50)")
    p.add_argument("--json", metavar="OUT.json", help="write the exposure JSON here")
    p.add_argument(
        "--report",
        metavar="OUT.md|OUT.html",
        help="write the report with one heat map per attacker (Markdown with PNGs, or HTML)",
    )
    p.add_argument(
        "--search",
        choices=("auto", "enumeration", "lattice"),
        default="auto",
        help="judge every tap set (enumeration, up to 16 channels) or only those the "
        "monotone lattice search needs (up to 64); auto: enumeration up to 12 channels",
    )
    p.add_argument("--workers", type=int, help="threads sharing the tap sets (default: cores)")
    p.add_argument(
        "--force", action="store_true", help="overwrite --json and --report if they exist"
    )
    add_theory_options(p)
    p.set_defaults(func=run)


def estimates(values: list[str] | None) -> tuple[Any, ...]:
    from confaudit.maths.access import Estimate

    chosen = values or ["predictor"]
    if "all" in chosen:
        chosen = [v for v in chosen if v != "all"] + [e.value for e in Estimate]
    return tuple(Estimate(v) for v in dict.fromkeys(chosen))


def run(args: argparse.Namespace) -> int:
    from confaudit.outputs.exposure_text import exposure_summary
    from confaudit.workflows.exposure import check_outputs, run_exposure, write_exposure_outputs

    json_path = None if args.json is None else Path(args.json)
    report = None if args.report is None else Path(args.report)
    check_outputs(json_path, report, force=args.force, model=args.model)
    result = run_exposure(
        args.model,
        estimates(args.estimate),
        args.lag,
        theory_options(args),
        workers=args.workers,
        search=args.search,
    )
    written = write_exposure_outputs(result, json_path, report)
    print(
        exposure_summary(
            result.exposures,
            title=f"{result.title} ({result.model_file}): exposure in {result.elapsed_s:.2f} s",
        )
    )
    for path in written:
        print(f"wrote {path}")
    return 0
