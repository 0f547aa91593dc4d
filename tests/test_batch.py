"""``confaudit batch``: every row present, bad logs as rows, resume, names, theory once."""

from __future__ import annotations

import csv
import html.parser
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from confaudit.cli import main
from confaudit.errors import LogError
from confaudit.maths.theory import TheoryOptions, TheoryResult, analyse
from confaudit.model.file import bundled_model_path, load_model
from confaudit.model.records import Model
from confaudit.workflows.audit_file import audit_file
from confaudit.workflows.batch.inputs import attached_model
from confaudit.workflows.batch.run import (
    BatchOptions,
    discover,
    local_engine,
    model_sha256,
    run_batch,
)
from confaudit.workflows.batch.summary import VERDICT_ORDER, build_summary
from confaudit.workflows.record import record
from readlog_fixtures import signals, write_log

SAMPLE_LOGS = Path(__file__).resolve().parent.parent / "sample_logs"
SAMPLES = sorted(SAMPLE_LOGS.glob("*.mcap"))
EXPECTED = {
    "three-tank-KS": "leaks",
    "three-tank-KS-json": "leaks",
    "three-tank-KS-ros2": "leaks",
    "three-tank-KU": "confidential",
    "three-tank-KI": "leaks-slowly",
}


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        status = main(args)
    except SystemExit as exc:
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


def strip_timing(doc: dict[str, Any]) -> dict[str, Any]:
    batch = {k: v for k, v in doc.get("batch", {}).items() if k != "elapsed_s"}
    return {**doc, "batch": batch}


def audit_json_only(doc: dict[str, Any]) -> dict[str, Any]:
    """The audit JSON of docs/json.md inside a per-log result (without the batch's additions)."""
    return {k: v for k, v in doc.items() if k not in ("batch", "error")}


def mtimes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in out.glob("*.json") if p.stem != "summary"}


