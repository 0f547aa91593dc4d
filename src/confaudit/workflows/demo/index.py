"""``demo.md`` and ``demo.html``: the reproduction's front page (table, figures, links).

Rendering only: the numbers come from :class:`confaudit.workflows.demo.run.DemoResult`.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import TYPE_CHECKING

from confaudit.outputs.report.render import html_body, to_markdown
from confaudit.workflows.demo.beyond import beyond_blocks
from confaudit.workflows.demo.robustness import tolerance_rows
from confaudit.workflows.demo.table import FOOTNOTE, markdown_table

if TYPE_CHECKING:
    from confaudit.workflows.demo.config import DemoConfig, DemoResult


def _rel(p: Path, root: Path) -> str:
    try:
        return str(p.resolve().relative_to(root.resolve()))
    except ValueError:
        return str(p)


def headline(r: DemoResult) -> str:
    """The demo's verdict on itself, on the page and in the terminal."""
    return "every number agrees with the paper" if r.agrees else "SOME NUMBERS DISAGREE (NO)"


def _headline_sentence(r: DemoResult) -> str:
    h = headline(r)
    return (h[0].upper() + h[1:] + ".") if r.agrees else h + ": see the table."


def _summary_page(r: DemoResult) -> Path:
    """The summary a browser shows: its HTML page when written, else the Markdown."""
    page = r.summary.with_suffix(".html")
    return page if page.is_file() else r.summary


def _recording(p: Path, root: Path) -> tuple[str, str]:
    """A recording's path from the page's folder, and the command that opens it there."""
    rel = _rel(p, root)
    return rel, f"rerun {rel}"


def _captions(cfg: DemoConfig) -> list[tuple[str, str]]:
    return [
        (
            "figures/figure2.png",
            f"Figure 2: the attacker's error on xc over the first {cfg.fig2_window} samples. "
            "With the stable K_S it falls to rounding within a few dozen steps (the leak); "
            "with the unstable K_U it stays a noisy plateau.",
        ),
        (
            "figures/figure3.png",
            f"Figure 3: the marginal K_I over {cfg.ki_steps:,} steps on log-log axes: the "
            "error falls like k^-1/2, not exponentially, and is still not zero at the end.",
        ),
        (
            "figures/figure4.png",
            f"Figure 4: K_S with the designed noise at γp = {', '.join(f'{g:g}' for g in cfg.gammas)} "
            f"(first {cfg.fig4_window} samples): the attacker's error stays noisy, the plant "
            "state barely changes, the controller state gets noisier.",
        ),
    ]


ROBUSTNESS_TITLE = "Beyond the paper: how much model knowledge the leak needs"
ROBUSTNESS_TEXT = (
    "The paper's attacker knows the model exactly. Here its matrices are off by a relative "
    "eps (entrywise, seeded), and its true error follows from the augmented system; eps* is "
    "the largest model error at which the median error stays below 0.1 % of the prior. "
    "The last column: the samples of y and u after which an attacker that realized the "
    "controller from them (identify --from-io) does as well as with the exact model."
)
ROBUSTNESS_HEADER = ("model", "eps* kalman", "eps* observer", "eps* replica", "identified from")


def _robustness_markdown(r: DemoResult) -> list[str]:
    part = r.robustness
    if part is None:
        return []
    root = r.out_dir
    rows = tolerance_rows(part.doc)
    table = ["| " + " | ".join(ROBUSTNESS_HEADER) + " |", "|" + "---|" * len(ROBUSTNESS_HEADER)]
    table += ["| " + " | ".join(row) + " |" for row in rows]
    fig = _rel(part.figure, root)
    return [
        f"## {ROBUSTNESS_TITLE}",
        "",
        ROBUSTNESS_TEXT,
        "",
        *table,
        "",
        f"![robustness]({fig})",
        "",
        "The error on xc against the model error eps (left) and against the samples N the "
        "controller was identified from (right).",
        "",
        f"* report: [{_rel(part.report_html, root)}]({_rel(part.report_html, root)}), "
        f"JSON: [{_rel(part.json, root)}]({_rel(part.json, root)})",
        "",
    ]


def _robustness_html(r: DemoResult) -> str:
    part = r.robustness
    if part is None:
        return ""
    e = html.escape
    root = r.out_dir
    head = "".join(f"<th>{e(h)}</th>" for h in ROBUSTNESS_HEADER)
    rows = "".join(
        "<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>"
        for row in tolerance_rows(part.doc)
    )
    rep = e(_rel(part.report_html, root))
    return (
        f"<h2>{e(ROBUSTNESS_TITLE)}</h2>\n<p>{e(ROBUSTNESS_TEXT)}</p>\n"
        f"<table><tr>{head}</tr>{rows}</table>\n"
        f'<figure><img src="{e(_rel(part.figure, root))}" alt="robustness"><figcaption>The error '
        "on xc against the model error eps (left) and against the samples N the controller "
        "was identified from (right).</figcaption></figure>\n"
        f'<p>report: <a href="{rep}">{rep}</a></p>\n'
    )


