"""The Markdown/HTML report: verdict first, every number, PNG plots; and ``audit --report``."""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import re
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from confaudit.audit.core import AuditOptions, AuditResult, audit
from confaudit.cli import main
from confaudit.errors import OutputError
from confaudit.logs.logdata import DamageReport
from confaudit.maths.theory import TheoryOptions
from confaudit.outputs.report.document import report_blocks, verdict_markdown, write_report
from confaudit.outputs.report.render import Para
from confaudit.outputs.text import leak_sentence
from confaudit.workflows.audit_file import audit_file, load_audit_model

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs"
FAST = AuditOptions(theory=TheoryOptions(horizon=20_000))
PNG = b"\x89PNG\r\n\x1a\n"
#: The verdict keys of docs/json.md and the audit keys beside them.
VERDICT_KEYS = (
    "verdict",
    "perfectly_estimable",
    "convergence",
    "controller_spectral_radius",
    "closed_loop_spectral_radius",
    "attacker_error_trace",
    "prior_trace",
    "residual_ratio",
    "leak_time",
    "samples",
    "missing_samples",
    "damaged",
    "model_matches_log",
)


@pytest.fixture(scope="module")
def ks() -> AuditResult:
    return audit_file(SAMPLES / "three-tank-KS.mcap", options=FAST)


@pytest.fixture(scope="module")
def ku() -> AuditResult:
    return audit_file(SAMPLES / "three-tank-KU.mcap", options=FAST)


@pytest.fixture(scope="module")
def ks_md(ks, tmp_path_factory) -> tuple[Path, list[Path]]:
    target = tmp_path_factory.mktemp("report") / "ks.md"
    return target, write_report(ks, target)


def _image(png: bytes) -> np.ndarray:
    assert png.startswith(PNG)
    return matplotlib.image.imread(io.BytesIO(png), format="png")


def test_markdown_and_its_pngs(ks, ks_md) -> None:
    target, files = ks_md
    assert files[0] == target
    names = [p.name for p in files[1:]]
    assert names == [
        "ks-kalman.png",
        "ks-observer.png",
        "ks-replica.png",
        "ks-measurements.png",
        "ks-consistency.png",
    ]
    text = target.read_text()
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert sorted(linked) == sorted(names)  # every PNG is shown, by a relative name
    for p in files[1:]:
        img = _image(p.read_bytes())
        assert img.shape[0] > 300 and img.shape[1] > 800
        assert np.ptp(img[..., :3]) > 0.5  # something is drawn
    assert sorted(q.name for q in target.parent.iterdir()) == sorted([target.name, *names])


def test_verdict_comes_first_in_plain_words(ks, ks_md) -> None:
    text = ks_md[0].read_text()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert lines[0] == "# Confidentiality audit of three-tank-KS.mcap"
    sentence = leak_sentence(ks.theory, ks.log.sample_time)
    assert lines[1] == f"**Verdict: leaks.** {sentence}"
    assert (
        "reconstructs the controller state to within 0.1 % of its variance after 4 samples (2 s)"
        in lines[1]
    )
    # what the log itself shows, per estimator, before any table
    first_table = next(i for i, ln in enumerate(lines) if ln.startswith("|"))
    shown = "\n".join(lines[:first_table])
    for name in ("kalman", "observer", "replica"):
        assert f"- **{name}**: error below the leak threshold from k = 3" in shown
    assert "exactly 0" in shown  # the replica's error


