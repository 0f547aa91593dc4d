"""``confaudit defend MODEL --gamma G -o DEFENDED.toml``: the defence of Section 4.1."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from confaudit import _atomic
from confaudit._files import check_distinct, check_not_inputs
from confaudit.cli._access import ESTIMATES
from confaudit.cli.check import add_theory_options, theory_options
from confaudit.errors import DefenceError, OutputError
from confaudit.maths.access import DEFAULT_LAG, AccessRequest
from confaudit.maths.defence.design import (
    DefenceOptions,
    DefenceResult,
    ExistingNoise,
    design,
    sweep,
)
from confaudit.maths.defence.sdp import CVXPY_NAME, Objective
from confaudit.maths.defence.tapped import Noise
from confaudit.model.file import (
    dumps_model,
    loads_model,
    open_model,
    same_model,
    save_model,
)
from confaudit.outputs.against_text import against_text
from confaudit.outputs.defence_text import sweep_rows, sweep_table, text_report

_EPILOG = """\
A model that already has a nonzero Sigma_nu is refused unless you say what to do with it:
--replace discards it and designs a new Sigma_nu for the undefended loop; --add keeps it
(as part of Q and of Sigma0), designs an additional Sigma_nu whose own degradation is
within --gamma, and writes the sum.
"""


def register(sub: Any) -> None:
    p = sub.add_parser(
        "defend",
        help="design the noise-injection defence Sigma_nu by the SDP of Proposition 5",
        description="Design Sigma_nu (Section 4.1, Proposition 5) under the budget\n"
        "tr dSigma0 <= gamma_p, verify it by the Riccati recursion and the Lyapunov\n"
        "equation, and write the defended model.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("model", help="model file (TOML), or a bundled name such as three-tank-KS.toml")
    p.add_argument("--gamma", type=float, metavar="G", help="budget gamma_p > 0 on tr dSigma0")
    p.add_argument("-o", "--output", metavar="DEFENDED.toml", help="defended model to write")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--objective",
        choices=[o.value for o in Objective],
        help="maximise the attacker's error over the whole state (the paper's, the "
        "default for a predictor) or over the controller state only (the default with "
        "--against filter or smoother)",
    )
    p.add_argument(
        "--floor",
        type=float,
        default=0.0,
        metavar="GAMMA_C",
        help="require Sigma_nu >= GAMMA_C I (Remark 4; default 0)",
    )
    p.add_argument(
        "--solver",
        choices=["auto", *CVXPY_NAME],
        default="auto",
        help="SDP solver; auto = Clarabel, SCS if Clarabel fails or is missing (default)",
    )
    existing = p.add_mutually_exclusive_group()
    existing.add_argument(
        "--replace", action="store_true", help="discard the model's Sigma_nu and design anew"
    )
    existing.add_argument(
        "--add", action="store_true", help="keep the model's Sigma_nu and design one on top"
    )
    p.add_argument(
        "--sweep",
        metavar="G1,G2,...",
        help="print the trade-off table (attacker's residual vs gamma_p) for these budgets",
    )
    p.add_argument("--plot", metavar="OUT.png", help="with --sweep: draw the trade-off curve")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument(
        "--against",
        choices=list(ESTIMATES),
        help="design against this attacker (tapping --sensors and --actuators, smoother "
        "lag --lag) instead of the paper's predictor; exit 7 with the certificate when no "
        "controller-state noise can help",
    )
    p.add_argument("--sensors", metavar="LIST", help="with --against: tapped rows of y (all)")
    p.add_argument("--actuators", metavar="LIST", help="with --against: tapped rows of u (none)")
    p.add_argument("--lag", type=int, default=DEFAULT_LAG, help="with --against smoother (50)")
    p.add_argument(
        "--noise",
        choices=[n.value for n in Noise],
        default=Noise.CONTROLLER.value,
        help="with --against: design Sigma_nu (controller, default) or the actuator-command "
        "noise Sigma_eta (actuator; its cost is the E|x|^2 increase, nothing is written)",
    )
    # the library's ``existing`` choice is these two flags here
    p.set_defaults(flag_names={"existing": "--replace or --add"})
    add_theory_options(p)
    p.set_defaults(func=run)


def _gammas(text: str) -> list[float]:
    out = []
    for item in text.split(","):
        try:
            g = float(item)
        except ValueError:
            raise DefenceError(f"--sweep: {item.strip()!r} is not a number") from None
        if not math.isfinite(g) or g <= 0:
            raise DefenceError(f"--sweep: every gamma_p must be a finite number > 0, got {item!r}")
        out.append(g)
    return out


def _header(result: DefenceResult, source: Path) -> str:
    o, s = result.options, result.sdp
    return "\n".join(
        [
            "Defended by `confaudit defend` (noise injection, Proposition 5, Umsonst & Sandberg).",
            f"gamma_p = {o.gamma_p!r} (tr dSigma0 = {result.degradation!r}), objective = "
            f"{o.objective}, floor gamma_c = {o.floor!r}",
            f"solver = {CVXPY_NAME[s.solver]} ({s.status}, {s.tolerance} tolerances), "
            f"existing Sigma_nu: {o.existing}",
            f"verdict {result.verdict_before.verdict} -> {result.verdict_after.verdict}; "
            f"source: {source}",
        ]
    )


def run(args: argparse.Namespace) -> int:
    if args.against is not None:
        return _run_against(args)
    if args.sensors is not None or args.actuators is not None or args.noise != "controller":
        raise DefenceError("--sensors, --actuators and --noise need --against")
    gammas = _gammas(args.sweep) if args.sweep is not None else None
    if args.sweep is None and (args.gamma is None or args.output is None):
        raise DefenceError("give --gamma G and -o DEFENDED.toml (or --sweep G1,G2,...)")
    if (args.gamma is None) != (args.output is None):
        missing = "-o DEFENDED.toml" if args.output is None else "--gamma G"
        raise DefenceError(f"{missing} is missing (--gamma and -o go together)")
    if args.plot is not None and args.sweep is None:
        raise DefenceError("--plot: needs --sweep G1,G2,...")
    existing = (
        ExistingNoise.REPLACE
        if args.replace
        else ExistingNoise.ADD
        if args.add
        else ExistingNoise.REFUSE
    )
    options = DefenceOptions(
        gamma_p=args.gamma if args.gamma is not None else (gammas or [1.0])[0],
        objective=Objective(args.objective or Objective.WHOLE.value),
        floor=args.floor,
        solver=args.solver,
        existing=existing,
        theory=theory_options(args),
    )
    model, path = open_model(args.model)
    outputs = [(k, v) for k, v in (("output", args.output), ("plot", args.plot)) if v is not None]
    check_not_inputs(outputs, [path])
    check_distinct(outputs)
    if args.output is not None:
        _atomic.check_writable(Path(args.output), force=args.force)
    if args.plot is not None:
        _atomic.check_writable(Path(args.plot), force=args.force)

    doc: dict[str, Any] = {"model": model.name, "model_file": str(path)}
    text: list[str] = []
    if args.output is not None:
        result = design(model, options)
        header = _header(result, path)
        if not same_model(loads_model(dumps_model(result.model, header)), result.model):
            raise OutputError(f"{args.output}: the defended model does not survive a round trip")
        save_model(result.model, args.output, header, force=args.force)
        doc.update(result.to_json())
        doc["output"] = str(args.output)
        text += [
            text_report(result, f"{model.name or path.name} ({path})"),
            f"written: {args.output}",
        ]
    if gammas is not None:
        results = sweep(model, gammas, options)
        doc["sweep"] = sweep_rows(results)
        text += ["trade-off (attacker's residual on xc vs budget):", sweep_table(results)]
        if args.plot is not None:
            from confaudit.outputs.defence_plot import plot_sweep

            plot_sweep(results, args.plot, force=args.force)
            doc["plot"] = str(args.plot)
            text.append(f"plot: {args.plot}")
    print(json.dumps(doc, indent=2) if args.json else "\n".join(text))
    return 0


#: Exit status when no controller-state noise can help (the certificate is printed).
EXIT_NO_NOISE_HELPS = 7


def _run_against(args: argparse.Namespace) -> int:
    from confaudit.workflows.defend_against import run_against

    gammas = _gammas(args.sweep) if args.sweep is not None else None
    if args.gamma is None and gammas is None:
        raise DefenceError("give --gamma G (and -o DEFENDED.toml to write it) or --sweep")
    noise = Noise(args.noise)
    if args.output is not None and (noise is not Noise.CONTROLLER or args.gamma is None):
        raise DefenceError("-o: writes the Sigma_nu designed at --gamma (--noise controller)")
    if args.plot is not None and gammas is None:
        raise DefenceError("--plot: needs --sweep G1,G2,...")
    if args.floor != 0.0:
        raise DefenceError("--floor: not available with --against")
    existing = (
        ExistingNoise.REPLACE
        if args.replace
        else ExistingNoise.ADD
        if args.add
        else ExistingNoise.REFUSE
    )
    model, path = open_model(args.model)
    access = AccessRequest(args.sensors, args.actuators, args.against, args.lag).resolve(model)
    outputs = [(k, v) for k, v in (("output", args.output), ("plot", args.plot)) if v is not None]
    check_not_inputs(outputs, [path])
    check_distinct(outputs)
    for _, v in outputs:
        _atomic.check_writable(Path(v), force=args.force)
    options = DefenceOptions(
        gamma_p=args.gamma if args.gamma is not None else (gammas or [1.0])[0],
        solver=args.solver,
        existing=existing,
        theory=theory_options(args),
    )
    objective = None if args.objective is None else Objective(args.objective)
    result = run_against(
        model, access, options, noise, objective, gammas, design=args.gamma is not None
    )
    doc: dict[str, Any] = {"model": model.name, "model_file": str(path), **result.to_json()}
    text = [against_text(result, f"{model.name or path.name} ({path})")]
    if result.impossible:
        doc["exit_status"] = EXIT_NO_NOISE_HELPS
        print(json.dumps(doc, indent=2) if args.json else "\n".join(text))
        return EXIT_NO_NOISE_HELPS
    if args.output is not None and result.result is not None:
        header = (
            f"Defended by `confaudit defend --against` ({access.label()}), gamma_p = "
            f"{options.gamma_p!r}, tr dSigma0 = {result.result.cost!r}; source: {path}"
        )
        if not same_model(
            loads_model(dumps_model(result.result.model, header)), result.result.model
        ):
            raise OutputError(f"{args.output}: the defended model does not survive a round trip")
        save_model(result.result.model, args.output, header, force=args.force)
        doc["output"] = str(args.output)
        text.append(f"written: {args.output}")
    if args.plot is not None:
        from confaudit.outputs.defence_plot import plot_against

        plot_against(result.sweep, args.plot, force=args.force)
        doc["plot"] = str(args.plot)
        text.append(f"plot: {args.plot}")
    print(json.dumps(doc, indent=2) if args.json else "\n".join(text))
    return 0
