"""A report as a list of blocks, rendered to Markdown or to one self-contained HTML page.

The text of paragraphs and table cells uses two inline marks only, the same in both
renderings: ```code``` and ``**bold**``. The HTML rendering escapes everything else and
embeds images as base64 ``data:`` URIs, so the page needs no other file and no network.
No I/O here.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

_CODE = re.compile(r"`([^`]+)`")
_BOLD = re.compile(r"\*\*(.+?)\*\*")


@dataclass(frozen=True)
class Heading:
    level: int
    text: str


@dataclass(frozen=True)
class Para:
    """A paragraph; ``kind="warning"`` is set apart (a quote in Markdown, a box in HTML)."""

    text: str
    kind: Literal["plain", "warning"] = "plain"


@dataclass(frozen=True)
class Table:
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


@dataclass(frozen=True)
class Bullets:
    items: tuple[str, ...]


@dataclass(frozen=True)
class Image:
    """A PNG: written beside the Markdown file as ``file_name``, embedded in the HTML."""

    file_name: str
    alt: str
    caption: str
    png: bytes


Block = Heading | Para | Table | Bullets | Image


def to_markdown(blocks: Sequence[Block]) -> str:
    """GitHub-flavoured Markdown; images refer to their ``file_name`` (relative)."""
    out: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            out.append("#" * b.level + " " + _md_line(b.text))
        elif isinstance(b, Para):
            text = _md_line(b.text)
            out.append("> " + text if b.kind == "warning" else text)
        elif isinstance(b, Table):
            out.append(_md_table(b))
        elif isinstance(b, Bullets):
            out.append("\n".join("- " + _md_line(i) for i in b.items))
        else:
            out.append(f"![{_md_line(b.alt)}]({b.file_name})\n\n*{_md_line(b.caption)}*")
    return "\n\n".join(out) + "\n"


def to_html(blocks: Sequence[Block], title: str) -> str:
    """One HTML5 page, CSS inline and images as ``data:image/png;base64`` URIs."""
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + html_body(blocks)
        + "\n</body>\n</html>\n"
    )


def html_body(blocks: Sequence[Block], *, embed: bool = True) -> str:
    """The blocks as HTML elements; images embedded, or (``embed=False``) by file name."""
    body: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            n = min(max(b.level, 1), 6)
            body.append(f"<h{n}>{_inline(b.text)}</h{n}>")
        elif isinstance(b, Para):
            cls = ' class="warning"' if b.kind == "warning" else ""
            body.append(f"<p{cls}>{_inline(b.text)}</p>")
        elif isinstance(b, Table):
            head = "".join(f"<th>{_inline(h)}</th>" for h in b.header)
            rows = "".join(
                "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in b.rows
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif isinstance(b, Bullets):
            body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b.items) + "</ul>")
        else:
            if embed:
                src = "data:image/png;base64," + base64.b64encode(b.png).decode("ascii")
            else:
                src = html.escape(b.file_name)
            body.append(
                f'<figure><img alt="{html.escape(b.alt)}" src="{src}">'
                f"<figcaption>{_inline(b.caption)}</figcaption></figure>"
            )
    return "\n".join(body)


_CSS = (
    "body{font-family:system-ui,sans-serif;max-width:62rem;margin:2rem auto;padding:0 1rem;"
    "line-height:1.45;color:#222}"
    "table{border-collapse:collapse;margin:0.5rem 0 1rem}"
    "th,td{border:1px solid #bbb;padding:0.25rem 0.6rem;text-align:left;vertical-align:top}"
    "th{background:#f0f0f0}code{background:#f4f4f4;padding:0 0.2rem}"
    "p.warning{border-left:4px solid #c60;background:#fff4e5;padding:0.4rem 0.8rem}"
    "figure{margin:1rem 0}img{max-width:100%}figcaption{font-style:italic;color:#555}"
)


def _inline(text: str) -> str:
    """Escape for HTML, then turn the two inline marks into tags."""
    parts = _CODE.split(text)
    out = []
    for i, part in enumerate(parts):
        if i % 2:  # inside backticks: literal
            out.append(f"<code>{html.escape(part)}</code>")
        else:
            out.append(_BOLD.sub(r"<strong>\1</strong>", html.escape(part)))
    return "".join(out)


def _md_line(text: str) -> str:
    """One Markdown line: newlines would end a table row or a quote."""
    return " ".join(text.split())


def _md_table(t: Table) -> str:
    def row(cells: Sequence[str]) -> str:
        return "| " + " | ".join(_md_line(c).replace("|", "\\|") for c in cells) + " |"

    lines = [row(t.header), "|" + "|".join("---" for _ in t.header) + "|"]
    lines += [row(r) for r in t.rows]
    return "\n".join(lines)
