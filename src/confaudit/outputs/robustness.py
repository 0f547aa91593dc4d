"""The ``robustness`` study for people: a text summary, and a Markdown/HTML report with
log-log plots, all rendered from the JSON document (docs/json.md, ``robustness --json``).

No mathematics and no I/O except the report writer (through :mod:`confaudit._atomic`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from confaudit import _atomic
from confaudit.outputs._format import num
from confaudit.outputs.report.document import report_format
from confaudit.outputs.report.render import Block, Heading, Image, Para, Table, to_html, to_markdown
from confaudit.outputs.robustness_plots import plot_identify, plot_levels


def tolerance_sentence(m: dict[str, Any], perturb: str, fraction: float) -> str:
    """``K_S: the leak survives model errors up to eps* = 0.01 (kalman) ...``."""
    parts = []
    for name, e in m["estimators"].items():
        tol = e["tolerance"]
        parts.append(f"{name} {'none' if tol is None else f'{tol:g}'}")
    what = {"all": "its whole model", "controller": "the controller", "plant": "the plant"}[perturb]
    return (
        f"tolerance eps* (largest relative error of {what} at which the median error stays "
        f"below {fraction:g} of the prior): " + ", ".join(parts)
    )


def robustness_summary(doc: dict[str, Any]) -> str:
    """What ``confaudit robustness`` prints."""
    lines = [
        f"perturbation: {doc['perturb']}; levels {', '.join(f'{v:g}' for v in doc['levels'])}; "
        f"{doc['draws']} draws per level, seed {doc['seed']}"
    ]
    for m in doc["models"]:
        lines.append(f"{m['model'] or m['model_file']} ({m['seconds']:.1f} s)")
        lines.append("  " + tolerance_sentence(m, doc["perturb"], doc["leak_fraction"]))
        for name, e in m["estimators"].items():
            med = " ".join(_cell(v) for v in e["median"])
            lines.append(f"  {name:<9} exact {_cell(e['exact'])}; median {med}")
        ident = m["identify"]
        if ident is not None:
            lines.append(
                "  identified from N samples of y and u (free-response error, median): "
                + "; ".join(
                    f"N={n}: "
                    + (
                        "refused"
                        if r == ident["draws"]
                        else ", ".join(
                            f"{name} {_cell(ident['estimators'][name]['median'][i])}"
                            for name in ident["estimators"]
                        )
                    )
                    for i, (n, r) in enumerate(zip(ident["samples"], ident["refused"], strict=True))
                )
            )
    return "\n".join(lines)


def _cell(v: float | None) -> str:
    return "none" if v is None else f"{v:.2g}"


def write_robustness_report(doc: dict[str, Any], path: str | os.PathLike[str]) -> list[Path]:
    """Markdown with PNGs beside it, or one HTML page; every file written, the report first."""
    target = Path(path)
    fmt = report_format(target)
    _atomic.check_writable(target)
    images: dict[str, Image] = {}
    for k, m in enumerate(doc["models"]):
        png = plot_levels(doc, m)
        images[f"{k}-levels"] = Image(f"{target.stem}-{k}-levels.png", "error against eps", "", png)
        if m["identify"] is not None:
            png = plot_identify(m)
            images[f"{k}-identify"] = Image(
                f"{target.stem}-{k}-identify.png", "error against N", "", png
            )
    blocks = report_blocks(doc, images)
    if fmt == "html":
        _atomic.write_text(target, to_html(blocks, title=_TITLE))
        return [target]
    written = []
    for img in images.values():
        _atomic.write_bytes(target.with_name(img.file_name), img.png)
        written.append(target.with_name(img.file_name))
    _atomic.write_text(target, to_markdown(blocks))
    return [target, *written]


_TITLE = "How much model knowledge the leak needs"


def report_blocks(doc: dict[str, Any], images: dict[str, Image]) -> list[Block]:
    """The report: the definition, then per model its table, tolerance and plots
    (``images`` keyed ``"<k>-levels"``, ``"<k>-identify"`` for model ``k``)."""
    what = {"all": "plant and controller", "controller": "controller", "plant": "plant"}
    out: list[Block] = [
        Heading(1, _TITLE),
        Para(
            f"The attacker's model is the true one with the {what[doc['perturb']]} matrices "
            f"perturbed: {doc['definition']}. For each of {doc['draws']} draws (seed "
            f"{doc['seed']}) at each level the stationary true error on xc of each of the "
            "attacker's estimators is computed from the augmented system (Lyapunov equation), "
            "as a fraction of the prior tr Σ0,c. Shown: the median and the "
            f"{100 * doc['quantile']:g} % quantile (order statistics), and the tolerance "
            f"**eps***: the largest level up to which the median stays below "
            f"{doc['leak_fraction']:g} of the prior. `none` is no finite stationary error "
            "(the augmented system unstable or marginal, or no Σ0 for the attacker's own loop): "
            "no lasting leak."
        ),
    ]
    for k, m in enumerate(doc["models"]):
        title = m["model"] or m["model_file"]
        out.append(Heading(2, title))
        out.append(Para(tolerance_sentence(m, doc["perturb"], doc["leak_fraction"]) + "."))
        names = list(m["estimators"])  # the document's estimators, in report order
        header = ("eps", *(f"{n} median / q90 (no stationary)" for n in names))
        rows: list[tuple[str, ...]] = [
            ("0 (exact)", *(_cell(m["estimators"][n]["exact"]) for n in names))
        ]
        for i, eps in enumerate(doc["levels"]):
            row = [f"{eps:g}"]
            for n in names:
                e = m["estimators"][n]
                row.append(
                    f"{_cell(e['median'][i])} / {_cell(e['q90'][i])} ({e['no_stationary'][i]})"
                )
            rows.append(tuple(row))
        rows.append(("**eps***", *(num(m["estimators"][n]["tolerance"]) for n in names)))
        out.append(Table(header, tuple(rows)))
        out.append(Para(f"Computed in {m['seconds']:.1f} s."))
        img = images.get(f"{k}-levels")
        if img is not None:
            out.append(_captioned(img, f"{title}: error on xc against the model error eps"))
        ident = m["identify"]
        if ident is not None:
            out += _identify_blocks(ident, title)
            img = images.get(f"{k}-identify")
            if img is not None:
                out.append(_captioned(img, f"{title}: error against the samples N listened to"))
    return out


def _identify_blocks(ident: dict[str, Any], title: str) -> list[Block]:
    names = list(ident["estimators"])
    rows = []
    for i, n in enumerate(ident["samples"]):
        rows.append(
            (
                str(n),
                f"{ident['refused'][i]} of {ident['draws']}",
                str(ident["order_median"][i]) if ident["refused"][i] < ident["draws"] else "—",
                *(
                    f"{_cell(ident['estimators'][e]['median'][i])} / "
                    f"{_cell(ident['estimators'][e]['q90'][i])}"
                    for e in names
                ),
            )
        )
    rows.append(
        (
            "exact",
            "—",
            "—",
            *(_cell(ident["estimators"][e]["exact_median"]) for e in names),
        )
    )
    return [
        Heading(3, f"{title}: a controller identified from what was overheard"),
        Para(
            "The attacker taps y and u for N samples of a seeded simulation, realizes the "
            "controller (identify --from-io: order and operating point estimated), then "
            f"listens to y alone on {ident['fresh_samples']} fresh samples with the estimators "
            "built from it (kalman and observer: with the plant model known too). Its error "
            "is basis-free, on the controller's free response [Cc; Cc Ac; …] xc, over the "
            "second half of the fresh samples, as a fraction of its prior; a refused "
            "identification (too few samples) counts as 1, no knowledge."
        ),
        Table(
            ("N", "refused", "order (median)", *(f"{e} median / q90" for e in names)),
            tuple(rows),
        ),
    ]


def _captioned(img: Image, caption: str) -> Image:
    return Image(img.file_name, img.alt, caption, img.png)
