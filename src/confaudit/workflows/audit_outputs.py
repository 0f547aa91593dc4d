"""What an audit leaves behind: its JSON, its report, its Rerun recording, its MCAP file
and Foxglove layout.

The one place that writes them (``confaudit audit``, each log of a batch, the demo), so
that every caller names its files the same way and checks them before the work. The
writers themselves are imported only when their output is asked for (matplotlib and
rerun cost seconds to import).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from confaudit import _atomic, _files
from confaudit.audit.core import AuditResult
from confaudit.audit.segmented import CannotAnswer
from confaudit.errors import OutputError
from confaudit.maths.estimators import registry


def figure_tags() -> tuple[str, ...]:
    """The figures of a Markdown report (``STEM-<tag>.png``): one per registered estimator,
    the measurements and the consistency test."""
    return (*registry.names(), "measurements", "consistency")


if TYPE_CHECKING:
    from confaudit.outputs.rrd.write import RrdStream

#: How much of every trace the ``.rrd`` keeps (``--rrd-detail``; :mod:`confaudit.outputs.rrd.write`).
RrdDetailName = Literal["lean", "full"]


@dataclass(frozen=True)
class AuditOutputs:
    """Where to write an audit's outputs; ``None`` leaves one out.

    ``report`` is Markdown (``.md``, PNG plots beside it) or one HTML page (``.html``).
    ``rrd_detail``: ``lean`` (decimated where the full traces would be large) or ``full``
    (every sample, recorded while the audit runs: pass :meth:`rrd_stream` to the audit).
    """

    json: Path | None = None
    report: Path | None = None
    rrd: Path | None = None
    rrd_detail: RrdDetailName = "lean"
    mcap: Path | None = None
    foxglove_layout: Path | None = None

    def rrd_stream(self) -> RrdStream | None:
        """The full-detail recording to feed during the audit (``None`` when lean or none)."""
        if self.rrd is None or self.rrd_detail != "full":
            return None
        from confaudit.outputs.rrd.write import RrdStream

        return RrdStream(self.rrd)

    @classmethod
    def beside(
        cls, stem: str | os.PathLike[str], *, json: bool, report: str | None, rrd: bool
    ) -> AuditOutputs:
        """``stem.json``, ``stem.<report>`` and ``stem.rrd`` (``stem`` may hold dots)."""
        s = Path(stem)

        def named(suffix: str) -> Path:
            return s.parent / f"{s.name}.{suffix}"

        return cls(
            json=named("json") if json else None,
            report=named(report) if report else None,
            rrd=named("rrd") if rrd else None,
        )

    def paths(self) -> tuple[Path, ...]:
        every = (self.json, self.report, self.rrd, self.mcap, self.foxglove_layout)
        return tuple(p for p in every if p is not None)

    def named(self) -> tuple[tuple[str, Path], ...]:
        """``(parameter, path)`` of every file these outputs may write: a Markdown report's
        PNG plots (``STEM-<figure>.png`` beside it) count as the report's."""
        out = [(k, p) for k, p in (("json", self.json), ("report", self.report)) if p is not None]
        if self.report is not None and self.report.suffix.lower() == ".md":
            stem = self.report.stem
            out += [("report", self.report.with_name(f"{stem}-{t}.png")) for t in figure_tags()]
        for key, p in (
            ("rrd", self.rrd),
            ("mcap_out", self.mcap),
            ("foxglove_layout", self.foxglove_layout),
        ):
            if p is not None:
                out.append((key, p))
        return tuple(out)

    def check(self, *, force: bool = True, inputs: Sequence[str | os.PathLike[str]] = ()) -> None:
        """Fail before the work, not after it: an unknown report format, a missing or
        unwritable directory, two outputs in one file, an output that is one of ``inputs``
        or inside an input directory (a ROS 2 bag), whatever ``force`` says, and, without
        ``force``, an existing file."""
        if self.report is not None:
            from confaudit.outputs.report.document import report_format

            report_format(self.report)
        named = self.named()
        _files.check_not_inputs(named, inputs)
        _files.check_distinct(
            (k, p)
            for k, p in (
                ("json", self.json),
                ("report", self.report),
                ("rrd", self.rrd),
                ("mcap_out", self.mcap),
                ("foxglove_layout", self.foxglove_layout),
            )
            if p is not None
        )
        for key, p in named:
            if key == "report" and p != self.report and not p.exists():
                continue  # a figure the report may not draw
            try:
                _atomic.check_writable(p, force=force)
            except OutputError as exc:
                raise OutputError(exc.detail, parameter=key, fix=exc.fix) from None


@dataclass(frozen=True)
class WrittenOutputs:
    """The files an audit wrote: the JSON, the report with its PNG files, the ``.rrd``."""

    json: Path | None
    report: tuple[Path, ...]
    rrd: Path | None
    mcap: Path | None = None
    foxglove_layout: Path | None = None


def write_audit_outputs(
    result: AuditResult, outputs: AuditOutputs, stream: RrdStream | None = None
) -> WrittenOutputs:
    """Write every output ``outputs`` names, each atomically (``stream``: the full-detail
    recording fed during the audit, finished here)."""
    if outputs.json is not None:
        _atomic.write_text(outputs.json, json.dumps(result.to_json(), indent=2) + "\n")
    report: tuple[Path, ...] = ()
    if outputs.report is not None:
        from confaudit.outputs.report.document import write_report

        report = tuple(Path(p) for p in write_report(result, outputs.report))
    if stream is not None:
        stream.finish(result)
    elif outputs.rrd is not None:
        from confaudit.outputs.rrd.write import write_rrd

        write_rrd(result, outputs.rrd)
    if outputs.mcap is not None:
        from confaudit.outputs.foxglove import write_audit_mcap

        write_audit_mcap(result, outputs.mcap)
    if outputs.foxglove_layout is not None:
        from confaudit.outputs.foxglove import write_foxglove_layout

        write_foxglove_layout(result, outputs.foxglove_layout)
    return WrittenOutputs(outputs.json, report, outputs.rrd, outputs.mcap, outputs.foxglove_layout)


def write_cannot_answer(
    result: CannotAnswer, outputs: AuditOutputs, *, force: bool = True
) -> tuple[Path, ...]:
    """Write the JSON of a log that cannot answer; the outputs that draw an audit (report,
    ``.rrd``, MCAP, layout) have nothing to draw and are not written: they are returned."""
    if outputs.json is not None:
        _atomic.write_text(outputs.json, json.dumps(result.to_json(), indent=2) + "\n", force=force)
    return tuple(p for p in outputs.paths() if p != outputs.json)