def test_numbers_table_has_every_key_and_the_final_errors(ks, ks_md) -> None:
    text = ks_md[0].read_text()
    rows = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| `")}
    for key in VERDICT_KEYS:
        assert f"`{key}`" in rows, key
    assert "| **leaks** |" in rows["`verdict`"]
    assert f"{ks.theory.residual_ratio:.4g}" in rows["`residual_ratio`"]
    assert "4 samples (2 s)" in rows["`leak_time`"]
    for name, f in ks.estimators.items():
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| {name} |"))
        assert f"| {f.summary.final_error_rms:.4g} |" in row
        assert f"| {f.summary.relative_final_error:.4g} |" in row
    for name in ks.theory.assumptions:
        assert f"| `{name}` | holds |" in text
    assert "Result: **passed**" in text
    assert "The log is intact: all 4 chunks read, no sample missing." in text


def test_html_is_one_self_contained_page(ks, tmp_path) -> None:
    target = tmp_path / "ks.html"
    assert write_report(ks, target) == [target]
    assert [p.name for p in tmp_path.iterdir()] == ["ks.html"]
    page = target.read_text()
    assert page.startswith("<!DOCTYPE html>")
    images = re.findall(r'<img alt="[^"]*" src="data:image/png;base64,([A-Za-z0-9+/=]+)">', page)
    assert len(images) == 5
    for data in images:
        _image(base64.b64decode(data))
    assert not re.search(r"""(src|href)=["'](?!data:)""", page)  # no external asset
    assert "<link" not in page and "<script" not in page
    sentence = html.escape(leak_sentence(ks.theory, ks.log.sample_time))
    assert f"<p><strong>Verdict: leaks.</strong> {sentence}</p>" in page
    assert "<code>residual_ratio</code>" in page


def test_diverged_estimators_are_said_not_plotted(ku, tmp_path) -> None:
    files = write_report(ku, tmp_path / "ku.md")
    text = files[0].read_text()
    assert "**Verdict: confidential.**" in text
    for name in ("observer", "replica"):
        assert f"- **{name}**: diverged" in text
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| {name} |"))
        assert "| ∞ | ∞ |" in row and f"| {ku.estimators[name].diverged_at} |" in row
    assert "- **kalman**: error never stays below the leak threshold" in text
    _image((tmp_path / "ku-replica.png").read_bytes())


def test_wrong_model_warns_that_the_verdict_does_not_fit(tmp_path) -> None:
    res = audit_file(
        SAMPLES / "three-tank-KS.mcap", model=load_audit_model("three-tank-KU.toml"), options=FAST
    )
    assert res.consistency.passed is False
    blocks = report_blocks(res, None)
    warning = blocks[2]
    assert isinstance(warning, Para) and warning.kind == "warning"
    assert "does not fit these data" in warning.text
    text = verdict_markdown(res)
    assert "Result: **FAILED**" in text
    assert "the verdict was computed with a model that does not fit these data" in text


def test_damage_and_gaps_are_listed(ks) -> None:
    ks = audit_file(SAMPLES / "three-tank-KS.mcap", options=FAST, keep_traces=True)
    y = np.array(ks.log.y)
    y[1000:1200] = np.nan
    damage = dataclasses.replace(
        ks.log.damage,
        damaged=True,
        chunks_lost=1,
        crc_failures=1,
        missing_ranges=((1000, 1200),),
        notes=("chunk 2 at byte 123: CRC mismatch",),
    )
    assert isinstance(damage, DamageReport)
    log = dataclasses.replace(ks.log, y=y, missing_samples=200, damage=damage)
    res = audit(log, ks.model, FAST, log_path="damaged.mcap", theory=ks.theory)
    text = verdict_markdown(res)
    assert "> The log is damaged: 1 chunk(s) lost, 200 of 4000 samples missing" in text
    assert "| chunks lost | 1 |" in text
    assert "- k = 1000 … 1199 (500 s … 599.5 s): 200 sample(s)" in text
    assert "- chunk 2 at byte 123: CRC mismatch" in text


def test_bad_suffix_is_an_output_error(ks, tmp_path) -> None:
    with pytest.raises(OutputError, match=r"\.md .* or \.html"):
        write_report(ks, tmp_path / "report.pdf")
    assert not list(tmp_path.iterdir())


def test_audit_cli_writes_report_and_recording(tmp_path, capsys) -> None:
    md, rrd = tmp_path / "r.md", tmp_path / "r.rrd"
    log = str(SAMPLES / "three-tank-KI.mcap")
    assert main(["audit", log, "--report", str(md), "--rrd", str(rrd), "--horizon", "20000"]) == 0
    out = capsys.readouterr().out
    assert f"report: {md} (and 5 PNG files beside it)" in out
    assert f"recording: {rrd}" in out
    assert "**Verdict: leaks-slowly.**" in md.read_text()
    assert rrd.read_bytes()[:4] == b"RRF2"


@pytest.mark.parametrize(
    "bad", [["--report", "{d}/r.txt"], ["--rrd", "{d}/missing/r.rrd"], ["--report", "{d}/no/r.md"]]
)
def test_audit_cli_checks_outputs_before_the_work(bad, tmp_path, capsys) -> None:
    ok = tmp_path / "ok.json"
    args = [a.format(d=tmp_path) for a in bad]
    assert main(["audit", str(SAMPLES / "three-tank-KS.mcap"), "--json", str(ok), *args]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert not ok.exists()  # nothing was audited, nothing written


def test_controller_only_model_report(tmp_path) -> None:
    from confaudit.model.file import bundled_model_path, load_model, save_model
    from confaudit.model.records import Controller, Model

    c = load_model(bundled_model_path("three-tank-KS.toml")).controller
    only = tmp_path / "ctrl.toml"
    save_model(Model(0.5, Controller(c.A, c.B), name="replica only"), only)
    res = audit_file(SAMPLES / "three-tank-KS.mcap", model=load_audit_model(only), options=FAST)
    files = write_report(res, tmp_path / "ctrl.md")
    assert [p.name for p in files[1:]] == ["ctrl-replica.png", "ctrl-measurements.png"]
    text = files[0].read_text()
    assert "no plant model: first k with ‖Ac^k‖₂² ≤ 0.001" in text
    assert "Result: **passed** (relative residual" in text
    assert "| `stabilizable` | n/a (not in the model) |" in text
    assert "with its theoretical band" not in text


def test_error_legends_name_the_signal_once(ks) -> None:
    """The legend reads ``xc1 − x̂c1`` (and ``u1 − û1``), never ``xc1 − x̂xc1``."""
    import matplotlib.figure

    from confaudit.outputs.report import plots

    assert plots.error_labels("xc", 2) == ["xc1 − x̂c1", "xc2 − x̂c2"]
    assert plots.error_labels("u", 1) == ["u1 − û1"]
    fig = matplotlib.figure.Figure()
    early, later = fig.subplots(1, 2)
    f = ks.estimators["kalman"]
    plots._components(early, later, ks, f, "error", "xc − x̂c")
    labels = [line.get_label() for line in early.get_lines()]
    shown = [s for s in labels if "−" in s]
    assert shown and all("x̂xc" not in s for s in shown), labels
    assert any(s.startswith("xc1 − x̂c1") for s in shown), labels


def test_about_table_has_a_header(ks) -> None:
    """The "About this audit" table begins with a header row, not an empty one (``| | |``)."""
    md = verdict_markdown(ks)
    about = md[md.index("## About this audit") :]
    first_row = next(line for line in about.splitlines() if line.startswith("|"))
    assert first_row.replace(" ", "") == "|item|value|", first_row