@pytest.fixture
def fleet(tmp_path: Path) -> Path:
    """The sample logs, a salvageable truncated copy, one truncated beyond use, a text
    file, a foreign log with no model, and names that need escaping."""
    d = tmp_path / "fleet"
    d.mkdir()
    for p in SAMPLES:
        shutil.copy(p, d / p.name)
    data = (SAMPLE_LOGS / "three-tank-KS.mcap").read_bytes()
    (d / "truncated-half.mcap").write_bytes(data[: len(data) // 2])
    (d / "truncated-head.mcap").write_bytes(data[:2000])
    (d / "notes.mcap").write_text("these are not the logs you are looking for\n")
    write_log(d / "foreign-no-model.mcap", signals(200, seed=3), attach_model=False)
    shutil.copy(SAMPLE_LOGS / "three-tank-KU.mcap", d / "odd|name&<x>.mcap")
    return d


BAD = {
    "truncated-head": "no usable measurement channel",
    "notes": "not an MCAP file",
    "foreign-no-model": "no model.toml attachment",
}


def test_batch_every_row_bad_logs_are_rows(
    fleet: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    status, stdout, err = run(["batch", str(fleet), "--out", str(out), "--jobs", "1"], capsys)
    assert status == 0, err
    assert err == ""  # no progress bar off a terminal
    summary = json.loads((out / "summary.json").read_text())
    names = {Path(r["log"]).name: r for r in summary["rows"]}
    assert len(summary["rows"]) == len(SAMPLES) + 5 == summary["logs"]
    # every failed row is named on stdout with its error, and in the summary
    failed = {f"{n}.mcap": e for n, e in BAD.items()}
    assert summary["failed"] == len(failed)
    for name, needle in failed.items():
        row = names[name]
        assert needle in row["error"], row
        assert row["verdict"] is None
        line = next(ln for ln in stdout.splitlines() if ln.startswith("  FAILED") and name in ln)
        assert needle in line
    assert "3 failed" in stdout.splitlines()[0]
    # failed rows on top, then the verdicts worst first
    rows = summary["rows"]
    assert all(r["error"] for r in rows[:3]) and not any(r["error"] for r in rows[3:])
    ranks = [VERDICT_ORDER.index(r["verdict"]) for r in rows[3:]]
    assert ranks == sorted(ranks)
    # good rows: the verdicts of Section 5, and each row is the audit of that log alone
    for stem, verdict in EXPECTED.items():
        row = names[f"{stem}.mcap"]
        assert row["verdict"] == verdict and row["error"] is None
        doc = json.loads((out / row["result"]).read_text())
        assert audit_json_only(doc) == audit_file(fleet / f"{stem}.mcap").to_json()
        assert row["leak_time"] == doc["leak_time"] and row["samples"] == 4000
        assert doc["batch"]["log_sha256"] == _sha(fleet / f"{stem}.mcap")
    half = names["truncated-half.mcap"]
    assert half["error"] is None and half["damaged"] is True and half["verdict"] == "leaks"
    assert 0 < half["samples"] < 4000
    assert names["three-tank-KS.mcap"]["damaged"] is False
    # the CSV holds the same rows; the Markdown and HTML every log (escaped)
    with open(out / "summary.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [r["log"] for r in table] == [r["log"] for r in rows]
    assert [r["verdict"] for r in table] == [r["verdict"] or "" for r in rows]
    md = (out / "summary.md").read_text()
    assert "odd\\|name&<x>.mcap" in md and "## Failed (3)" in md
    page = (out / "summary.html").read_text()
    assert "odd|name&amp;&lt;x&gt;.mcap" in page and "<x>" not in page
    texts = _html_cells(page)
    assert all(str(Path(r["log"])) in texts for r in rows)


def _sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _html_cells(page: str) -> set[str]:
    cells: set[str] = set()

    class P(html.parser.HTMLParser):
        def handle_data(self, data: str) -> None:
            cells.add(data)

    P().feed(page)
    return cells


def test_summary_order_worst_first() -> None:
    def doc(verdict: str | None, leak: int | None, ratio: float | None, err: str | None = None):
        return {"verdict": verdict, "leak_time": leak, "residual_ratio": ratio, "error": err}

    items = [
        ("c", "c", doc("confidential", None, 0.9)),
        ("u", "u", doc("unknown", None, None)),
        ("p", "p", doc("partial", None, 0.005)),
        ("s", "s", doc("leaks-slowly", 300, 0.0)),
        ("l2", "l2", doc("leaks", 9, 0.0)),
        ("l1", "l1", doc("leaks", 4, 0.0)),
        ("c2", "c2", doc("confidential", None, 0.1)),
        ("f", "f", doc(None, None, None, "broken")),
    ]
    order = [r.log for r in build_summary(items).rows]
    assert order == ["f", "l1", "l2", "s", "p", "u", "c2", "c"]
    assert build_summary(items).headline() == (
        "8 logs: 2 leaks, 1 leaks-slowly, 1 partial, 1 unknown, 2 confidential; 1 failed"
    )


def _copies(tmp_path: Path, n: int) -> Path:
    d = tmp_path / "copies"
    d.mkdir()
    for i in range(n):
        shutil.copy(SAMPLES[i % len(SAMPLES)], d / f"log-{i:02d}.mcap")
    return d


def test_rerun_skips_force_redoes_and_changes_redo(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = _copies(tmp_path, 5)
    out = tmp_path / "out"
    args = ["batch", str(logs), "--out", str(out), "--jobs", "1"]
    assert run(args, capsys)[0] == 0
    first = mtimes(out)
    summary = (out / "summary.json").read_bytes()
    time.sleep(0.01)
    status, stdout, _ = run(args, capsys)
    assert status == 0 and "0 audited, 5 skipped" in stdout
    assert mtimes(out) == first
    assert (out / "summary.json").read_bytes() == summary  # rebuilt from the same JSONs
    # a log whose content changes is redone, and only that one
    model = load_model(bundled_model_path("three-tank-KU.toml"))
    record(model, logs / "log-02.mcap", steps=300, seed=9, force=True)
    status, stdout, _ = run(args, capsys)
    assert "1 audited, 4 skipped" in stdout
    now = mtimes(out)
    assert {n for n in now if now[n] != first[n]} == {"log-02.json"}
    assert json.loads((out / "log-02.json").read_text())["samples"] == 300
    # another model, or other options, invalidate every result
    status, stdout, _ = run([*args, "--model", "three-tank-KU.toml"], capsys)
    assert "5 audited, 0 skipped" in stdout
    status, stdout, _ = run([*args, "--model", "three-tank-KU.toml"], capsys)
    assert "0 audited, 5 skipped" in stdout
    status, stdout, _ = run([*args, "--model", "three-tank-KU.toml", "--epsilon", "0.01"], capsys)
    assert "5 audited, 0 skipped" in stdout
    # --force redoes everything
    before = mtimes(out)
    status, stdout, _ = run([*args, "--force"], capsys)
    assert "5 audited, 0 skipped" in stdout
    assert all(mtimes(out)[n] != before[n] for n in before)


def test_failed_logs_are_retried(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    logs = _copies(tmp_path, 2)
    (logs / "later.mcap").write_bytes(b"not yet")
    out = tmp_path / "out"
    args = ["batch", str(logs), "--out", str(out), "--jobs", "1"]
    assert "1 failed" in run(args, capsys)[1]
    shutil.copy(SAMPLE_LOGS / "three-tank-KS.mcap", logs / "later.mcap")
    status, stdout, _ = run(args, capsys)
    assert status == 0 and "1 audited, 2 skipped, 0 failed" in stdout
    assert json.loads((out / "later.json").read_text())["verdict"] == "leaks"


@pytest.mark.slow
def test_killed_batch_resumes_without_redoing(tmp_path: Path) -> None:
    n = 40
    logs = _copies(tmp_path, n)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "confaudit", "batch", str(logs), "--out", str(out), "--jobs", "1"]
    env = {**os.environ, "PYTHONWARNINGS": "error"}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    deadline = time.monotonic() + 120
    while len(mtimes(out) if out.is_dir() else {}) < 3 and time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"batch ended before it could be killed: {proc.stderr.read()!r}")  # type: ignore[union-attr]
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stderr.close()  # type: ignore[union-attr]
    done = mtimes(out)
    assert 3 <= len(done) < n, "kill the batch part-way"
    assert not (out / "summary.json").exists()
    for name in done:  # atomic writes: whatever is there is complete
        assert json.loads((out / name).read_text())["verdict"] in EXPECTED.values()
    rerun = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    assert f"{n - len(done)} audited, {len(done)} skipped" in rerun.stdout
    after = mtimes(out)
    assert len(after) == n
    assert all(after[name] == t for name, t in done.items())
    rows = json.loads((out / "summary.json").read_text())["rows"]
    assert len(rows) == n and not any(r["error"] for r in rows)


def test_duplicate_basenames_do_not_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for sub, src in (("a", "three-tank-KS"), ("b", "three-tank-KU"), ("c", "three-tank-KI")):
        (tmp_path / sub).mkdir()
        shutil.copy(SAMPLE_LOGS / f"{src}.mcap", tmp_path / sub / "tank.mcap")
    shutil.copy(SAMPLE_LOGS / "three-tank-KS.mcap", tmp_path / "summary.mcap")  # reserved name
    out = tmp_path / "out"
    args = ["batch", str(tmp_path / "[abc]"), str(tmp_path / "summary.mcap")]
    args += ["--out", str(out), "--jobs", "1"]
    assert run(args, capsys)[0] == 0
    summary = json.loads((out / "summary.json").read_text())
    by_log = {Path(r["log"]).parent.name + "/" + Path(r["log"]).name: r for r in summary["rows"]}
    assert by_log["a/tank.mcap"]["verdict"] == "leaks"
    assert by_log["b/tank.mcap"]["verdict"] == "confidential"
    assert by_log["c/tank.mcap"]["verdict"] == "leaks-slowly"
    results = [r["result"] for r in summary["rows"]]
    assert len(set(results)) == 4 and "summary.json" not in results
    for r in summary["rows"]:
        doc = json.loads((out / r["result"]).read_text())
        assert doc["log"] == r["log"] and doc["verdict"] == r["verdict"]
    status, stdout, _ = run(args, capsys)  # the names are stable: all skipped
    assert status == 0 and "0 audited, 4 skipped" in stdout


def test_discovery_globs_directories_and_duplicates(tmp_path: Path) -> None:
    (tmp_path / "deep" / "er").mkdir(parents=True)
    shutil.copy(SAMPLES[0], tmp_path / "deep" / "er" / "x.mcap")
    shutil.copy(SAMPLES[0], tmp_path / "top.mcap")
    (tmp_path / "deep" / "ignored.txt").write_text("-")
    found = discover([tmp_path / "deep", str(tmp_path / "*.mcap"), tmp_path / "top.mcap"])
    assert [(i.path.name, i.name) for i in found] == [("x.mcap", "x"), ("top.mcap", "top")]


def test_an_argument_that_matches_nothing_is_a_bad_command(
    fleet: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A path that does not exist is a mistake in the command (exit 2), not a failed row."""
    (tmp_path / "empty").mkdir()
    given = [str(fleet / "nowhere.mcap"), str(tmp_path / "z*"), str(tmp_path / "empty")]
    with pytest.raises(LogError) as info:
        discover([fleet, *given])
    text = str(info.value)
    assert "nowhere.mcap: no such file or directory" in text
    assert "z*: the pattern matches nothing" in text
    assert "empty: a directory without *.mcap files" in text
    status, stdout, err = run(["batch", given[0], "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and err.count("\n") == 1 and "no such file or directory" in err
    assert stdout == "" and not (tmp_path / "o").exists()


def test_strict_makes_a_failed_row_an_exit_status(
    fleet: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "junk.mcap").write_bytes(b"not a log")
    shutil.copy(SAMPLES[0], bad / "good.mcap")
    args = ["batch", str(bad), "--out", str(tmp_path / "o"), "--jobs", "1", "--horizon", "2000"]
    status, stdout, _ = run(args, capsys)
    assert status == 0 and "1 failed" in stdout
    status, stdout, _ = run([*args, "--strict"], capsys)
    assert status == 5 and "FAILED" in stdout
    good = ["batch", str(bad / "good.mcap"), "--out", str(tmp_path / "g"), "--horizon", "2000"]
    status, stdout, _ = run([*good, "--strict"], capsys)
    assert status == 0
    assert stdout.startswith("batch: 1 log on in-process: 1 audited"), stdout  # not "1 logs"
    assert "1 log: 1 leaks-slowly; none failed" in stdout, stdout  # SAMPLES[0] is K_I


def _count_calls(calls: list[str]):  # type: ignore[no-untyped-def]
    def counting(model: Model, options: TheoryOptions) -> TheoryResult:
        calls.append(model_sha256(model))
        return analyse(model, options)

    return counting


def test_theory_is_computed_once_per_distinct_model(tmp_path: Path) -> None:
    logs = _copies(tmp_path, 10)  # two copies of each sample log: 3 distinct models
    data = (SAMPLE_LOGS / "three-tank-KU.mcap").read_bytes()
    for i in range(2):  # cut short: no summary, the attachment is found from the start
        (logs / f"cut-{i}.mcap").write_bytes(data[: len(data) // (2 + i)])
    inputs = discover([logs])
    calls: list[str] = []
    with local_engine(1) as engine:
        result = run_batch(
            inputs, tmp_path / "out", BatchOptions(), engine, analyse_fn=_count_calls(calls)
        )
    assert result.count("audited") == 12
    # the models the sample logs carry (discretised when they were recorded: the bundled
    # files, discretised again here, may differ from them in the last bits of the ZOH)
    attached = (attached_model(SAMPLE_LOGS / f"three-tank-{w}.mcap") for w in ("KS", "KU", "KI"))
    assert sorted(calls) == sorted(model_sha256(m) for m in attached if m is not None)
    ks = load_model(bundled_model_path("three-tank-KS.toml"))
    assert result.theories_computed == 3
    # the shared theory changes nothing: each result is what a lone audit gives
    for o in result.outcomes:
        assert audit_json_only(dict(o.doc)) == audit_file(o.input.path).to_json()
    calls.clear()
    model = (ks, "three-tank-KS.toml")
    with local_engine(1) as engine:
        run_batch(
            inputs,
            tmp_path / "out2",
            BatchOptions(model=model),
            engine,
            analyse_fn=_count_calls(calls),
        )
    assert calls == [model_sha256(ks)]


@pytest.mark.slow
def test_process_pool_gives_the_same_results(tmp_path: Path) -> None:
    (tmp_path / "junk.mcap").write_bytes(b"not a log")  # a failed row
    inputs = discover([_copies(tmp_path, 20), tmp_path / "junk.mcap"])
    with local_engine(1) as engine:
        inline = run_batch(inputs, tmp_path / "one", BatchOptions(), engine)
    with local_engine(2) as engine:
        assert engine.chunk_size(20) == 3  # runs of logs of one model share a theory
        pooled = run_batch(inputs, tmp_path / "two", BatchOptions(), engine)
    assert pooled.theories_computed == 3 and pooled.count("failed") == 1
    for a, b in zip(inline.outcomes, pooled.outcomes, strict=True):
        assert strip_timing(dict(a.doc)) == strip_timing(dict(b.doc))
    assert (tmp_path / "one" / "summary.json").read_bytes() == (
        tmp_path / "two" / "summary.json"
    ).read_bytes()


def test_bad_command_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    status, _, err = run(["batch", str(SAMPLES[0]), "--out", str(tmp_path / "file")], capsys)
    assert status == 2 and err.count("\n") == 1 and "not a directory" in err
    status, _, err = run(
        ["batch", str(SAMPLES[0]), "--out", str(tmp_path / "o"), "--model", "nope.toml"], capsys
    )
    assert status == 2 and err.count("\n") == 1 and "nope.toml" in err
    (tmp_path / "empty").mkdir()
    status, _, err = run(["batch", str(tmp_path / "empty"), "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and "a directory without *.mcap files" in err
    status, _, err = run(
        ["batch", str(SAMPLES[0]), "--out", str(tmp_path / "o"), "--jobs", "0"], capsys
    )
    assert status == 2 and "--jobs" in err


@pytest.mark.slow
def test_progress_bar_on_a_terminal(tmp_path: Path) -> None:
    import pty

    logs = _copies(tmp_path, 3)
    primary, secondary = pty.openpty()
    cmd = [sys.executable, "-m", "confaudit", "batch", str(logs), "--out", str(tmp_path / "o")]
    proc = subprocess.Popen([*cmd, "--jobs", "1"], stdout=subprocess.PIPE, stderr=secondary)
    os.close(secondary)
    seen = b""
    while True:
        try:
            chunk = os.read(primary, 4096)
        except OSError:  # the terminal closed with the process
            break
        if not chunk:
            break
        seen += chunk
    assert proc.wait() == 0
    os.close(primary)
    proc.stdout.close()  # type: ignore[union-attr]
    assert b"auditing" in seen


def test_reports_and_recordings_per_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rerun.chunk import RrdReader

    logs = tmp_path / "logs"
    logs.mkdir()
    record(load_model(bundled_model_path("three-tank-KU.toml")), logs / "ku.v1.mcap", steps=500)
    out = tmp_path / "out"
    args = ["batch", str(logs), "--out", str(out), "--jobs", "1", "--rrd", "--report", "html"]
    status, stdout, _ = run(args, capsys)
    assert status == 0 and "1 audited" in stdout
    doc = json.loads((out / "ku.v1.json").read_text())
    assert doc["error"] is None and doc["batch"]["outputs"]["rrd"] == "ku.v1.rrd"
    entities = {c.entity_path for c in RrdReader(out / "ku.v1.rrd").store().stream()}
    assert "/estimators/kalman/error" in entities  # complete: read back by rerun
    assert doc["batch"]["outputs"]["report"] == ["ku.v1.html"]
    assert "confidential" in (out / "ku.v1.html").read_text()
    md = (out / "summary.md").read_text()
    assert "[report](ku.v1.html)" in md and "[rrd](ku.v1.rrd)" in md
    assert "0 audited, 1 skipped" in run(args, capsys)[1]
    # a missing recording, or another report format, is work to do again
    (out / "ku.v1.rrd").unlink()
    assert "1 audited, 0 skipped" in run(args, capsys)[1]
    assert (out / "ku.v1.rrd").is_file()
    status, stdout, _ = run([*args[:-1], "md"], capsys)
    assert status == 0 and "1 audited, 0 skipped" in stdout
    report = json.loads((out / "ku.v1.json").read_text())["batch"]["outputs"]["report"]
    assert report[0] == "ku.v1.md" and len(report) > 1  # the Markdown and its PNGs
    assert all((out / p).is_file() for p in report)
