"""The batch summary: one row per log, worst first, as JSON, CSV, Markdown and HTML.

Built only from the per-log JSON documents (so a resumed batch's summary is the same as
an uninterrupted one's) and free of timings and of where the batch ran, so the same logs
give byte-identical files on a process pool and on a Dask cluster.

Worst first: failed logs on top (they need a look; they also get their own section),
then by verdict -- ``leaks`` > ``leaks-slowly`` > ``partial`` > ``unknown`` >
``confidential`` -- then by leak time (sooner is worse; none last), then by residual
ratio (smaller means the listener gets closer), then by name.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from confaudit import _atomic
from confaudit.outputs._format import count

#: Verdicts from worst (leaks) to best (confidential).
VERDICT_ORDER = ("leaks", "leaks-slowly", "partial", "unknown", "confidential")
#: Column order of summary.csv (and of the rows in summary.json).
COLUMNS = (
    "log",
    "result",
    "verdict",
    "leak_time",
    "leak_time_s",
    "residual_ratio",
    "model_matches_log",
    "damaged",
    "missing_samples",
    "samples",
    "error",
)
SUMMARY_STEM = "summary"


@dataclass(frozen=True)
class SummaryRow:
    """One log's line of the summary (``result``: its JSON, relative to the output dir)."""

    log: str
    result: str
    verdict: str | None
    leak_time: int | None
    leak_time_s: float | None
    residual_ratio: float | None
    model_matches_log: bool | None
    damaged: bool | None
    missing_samples: int | None
    samples: int | None
    error: str | None
    report: str | None = None
    rrd: str | None = None

    @property
    def failed(self) -> bool:
        return self.error is not None

    def sort_key(self) -> tuple[int, int, float, float, str]:
        rank = VERDICT_ORDER.index(self.verdict) if self.verdict in VERDICT_ORDER else 5
        return (
            0 if self.failed else 1,
            rank,
            math.inf if self.leak_time is None else float(self.leak_time),
            math.inf if self.residual_ratio is None else self.residual_ratio,
            self.log,
        )

    def to_json(self) -> dict[str, Any]:
        return {c: getattr(self, c) for c in COLUMNS} | {"report": self.report, "rrd": self.rrd}


@dataclass(frozen=True)
class Summary:
    """All rows, sorted worst first."""

    rows: tuple[SummaryRow, ...]

    @property
    def failed(self) -> tuple[SummaryRow, ...]:
        return tuple(r for r in self.rows if r.failed)

    @property
    def audited(self) -> tuple[SummaryRow, ...]:
        return tuple(r for r in self.rows if not r.failed)

    def verdict_counts(self) -> dict[str, int]:
        c = Counter(r.verdict for r in self.audited if r.verdict is not None)
        return {v: c[v] for v in VERDICT_ORDER if c[v]}

    def headline(self) -> str:
        """``7 logs: 3 leaks, 1 confidential; 2 failed``."""
        parts = [f"{n} {v}" for v, n in self.verdict_counts().items()]
        text = count(len(self.rows), "log")
        text += ": " + (", ".join(parts) if parts else "none audited")
        return text + (f"; {len(self.failed)} failed" if self.failed else "; none failed")

    def to_json(self) -> dict[str, Any]:
        return {
            "logs": len(self.rows),
            "failed": len(self.failed),
            "verdicts": self.verdict_counts(),
            "failed_logs": [r.log for r in self.failed],
            "rows": [r.to_json() for r in self.rows],
        }


def _opt(doc: Mapping[str, Any], key: str, kind: type) -> Any:
    """``doc[key]`` if it has the expected JSON type (bools are not ints here), else None."""
    v = doc.get(key)
    if kind is bool:
        return v if isinstance(v, bool) else None
    return v if isinstance(v, kind) and not isinstance(v, bool) else None


def row_from_doc(log: str, name: str, doc: Mapping[str, Any]) -> SummaryRow:
    """The summary row of one per-log JSON document (missing keys become ``None``)."""
    leak = _opt(doc, "leak_time", int)
    ts = doc.get("sample_time")
    ratio = doc.get("residual_ratio")
    outputs = doc.get("batch", {}).get("outputs", {}) if isinstance(doc.get("batch"), dict) else {}
    report = outputs.get("report")
    return SummaryRow(
        log=log,
        result=f"{name}.json",
        verdict=_opt(doc, "verdict", str),
        leak_time=leak,
        leak_time_s=leak * ts if leak is not None and isinstance(ts, int | float) else None,
        residual_ratio=float(ratio) if isinstance(ratio, int | float) else None,
        model_matches_log=_opt(doc, "model_matches_log", bool),
        damaged=_opt(doc, "damaged", bool),
        missing_samples=_opt(doc, "missing_samples", int),
        samples=_opt(doc, "samples", int),
        error=None if doc.get("error") is None else str(doc["error"]),
        report=report[0] if isinstance(report, list) and report else None,
        rrd=outputs.get("rrd") if isinstance(outputs.get("rrd"), str) else None,
    )


def build_summary(items: Sequence[tuple[str, str, Mapping[str, Any]]]) -> Summary:
    """Rows from ``(log shown, output name, per-log JSON)`` triples, worst first."""
    rows = [row_from_doc(log, name, doc) for log, name, doc in items]
    return Summary(tuple(sorted(rows, key=SummaryRow.sort_key)))


# --- renderings ------------------------------------------------------------------------


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _leak(r: SummaryRow) -> str:
    if r.leak_time is None:
        return "-"
    return f"{r.leak_time} ({r.leak_time_s:g} s)" if r.leak_time_s is not None else str(r.leak_time)


