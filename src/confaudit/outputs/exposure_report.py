"""The exposure report: Markdown with PNG heat maps beside it, or one HTML page."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from confaudit import _atomic
from confaudit.maths.attackers import ZERO_RTOL
from confaudit.maths.exposure import Exposure
from confaudit.outputs._format import num
from confaudit.outputs.exposure_plot import heatmap_png
from confaudit.outputs.exposure_text import (
    attacker_label,
    judged_sentence,
    protect_sentence,
    taps_label,
)
from confaudit.outputs.report.document import report_format
from confaudit.outputs.report.render import (
    Block,
    Bullets,
    Heading,
    Image,
    Para,
    Table,
    to_html,
    to_markdown,
)

#: Tap sets listed one by one in the report (the JSON has all of them).
MAX_ROWS = 64


def exposure_blocks(
    exposures: Sequence[Exposure], title: str, images: Sequence[Image | None] | None
) -> list[Block]:
    """The report's blocks (``images``: one heat map per exposure, or ``None``; an
    exposure of the lattice search has none, its grid being mostly unjudged)."""
    first = exposures[0]
    blocks: list[Block] = [
        Heading(1, f"Exposure: {title}"),
        Para(
            f"Every set of channels an attacker could tap — the {2**first.n_sensors} subsets "
            f"of the {first.n_sensors} sensor rows of y times the {2**first.n_actuators} "
            f"subsets of the {first.n_actuators} actuator rows of u — for each kind "
            "of attacker: can it reconstruct the controller state x_c? A set of channels "
            "is enough to protect when tapping everything else does not leak (more data "
            "never hurts the optimal attacker)."
        ),
        Bullets(tuple(f"**{attacker_label(e)}**: {judged_sentence(e)}" for e in exposures)),
        Bullets(tuple(f"**{attacker_label(e)}**: {protect_sentence(e)}" for e in exposures)),
    ]
    for k, exp in enumerate(exposures):
        blocks += _one(exp, None if images is None else images[k])
    blocks += [
        Heading(2, "How this was computed"),
        Para(
            "The paper's attacker (every sensor, no actuator, predictor) is judged by the "
            "paper's theorems; every other tap set by the limit of the attacker's error "
            "covariance recursion (square-root form, docs/attackers.md), where "
            f"tr Σc∞ ≤ {ZERO_RTOL:g} × prior counts as zero. 'leaks' means the error tends "
            "to zero; the colour is the limiting error as a fraction of what the attacker "
            "knows with no data."
        ),
        Para(
            "The lattice search (beyond 12 channels) judges only the tap sets it needs: "
            "leaking is monotone (a superset's error is never larger), so it shrinks a "
            "leaking tap set channel by channel to a minimal one, grows a non-leaking one "
            "to a maximal one, and proposes the next candidate from the minimal "
            "transversals of the complements of the maximal non-leaking sets found, until "
            "the two families are dual (Dualize and Advance: Gunopulos, Khardon, Mannila "
            "and Toivonen, PODS 1997). Its minimal sets are those of the enumeration; only "
            "the judged tap sets are listed."
        ),
    ]
    return blocks


def _one(exp: Exposure, image: Image | None) -> list[Block]:
    out: list[Block] = [Heading(2, attacker_label(exp).capitalize()), Para(protect_sentence(exp))]
    if image is not None:
        out.append(image)
    if exp.minimal_leaking:
        rows = []
        for key in exp.minimal_leaking:
            r = exp.row(*key)
            rows.append(
                (
                    taps_label(exp, key),
                    str(r.verdict),
                    num(r.residual_ratio, ".3g"),
                    num(r.leak_time),
                )
            )
        out += [
            Heading(3, "Minimal leaking tap sets"),
            Table(("taps", "verdict", "error / prior", "leak time"), tuple(rows)),
        ]
    if exp.minimal_protect:
        out += [
            Heading(3, "Minimal sets to protect"),
            Bullets(tuple("{" + taps_label(exp, k) + "}" for k in exp.minimal_protect)),
        ]
    if len(exp.rows) <= MAX_ROWS:
        out += [
            Heading(3, "Every tap set" if exp.complete else "Every tap set judged"),
            Table(
                ("taps", "verdict", "tr Σc∞", "error / prior", "leak time"),
                tuple(
                    (
                        taps_label(exp, r.key),
                        str(r.verdict),
                        num(r.attacker_error_trace, ".3g"),
                        num(r.residual_ratio, ".3g"),
                        num(r.leak_time),
                    )
                    for r in exp.rows
                ),
            ),
        ]
    else:
        what = "tap sets" if exp.complete else "tap sets judged"
        out.append(Para(f"{len(exp.rows)} {what}: every one is in the JSON output (`rows`)."))
    if exp.monotonicity_violations:
        out.append(
            Para(
                f"{exp.monotonicity_violations} pair(s) of tap sets break 'more taps never "
                "hurt' beyond the tolerance: rounding at the edge of the leak threshold.",
                "warning",
            )
        )
    return out


def write_exposure_report(
    exposures: Sequence[Exposure], path: str | os.PathLike[str], title: str
) -> list[Path]:
    """Write the report (``.md`` with PNGs beside it, or ``.html``); the files written.

    Raises
    ------
    OutputError
        Another suffix, or a file that cannot be written.
    """
    target = Path(path)
    fmt = report_format(target)
    _atomic.check_writable(target)
    images: list[Image | None] = [
        Image(
            f"{target.stem}-{e.estimate}.png",
            f"exposure heat map, {attacker_label(e)}",
            f"Exposure to a {attacker_label(e)}: rows are the tapped sensors, columns the "
            "tapped actuators; colour the limiting error as a fraction of the prior.",
            heatmap_png(e, title),
        )
        if e.complete
        else None
        for e in exposures
    ]
    blocks = exposure_blocks(exposures, title, images)
    if fmt == "html":
        _atomic.write_text(target, to_html(blocks, title=f"Exposure: {title}"))
        return [target]
    written = [target]
    for img in images:
        if img is None:
            continue
        png = target.with_name(img.file_name)
        _atomic.write_bytes(png, img.png)
        written.append(png)
    _atomic.write_text(target, to_markdown(blocks))
    return written
