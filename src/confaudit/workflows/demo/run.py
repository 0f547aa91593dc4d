"""``confaudit demo``: the paper's Section 5 reproduced end to end.

From the bundled three-tank models: design the noise-injection defence of K_S at
``gamma_p = 0.1`` and ``10`` (:func:`confaudit.maths.defence.design.design`); record a log for K_S,
K_U, K_I (long: the paper ran 10^6 steps) and the two defended K_S (same seed, so the
loops see comparable noise); audit each log (:func:`confaudit.workflows.audit_file.audit_file`) and
write its JSON, HTML report (:func:`confaudit.outputs.report.document.write_report`) and Rerun recording
(:func:`confaudit.outputs.rrd.write.write_rrd`); draw the equivalents of Figures 2-4
(:mod:`confaudit.workflows.demo.plots`); and put the paper's numbers beside ours
(:mod:`confaudit.workflows.demo.table`). Everything lands under one directory::

    OUT/demo.md, OUT/demo.html          the reproduction: table and figures
    OUT/paper-comparison.md             the table alone
    OUT/figures/figure{2,3,4}.png
    OUT/models/*.toml                   the defended models
    OUT/logs/*.mcap                     the recorded logs
    OUT/audits/<log>.{json,html,rrd}    per-log audit JSON, report, recording
    OUT/audits/summary.{json,csv,md,html}
    OUT/robustness/robustness.{json,md,html}   how much model knowledge the leaks need
    OUT/figures/robustness.png
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from confaudit import _atomic
from confaudit.audit.core import AuditResult
from confaudit.errors import OutputError
from confaudit.logs.logdata import TopicField
from confaudit.logs.read import LogData, read_log
from confaudit.maths.defence.design import DefenceOptions, DefenceResult, design
from confaudit.model.file import bundled_model_path, load_model, save_model
from confaudit.model.records import Model
from confaudit.workflows.audit_file import audit_file
from confaudit.workflows.audit_outputs import AuditOutputs, write_audit_outputs
from confaudit.workflows.batch.summary import build_summary, write_summary
from confaudit.workflows.demo.beyond import run_beyond
from confaudit.workflows.demo.config import DemoConfig, DemoResult
from confaudit.workflows.demo.index import index_html, index_markdown
from confaudit.workflows.demo.plots import DefendedTrace, ErrorTrace, figure2, figure3, figure4
from confaudit.workflows.demo.robustness import robustness_stage
from confaudit.workflows.demo.table import (
    FOOTNOTE,
    defence_rows,
    markdown_table,
    spectrum_rows,
    verdict_rows,
)
from confaudit.workflows.record import record

#: ``progress(description, done, total)``: what the demo is doing, for a progress bar.
Progress = Callable[[str, int, int], None]
AUDIT_STAGE = "auditing the logs, writing reports and recordings"


@dataclass(frozen=True)
class _Log:
    key: str
    name: str
    model: Model
    steps: int
    plant_degradation: float | None = None


def _bundled(which: str) -> Model:
    return load_model(bundled_model_path(f"three-tank-{which}.toml"))


def run_demo(
    out_dir: str | os.PathLike[str],
    config: DemoConfig | None = None,
    *,
    progress: Progress | None = None,
) -> DemoResult:
    """Reproduce Section 5 into ``out_dir`` (created; the demo's own files are replaced).

    The stages: design the defences, record the logs, audit them, draw the figures, put
    the paper's numbers beside ours, study the attacker's model knowledge
    (:mod:`confaudit.workflows.demo.robustness`), write the front page.
    """
    cfg = config or DemoConfig()
    start = time.perf_counter()
    say = progress or (lambda what, done, total: None)
    out = Path(out_dir)
    dirs = _directories(out)
    models = {w: _bundled(w) for w in ("KS", "KU", "KI")}
    designs = _defences(models["KS"], cfg, dirs["models"], say)
    logs = _plan(models, designs, cfg)
    _record(logs, dirs["logs"], cfg, say)
    done = _audit(logs, dirs, cfg, say)

    say("drawing Figures 2-4", 0, 3)
    ts = models["KS"].sample_time
    traces = done.traces
    figs = (
        figure2(traces["KS"], traces["KU"], dirs["figures"] / "figure2.png", sample_time=ts),
        figure3(traces["KI"], dirs["figures"] / "figure3.png", ks_band=traces["KS"].band),
        figure4(done.defended, dirs["figures"] / "figure4.png", sample_time=ts),
    )
    say("drawing Figures 2-4", 3, 3)

    audits = done.audits
    rows = (
        *spectrum_rows(models),
        *verdict_rows(audits),
        *defence_rows(
            designs, {d.options.gamma_p: audits[f"KS-{d.options.gamma_p:g}"] for d in designs}
        ),
    )
    table_path = out / "paper-comparison.md"
    _atomic.write_text(
        table_path,
        "# Umsonst & Sandberg, Section 5: the paper beside confaudit\n\n"
        + markdown_table(rows)
        + f"\n\n{FOOTNOTE}\n",
    )
    beyond = None
    if cfg.beyond:
        say("beyond the paper: exposures and stronger attackers", 0, 1)
        five = {log.key: log.model for log in logs}
        beyond = run_beyond(
            five,
            {k: dirs["logs"] / f"{n}.mcap" for k, n in (("KU", "ku"), ("KS-10", "ks-defended-10"))},
            out,
        )
        say("beyond the paper: exposures and stronger attackers", 1, 1)
    summary = build_summary([(f"logs/{g.name}.mcap", g.name, audits[g.key]) for g in logs])
    summary_files = write_summary(summary, dirs["audits"])
    robust = robustness_stage(models, out, cfg, say)
    result = DemoResult(
        out_dir=out,
        rows=tuple(rows),
        audits=audits,
        figures=figs,
        reports=tuple(done.reports),
        recordings=tuple(done.recordings),
        index=out / "demo.md",
        index_html=out / "demo.html",
        table=table_path,
        summary=summary_files[2],
        elapsed_s=time.perf_counter() - start,
        beyond=beyond,
        robustness=robust,
    )
    _atomic.write_text(result.index, index_markdown(result, cfg))
    _atomic.write_text(result.index_html, index_html(result, cfg))
    return result


def _directories(out: Path) -> dict[str, Path]:
    dirs = {name: out / name for name in ("models", "logs", "audits", "figures")}
    for folder in (out, *dirs.values()):
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{folder}: cannot create the directory ({exc.strerror})") from None
    return dirs


def _defences(ks: Model, cfg: DemoConfig, folder: Path, say: Progress) -> list[DefenceResult]:
    """The SDP of Proposition 5 for K_S at each ``gamma_p``, each defended model saved."""
    stage = "designing the defence (SDP of Proposition 5)"
    say(stage, 0, len(cfg.gammas))
    designs: list[DefenceResult] = []
    for i, g in enumerate(cfg.gammas):
        d = design(ks, DefenceOptions(gamma_p=g))
        header = (
            f"K_S defended by `confaudit demo` (gamma_p = {g:g}, tr dSigma0 = {d.degradation:.6g})"
        )
        save_model(d.model, folder / f"three-tank-KS-defended-{g:g}.toml", header)
        designs.append(d)
        say(stage, i + 1, len(cfg.gammas))
    return designs


def _plan(models: dict[str, Model], designs: list[DefenceResult], cfg: DemoConfig) -> list[_Log]:
    """The logs to record: K_S, K_U, K_I and each defended K_S."""
    return [
        _Log("KS", "ks", models["KS"], cfg.steps),
        _Log("KU", "ku", models["KU"], cfg.steps),
        _Log("KI", "ki", models["KI"], cfg.ki_steps),
        *(
            _Log(
                f"KS-{d.options.gamma_p:g}",
                f"ks-defended-{d.options.gamma_p:g}",
                d.model,
                cfg.steps,
                d.plant_degradation,
            )
            for d in designs
        ),
    ]


def _record(logs: list[_Log], folder: Path, cfg: DemoConfig, say: Progress) -> None:
    for log in logs:
        what = f"recording {log.name}.mcap ({log.steps:,} samples)"
        say(what, 0, log.steps)
        record(
            log.model,
            folder / f"{log.name}.mcap",
            steps=log.steps,
            seed=cfg.seed,
            force=True,
            on_block=functools.partial(_relay, say, what, log.steps),
        )


@dataclass
class _Audited:
    """What the audits leave for the table, the figures and the front page."""

    audits: dict[str, dict[str, Any]] = field(default_factory=dict)
    traces: dict[str, ErrorTrace] = field(default_factory=dict)
    defended: list[DefendedTrace] = field(default_factory=list)
    reports: list[Path] = field(default_factory=list)
    recordings: list[Path] = field(default_factory=list)


def _audit(logs: list[_Log], dirs: dict[str, Path], cfg: DemoConfig, say: Progress) -> _Audited:
    """Audit each log, write its JSON, report and recording, keep what the figures need."""
    done = _Audited()
    for i, log in enumerate(logs):
        path = dirs["logs"] / f"{log.name}.mcap"
        say(AUDIT_STAGE, i, len(logs))
        result = audit_file(path, keep_traces=True)  # the figures need whole traces
        done.audits[log.key] = result.to_json()
        written = write_audit_outputs(
            result,
            AuditOutputs.beside(
                dirs["audits"] / log.name,
                json=True,
                report="html" if cfg.report else None,
                rrd=cfg.rrd,
            ),
        )
        done.reports += written.report
        done.recordings += [] if written.rrd is None else [written.rrd]
        _keep_for_figures(log, result, cfg, done.traces, done.defended, path)
        del result  # the 10^6-sample K_I audit holds ~1 GB: gone before the next one
        say(AUDIT_STAGE, i + 1, len(logs))
    return done


def _relay(say: Progress, what: str, total: int, done: int) -> None:
    say(what, done, total)


def _keep_for_figures(
    log: _Log,
    result: AuditResult,
    cfg: DemoConfig,
    traces: dict[str, ErrorTrace],
    defended: list[DefendedTrace],
    path: Path,
) -> None:
    """Copy out the few arrays the figures need, so the audit itself can be dropped."""
    kal = result.estimators["kalman"]
    assert kal.error is not None and kal.band is not None, "the demo's logs hold xc"
    if log.key in ("KS", "KU"):
        w = min(cfg.fig2_window, kal.error.shape[0])
        conv = getattr(kal.trace, "converged_at", None)
        traces[log.key] = ErrorTrace(np.array(kal.error[:w]), np.array(kal.band[:w]), conv)
    elif log.key == "KI":
        traces[log.key] = ErrorTrace(np.array(kal.error), np.array(kal.band))
    else:
        w = min(cfg.fig4_window, kal.error.shape[0])
        assert isinstance(result.log, LogData) and result.log.xc is not None
        # the plant state is logged on /plant/x: read it as if it were the measurement
        x = read_log(
            path, measurement=[TopicField("/plant/x")], end=(w - 1) * result.log.sample_time
        ).y
        gamma = float(log.key.split("-", 1)[1])
        defended.append(
            DefendedTrace(
                gamma,
                np.array(kal.error[:w, 0]),
                np.array(x[:w, 0]),
                np.array(result.log.xc[:w, 0]),
                plant_degradation=log.plant_degradation,
            )
        )