def to_csv(summary: Summary) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in summary.rows:
        d = asdict(r)
        w.writerow(["" if d[c] is None else d[c] for c in COLUMNS])
    return buf.getvalue()


_TABLE_HEAD = (
    "log",
    "verdict",
    "leak time",
    "residual ratio",
    "model matches log",
    "damaged",
    "missing samples",
    "result",
)


def _md_escape(text: str) -> str:
    return " ".join(text.split()).replace("\\", "\\\\").replace("|", "\\|")


def _links(r: SummaryRow) -> list[tuple[str, str]]:
    out = [("json", r.result)]
    if r.report:
        out.append(("report", r.report))
    if r.rrd:
        out.append(("rrd", r.rrd))
    return out


def _audited_cells(r: SummaryRow) -> list[str]:
    return [
        r.log,
        r.verdict or "",
        _leak(r),
        _cell(r.residual_ratio) or "-",
        _cell(r.model_matches_log) or "not tested",
        _cell(r.damaged),
        _cell(r.missing_samples),
    ]


def to_markdown(summary: Summary) -> str:
    lines = ["# Batch audit summary", "", summary.headline() + ".", ""]
    if summary.failed:
        lines += [f"## Failed ({len(summary.failed)})", "", "| log | error | result |"]
        lines.append("|---|---|---|")
        for r in summary.failed:
            lines.append(
                f"| {_md_escape(r.log)} | {_md_escape(r.error or '')} | [json]({_url(r.result)}) |"
            )
        lines.append("")
    if summary.audited:
        lines += [f"## Audited ({len(summary.audited)}), worst first", ""]
        lines.append("| " + " | ".join(_TABLE_HEAD) + " |")
        lines.append("|" + "---|" * len(_TABLE_HEAD))
        for r in summary.audited:
            cells = [_md_escape(c) for c in _audited_cells(r)]
            cells.append(" ".join(f"[{k}]({_url(v)})" for k, v in _links(r)))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _url(path: str) -> str:
    from urllib.parse import quote

    return quote(path)


_CSS = """body{font-family:system-ui,sans-serif;margin:2em;color:#222}
table{border-collapse:collapse;margin-bottom:2em}th,td{border:1px solid #ccc;padding:.3em .6em}
th{background:#f3f3f3;text-align:left}td.num{text-align:right}
.leaks{background:#f8d0d0}.leaks-slowly{background:#fbe3c8}.partial{background:#fdf3c4}
.unknown{background:#e8e8e8}.confidential{background:#d5efd5}.failed{background:#f2b8b8}"""


def to_html(summary: Summary) -> str:
    e = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8"><title>Batch audit summary</title>',
        f"<style>{_CSS}</style></head><body>",
        "<h1>Batch audit summary</h1>",
        f"<p>{e(summary.headline())}.</p>",
    ]
    if summary.failed:
        parts += [f"<h2>Failed ({len(summary.failed)})</h2>", "<table>"]
        parts.append("<tr><th>log</th><th>error</th><th>result</th></tr>")
        for r in summary.failed:
            parts.append(
                f'<tr class="failed"><td>{e(r.log)}</td><td>{e(r.error or "")}</td>'
                f'<td><a href="{e(_url(r.result))}">json</a></td></tr>'
            )
        parts.append("</table>")
    if summary.audited:
        parts += [f"<h2>Audited ({len(summary.audited)}), worst first</h2>", "<table>"]
        parts.append("<tr>" + "".join(f"<th>{e(h)}</th>" for h in _TABLE_HEAD) + "</tr>")
        for r in summary.audited:
            cells = _audited_cells(r)
            tds = [
                f"<td>{e(cells[0])}</td>",
                f'<td class="{e(r.verdict or "")}">{e(cells[1])}</td>',
            ]
            tds += [f'<td class="num">{e(c)}</td>' for c in cells[2:4]]
            tds += [f"<td>{e(c)}</td>" for c in cells[4:]]
            links = " ".join(f'<a href="{e(_url(v))}">{e(k)}</a>' for k, v in _links(r))
            tds.append(f"<td>{links}</td>")
            parts.append("<tr>" + "".join(tds) + "</tr>")
        parts.append("</table>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


#: The formats of the summary written beside the per-log results.
SUMMARY_FORMATS = ("json", "csv", "md", "html")


def write_summary(summary: Summary, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write ``summary.json``, ``.csv``, ``.md`` and ``.html`` into ``out_dir`` (atomically)."""
    out = Path(out_dir)
    texts = {
        "json": json.dumps(summary.to_json(), indent=2) + "\n",
        "csv": to_csv(summary),
        "md": to_markdown(summary),
        "html": to_html(summary),
    }
    paths = []
    for suffix, text in texts.items():
        p = out / f"{SUMMARY_STEM}.{suffix}"
        _atomic.write_text(p, text)
        paths.append(p)
    return paths


def text_table(summary: Summary, limit: int = 20) -> str:
    """A plain-text table of the worst ``limit`` audited rows (what ``batch`` prints)."""
    rows = summary.audited[:limit]
    if not rows:
        return ""
    head = _TABLE_HEAD[:-1]
    cells = [[" ".join(c.split()) for c in _audited_cells(r)] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)).rstrip()]
    lines += [
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in cells
    ]
    if len(summary.audited) > limit:
        lines.append(f"... and {len(summary.audited) - limit} more (see summary.md)")
    return "\n".join(lines)
