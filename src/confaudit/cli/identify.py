"""``confaudit identify LOG -o MODEL.toml``: the controller identified from a log.

From ``y`` and ``xc`` by least squares, or, with ``--from-io``, realized from ``y`` and
``u`` alone (what an eavesdropper on both channels has)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

from confaudit.cli._channels import add_channel_options, selection
from confaudit.cli._segments import EXIT_CANNOT_ANSWER, add_segment_options, segment_options
from confaudit.cli._threads import single_threaded_blas

if TYPE_CHECKING:
    from confaudit.workflows.identify_io import IoIdentification
    from confaudit.workflows.identify_log import LogIdentification

#: Relative residual above which the fit is said not to be exact.
INEXACT = 1e-6


def register(sub: Any) -> None:
    p = sub.add_parser(
        "identify",
        help="identify the controller (Ac, Bc and, with u, Cc, Dc) from a log's y and xc",
        description="Fit xc(k+1) = Ac xc(k) + Bc (y(k) - y_offset) (and u = Cc xc + Dc (y - "
        "y_offset) when the log has u) by least squares, report the fit residual, the "
        "condition number of the regression and rho(Ac), and write a model file: "
        "controller-only, or merged with the plant of --plant. Refuses when the data do not "
        "determine the matrices.",
    )
    p.add_argument(
        "log", help="MCAP log with the measurement and the controller state (or, --from-io, u)"
    )
    p.add_argument("-o", "--output", required=True, metavar="MODEL.toml", help="model to write")
    offset = p.add_mutually_exclusive_group()
    offset.add_argument(
        "--y-offset",
        metavar="V[,V...]",
        help="operating point (default: the log's metadata y_offset, else its model.toml's, "
        "else zero)",
    )
    offset.add_argument(
        "--estimate-offset",
        action="store_true",
        help="estimate the operating point with the matrices (an intercept)",
    )
    p.add_argument(
        "--plant",
        metavar="PLANT_MODEL.toml",
        help="merge with the plant of this model file (needs u in the log)",
    )
    p.add_argument(
        "--from-io",
        action="store_true",
        help="realize the controller from y and u alone (no xc, never the log's model "
        "attachment): subspace identification, order from the singular values; the state "
        "basis is the realization's (state_basis = identified)",
    )
    p.add_argument(
        "--order",
        type=int,
        metavar="N",
        help="with --from-io: the controller order (default: at the largest singular-value gap)",
    )
    p.add_argument(
        "--validation",
        type=float,
        metavar="FRACTION",
        help="with --from-io: the fraction of the log, at its end, held out to validate the "
        "realization by a free-run simulation of u from y (default 0.3; 0: realize and "
        "validate on the whole log, in-sample)",
    )
    add_channel_options(p, window=True)
    add_segment_options(p)
    p.add_argument("--json", action="store_true", help="print the findings as JSON")
    p.add_argument("--force", action="store_true", help="overwrite MODEL.toml if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the realization's QR steps are on tens of columns: BLAS threads only wait
    single_threaded_blas()
    from pathlib import Path

    from confaudit import _atomic
    from confaudit._files import check_not_inputs
    from confaudit.errors import IdentificationError
    from confaudit.limits import MAX_DIMENSION
    from confaudit.outputs.segments_text import segments_lines
    from confaudit.workflows.identify_fit import VALIDATION
    from confaudit.workflows.identify_io import IoIdentification, identify_io_log
    from confaudit.workflows.identify_log import identify_log
    from confaudit.workflows.import_ import parse_values
    from confaudit.workflows.segments import segment_log

    check_not_inputs([("output", args.output)], [args.log, *([args.plant] if args.plant else [])])
    _atomic.check_writable(Path(args.output), force=args.force)  # fail before the work
    if args.order is not None and not 1 <= args.order <= MAX_DIMENSION:
        raise IdentificationError(
            f"must be between 1 and {MAX_DIMENSION} (the model dimension bound), got {args.order}",
            parameter="order",
        )
    if not args.from_io and (args.order is not None or args.validation is not None):
        what = "the order is chosen" if args.order is not None else "a validation part is held out"
        raise IdentificationError(f"{what} only when realizing from y and u", fix="from_io")
    chosen = selection(args)
    seg = segment_log(args.log, None, chosen, segment_options(args), attachment=False)
    if seg is not None and seg.selection is None:
        print(f"{args.log}: cannot answer: {seg.segments.reason}; no model written")
        for line in segments_lines(seg.segments):
            print(line)
        return EXIT_CANNOT_ANSWER
    if seg is not None and not seg.segments.whole_log and seg.selection is not None:
        chosen = seg.selection
    y_offset = parse_values(args.y_offset, "--y-offset") if args.y_offset else None
    found: LogIdentification | IoIdentification
    if args.from_io:
        found = identify_io_log(
            args.log,
            selection=chosen,
            y_offset=y_offset,
            estimate_offset=args.estimate_offset,
            order=args.order,
            plant_model=args.plant,
            validation=VALIDATION if args.validation is None else args.validation,
        )
    else:
        found = identify_log(
            args.log,
            selection=chosen,
            y_offset=y_offset,
            estimate_offset=args.estimate_offset,
            plant_model=args.plant,
        )
    _atomic.write_text(args.output, found.text(), force=args.force)
    shown = seg is not None and not seg.segments.whole_log
    segments = {"segments": seg.segments.to_json()} if seg is not None and shown else {}
    if args.json:
        print(json.dumps({**found.to_json(), **segments, "output": args.output}, indent=2))
        return 0
    for line in [] if seg is None else segments_lines(seg.segments):
        print(line)
    if isinstance(found, IoIdentification):
        note, basis = _realized(args.log, found), "; state basis: identified"
    else:
        note, basis = _identified(args.log, found), ""
    rho = found.result.controller_spectral_radius
    print(f"  rho(Ac)                            {rho:.6g}" + (" (stable)" if rho < 1 else ""))
    if note is not None:
        print(f"  note: {note}")
    if found.check is not None:
        for line in found.check.lines():
            print(f"  {line}")
        for warning in found.check.warnings():
            print(f"  warning: {warning}")
    kind = "controller only" if found.plant_source is None else f"plant of {found.plant_source}"
    print(f"wrote {args.output} ({kind}{basis})")
    return 0


def _identified(log: str, found: LogIdentification) -> str | None:
    """Print the summary's first lines for a fit to ``xc``; the note if it is not exact."""
    r = found.result
    print(f"identified the controller from {log}: {r.rows_used} sample pairs")
    print(f"  y_offset {r.y_offset.tolist()} ({found.offset_source})")
    print(f"  state equation relative residual   {r.residual_state:.3g}")
    if r.residual_output is not None:
        print(f"  output equation relative residual  {r.residual_output:.3g}")
    else:
        print("  output equation: not identified (the log has no u)")
    print(f"  scaled condition number            {r.condition_number:.4g}")
    if r.residual_state > INEXACT or (r.residual_output or 0.0) > INEXACT:
        return (
            "the fit is not exact: the logged xc (or u) does not follow a linear "
            "controller with this y_offset exactly (noise, a nonlinearity, or a wrong offset)"
        )
    return None


#: A singular-value gap below this leaves the order uncertain (said in the summary).
CLEAR_GAP = 1e3


def _realized(log: str, found: IoIdentification) -> str | None:
    """Print the summary's first lines for a realization from ``y`` and ``u``; the note
    if it is not exact."""
    r = found.result
    sv = ", ".join(f"{v:.3g}" for v in r.singular_values[: r.order + 2])
    print(f"realized the controller from y and u of {log}: {r.windows} windows")
    how = "given" if r.order_given else "at the largest gap"
    print(f"  order {r.order} ({how}); singular values {sv}")
    if not r.order_given and r.order_gap < CLEAR_GAP:
        print(
            f"  note: no clear gap (ratio {r.order_gap:.3g}): the order is uncertain, "
            "give it with --order"
        )
    print(f"  y_offset {r.y_offset.tolist()} ({found.offset_source})")
    print(f"  relative residual                  {r.residual:.3g}")
    print(f"  input excitation: condition number {r.condition_number:.4g}")
    if r.residual > INEXACT:
        return (
            "the realization is not exact: u does not follow a linear controller of this "
            "order exactly (noise, a nonlinearity, or a wrong offset)"
        )
    return None