def index_markdown(r: DemoResult, cfg: DemoConfig) -> str:
    """``demo.md``: what was run, the table, the figures, and where the rest is."""
    root = r.out_dir
    lines = [
        "# confaudit demo: Umsonst & Sandberg, Section 5, reproduced",
        "",
        f"Logs of {cfg.steps:,} samples (K_S, K_U, defended K_S) and {cfg.ki_steps:,} (K_I), "
        f"seed {cfg.seed}; {r.elapsed_s:.0f} s in all.",
        "",
        f"**{_headline_sentence(r)}**",
        "",
        "## The paper's numbers beside ours",
        "",
        markdown_table(r.rows),
        "",
        FOOTNOTE,
        "",
    ]
    for png, caption in _captions(cfg):
        lines += [f"![{caption.split(':')[0]}]({png})", "", caption, ""]
    if r.beyond is not None:
        lines += [to_markdown(beyond_blocks(r.beyond, "figures/beyond-exposure.png")), ""]
        lines += [
            f"* stronger-attacker audit: [{_rel(p, root)}]({_rel(p, root)})"
            for p in r.beyond.audits
        ]
        lines += [""]
    lines += _robustness_markdown(r)
    lines += [
        "## Per-log results",
        "",
        f"* summary: [{_rel(_summary_page(r), root)}]({_rel(_summary_page(r), root)})",
    ]
    lines += [
        f"* report: [{_rel(p, root)}]({_rel(p, root)})" for p in r.reports if p.suffix == ".html"
    ]
    recordings = [_recording(p, root) for p in r.recordings]
    if recordings:
        lines += ["", "Recordings (open them in the Rerun viewer from this page's folder):", ""]
    lines += [f"* [{rel}]({rel}): `{cmd}`" for rel, cmd in recordings]
    return "\n".join(lines) + "\n"


def index_html(r: DemoResult, cfg: DemoConfig) -> str:
    """``demo.html``: the same as ``demo.md``, for a browser."""
    e = html.escape
    root = r.out_dir
    mark = {True: "yes", False: "NO", None: ""}
    rows = "\n".join(
        f"<tr><td>{e(x.quantity)}</td><td>{e(x.paper)}</td><td>{e(x.ours)}</td>"
        f'<td class="{"ok" if x.agrees else "bad" if x.agrees is False else ""}">{mark[x.agrees]}</td></tr>'
        for x in r.rows
    )
    figs = "\n".join(
        f'<figure><img src="{e(png)}" alt="{e(c.split(":")[0])}"><figcaption>{e(c)}</figcaption></figure>'
        for png, c in _captions(cfg)
    )
    summary = _rel(_summary_page(r), root)
    links = [f'<li>summary: <a href="{e(summary)}">{e(summary)}</a></li>']
    links += [
        f'<li>report: <a href="{e(_rel(p, root))}">{e(_rel(p, root))}</a></li>'
        for p in r.reports
        if p.suffix == ".html"
    ]
    links += [
        f'<li>recording: <a href="{e(rel)}">{e(rel)}</a>, from this page\'s folder: '
        f"<code>{e(cmd)}</code></li>"
        for rel, cmd in (_recording(p, root) for p in r.recordings)
    ]
    beyond = ""
    if r.beyond is not None:
        beyond = html_body(beyond_blocks(r.beyond, "figures/beyond-exposure.png"), embed=False)
        beyond += (
            "<ul>"
            + "".join(
                f'<li>stronger-attacker audit: <a href="{e(_rel(p, root))}">{e(_rel(p, root))}</a></li>'
                for p in r.beyond.audits
                if p.suffix == ".html"
            )
            + "</ul>"
        )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        "<title>confaudit demo</title><style>body{font-family:system-ui,sans-serif;margin:2em;"
        "max-width:62em}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:.3em .6em}"
        "th{background:#f3f3f3}.ok{background:#d5efd5}.bad{background:#f8d0d0}img{max-width:100%}"
        "figure{margin:2em 0}</style></head><body>\n"
        "<h1>confaudit demo: Umsonst &amp; Sandberg, Section 5, reproduced</h1>\n"
        f"<p>Logs of {cfg.steps:,} samples (K_S, K_U, defended K_S) and {cfg.ki_steps:,} (K_I), "
        f"seed {cfg.seed}; {r.elapsed_s:.0f} s in all.</p>\n"
        f'<p class="{"ok" if r.agrees else "bad"}"><strong>{e(_headline_sentence(r))}</strong></p>\n'
        "<h2>The paper's numbers beside ours</h2>\n<table><tr><th>quantity</th><th>paper</th>"
        f"<th>ours</th><th>agrees</th></tr>\n{rows}\n</table>\n<p>{e(FOOTNOTE)}</p>\n{figs}\n"
        f"{beyond}\n"
        f"{_robustness_html(r)}"
        f"<h2>Per-log results</h2>\n<ul>{''.join(links)}</ul>\n</body></html>\n"
    )
