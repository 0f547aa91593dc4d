"""``confaudit robustness MODEL...``: how much model knowledge the leak needs."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from confaudit.cli._threads import single_threaded_blas
from confaudit.cli.check import add_theory_options, theory_options


def register(sub: Any) -> None:
    p = sub.add_parser(
        "robustness",
        help="how precisely must an attacker know the model for the leak to survive?",
        description="For each relative model error eps, draw seeded random perturbations "
        "M (1 + eps Delta) of the attacker's matrices and compute the stationary true error on "
        "xc of each of its estimators (median and 90 %% quantile, as a fraction of the prior), "
        "and the tolerance eps*: the largest level at which the median stays below 1e-3 of the "
        "prior. With --identify, also the error of an attacker that identified the controller "
        "from N samples of y and u. See docs/mismatch.md.",
    )
    p.add_argument("models", nargs="+", metavar="MODEL", help="model file(s) or bundled names")
    p.add_argument(
        "--perturb",
        choices=("controller", "plant", "all"),
        default="all",
        help="which matrices the attacker knows imprecisely (default %(default)s)",
    )
    p.add_argument(
        "--levels",
        metavar="E1,E2,...",
        help="relative perturbation levels in (0, 1] (default 1e-4,3e-4,1e-3,...,0.1,0.3)",
    )
    p.add_argument(
        "--draws", type=int, default=50, metavar="N", help="draws per level (default %(default)d)"
    )
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default %(default)d)")
    p.add_argument(
        "--identify",
        metavar="N1,N2,...",
        help="also: the attacker taps y and u for N samples, identifies the controller, then "
        "listens on fresh data (the error against N)",
    )
    p.add_argument("--json", metavar="OUT.json", help="write the study as JSON")
    p.add_argument("--report", metavar="OUT.md|OUT.html", help="write the report with plots")
    p.add_argument(
        "--force", action="store_true", help="overwrite --json and --report if they exist"
    )
    add_theory_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    single_threaded_blas()
    from confaudit import _atomic
    from confaudit._files import check_distinct, check_not_inputs
    from confaudit.errors import ModelError
    from confaudit.limits import check_draws, check_identify_samples, check_levels
    from confaudit.maths.robustness import LEVELS
    from confaudit.model.file import open_model, resolve_model_path
    from confaudit.outputs.report.document import report_format
    from confaudit.outputs.robustness import robustness_summary, write_robustness_report
    from confaudit.workflows.import_ import parse_values
    from confaudit.workflows.robustness import run_robustness

    outputs = [(k, Path(v)) for k, v in (("json", args.json), ("report", args.report)) if v]
    check_not_inputs(outputs, [resolve_model_path(name) for name in args.models])
    check_distinct(outputs)
    if args.report:
        report_format(args.report)
    for _, path in outputs:
        _atomic.check_writable(path, force=args.force)
    check_draws(args.draws)
    levels = LEVELS if args.levels is None else parse_values(args.levels, "--levels")
    check_levels(len(levels))
    identify = None
    if args.identify is not None:
        values = parse_values(args.identify, "--identify")
        check_levels(len(values), "identify")
        if any(not math.isfinite(v) or v != int(v) or v < 1 for v in values):
            raise ModelError(
                f"sample counts must be whole numbers >= 1, got {args.identify}",
                parameter="identify",
            )
        identify = tuple(int(v) for v in values)
        check_identify_samples(identify)
    if args.seed < 0:
        raise ModelError(f"must be >= 0, got {args.seed}", parameter="seed")
    models = [(m, str(path)) for m, path in (open_model(name) for name in args.models)]
    study = run_robustness(
        models,
        perturb=args.perturb,
        levels=tuple(levels),
        draws=args.draws,
        seed=args.seed,
        identify=identify,
        options=theory_options(args),
    )
    doc = study.to_json()
    if args.json:
        _atomic.write_text(args.json, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    print(robustness_summary(doc))
    if args.report:
        written = write_robustness_report(doc, args.report)
        n = len(written) - 1
        print(f"report: {written[0]}" + (f" (and {n} PNG files beside it)" if n else ""))
    return 0
