"""``confaudit check MODEL [--json]``: the verdict from the model alone."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from confaudit.maths.theory import TheoryOptions
    from confaudit.workflows.access import CheckResult
    from confaudit.workflows.attacker_check import AttackerCheck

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


EXIT_LEAK = 3


def register(sub: Any) -> None:
    from confaudit.cli._access import add_access_options

    p = sub.add_parser("check", help="the verdict from a model file alone (no log)")
    p.add_argument("model", help="model file (TOML), or a bundled name such as three-tank-KS.toml")
    p.add_argument("--json", action="store_true", help="print the verdict keys as JSON")
    add_access_options(p)
    p.add_argument(
        "--fail-on-leak",
        action="store_true",
        help="exit 3 when the verdict is leaks or leaks-slowly (see --against)",
    )
    add_attacker_model_option(p)
    add_theory_options(p)
    p.set_defaults(func=run)


def add_attacker_model_option(p: argparse.ArgumentParser) -> None:
    """``--attacker-model``, shared by ``check`` and ``audit``."""
    p.add_argument(
        "--attacker-model",
        metavar="OTHER.toml",
        help="the attacker's own model: its estimators are built from it, the data come "
        "from the true model; the verdict is for the attacker as it really is",
    )


def run(args: argparse.Namespace) -> int:
    from confaudit.cli._access import access_request
    from confaudit.outputs.text import text_summary
    from confaudit.workflows.access import CheckResult, check_model

    done: CheckResult | AttackerCheck
    if args.attacker_model:
        from confaudit.workflows.attacker_check import check_attacker_model

        done = check_attacker_model(
            args.model, args.attacker_model, access_request(args), theory_options(args)
        )
    else:
        done = check_model(args.model, access_request(args), theory_options(args))
    model, path = done.model, done.model_file
    if args.json:
        print(json.dumps(done.to_json(), indent=2))
    else:
        assert path is not None
        text = text_summary(
            done.result,
            title=f"{model.name or path.name} ({path})",
            sample_time=model.sample_time,
            stronger=done.stronger,
        )
        if isinstance(done, CheckResult) and done.setpoint is not None:
            from confaudit.outputs.text import setpoint_lines

            text = "\n".join([text, *setpoint_lines(done.setpoint)])
        print(text)
    return EXIT_LEAK if args.fail_on_leak and done.leaks(args.against) else 0
