"""``confaudit check MODEL [--json]``: the verdict from the model alone."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from confaudit.maths.theory import TheoryOptions

# Heavy modules (numba, scipy) are imported inside run(): building the parser for
# `confaudit --help` or another command must stay fast.


def add_theory_options(p: argparse.ArgumentParser) -> None:
    """Options of the verdict shared by ``check`` and ``audit`` (defaults: ``TheoryOptions``)."""
    p.add_argument(
        "--epsilon",
        type=float,
        default=1e-3,
        help="leak time: first k with tr Sc(k) <= epsilon * prior (default %(default)g)",
    )
    p.add_argument(
        "--min-residual",
        type=float,
        default=0.01,
        help="'partial' below this residual ratio (default %(default)g)",
    )
    p.add_argument(
        "--unit-circle-tol",
        type=float,
        default=1e-9,
        help="|rho(Ac) - 1| within this counts as on the unit circle (default %(default)g)",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=10**6,
        help="steps of the Riccati recursion (default %(default)d)",
    )


def theory_options(args: argparse.Namespace) -> TheoryOptions:
    from confaudit.maths.theory import TheoryOptions

    return TheoryOptions(
        epsilon=args.epsilon,
        min_residual=args.min_residual,
        unit_circle_tol=args.unit_circle_tol,
        horizon=args.horizon,
    )


def register(sub: Any) -> None:
    p = sub.add_parser("check", help="the verdict from a model file alone (no log)")
    p.add_argument("model", help="model file (TOML), or a bundled name such as three-tank-KS.toml")
    p.add_argument("--json", action="store_true", help="print the verdict keys as JSON")
    add_theory_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from confaudit.maths.theory import analyse
    from confaudit.model.file import open_model
    from confaudit.outputs.text import text_summary

    model, path = open_model(args.model)
    result = analyse(model, theory_options(args))
    if args.json:
        doc = {"model": model.name, "model_file": str(path), **result.to_json()}
        print(json.dumps(doc, indent=2))
    else:
        print(
            text_summary(
                result, title=f"{model.name or path.name} ({path})", sample_time=model.sample_time
            )
        )
    return 0
