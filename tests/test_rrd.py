"""The ``.rrd`` recording, read back with rerun's own reader and CLI, and ``confaudit view``."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from confaudit.audit.core import AuditOptions, AuditResult, audit
from confaudit.cli import main
from confaudit.errors import OutputError
from confaudit.maths.theory import TheoryOptions
from confaudit.outputs.rrd import entities as rrd_entities
from confaudit.outputs.rrd import write as rrd
from confaudit.outputs.text import leak_sentence
from confaudit.workflows.audit_file import audit_file

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs"
FAST = AuditOptions(theory=TheoryOptions(horizon=20_000))
RERUN = Path(sys.executable).with_name("rerun")


@dataclasses.dataclass
class Logged:
    """One entity's rows as read back: times and, per row, its batch (NaN row if empty)."""

    k: np.ndarray
    t_ns: np.ndarray
    log_ns: np.ndarray
    values: np.ndarray
    empty: np.ndarray
    chunks: int

    def latest_at(self, n: int) -> np.ndarray:
        """The value at every ``k < n``: the last row logged at or before it."""
        idx = np.searchsorted(self.k, np.arange(n), side="right") - 1
        assert idx[0] == 0, "nothing logged at k = 0"
        return self.values[idx]


def read_back(path: Path) -> tuple[dict[str, Logged], dict[str, dict[str, list]]]:
    """Every time-series entity and every static one, from the file's chunk store.

    ``RrdReader.store()`` reads the footer's manifest: it fails on a file without one.
    """
    store = RrdReader(path).store()
    parts: dict[str, list] = defaultdict(list)
    static: dict[str, dict[str, list]] = {}
    for chunk in store.stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if chunk.is_static:
            static.setdefault(chunk.entity_path, {}).update(
                {n: batch.column(n).to_pylist() for n in names if n != "rerun.controls.RowId"}
            )
            continue
        if "Scalars:scalars" not in names:
            continue
        scalars = batch.column("Scalars:scalars")
        parts[chunk.entity_path].append(
            (
                batch.column("k").to_numpy(),
                batch.column("t").cast(pa.int64()).to_numpy(),
                batch.column("log_time").cast(pa.int64()).to_numpy(),
                scalars.value_lengths().to_numpy(zero_copy_only=False),
                scalars.flatten().to_numpy(),
            )
        )
    out = {}
    for entity, chunks in parts.items():
        k = np.concatenate([c[0] for c in chunks])
        t = np.concatenate([c[1] for c in chunks])
        log_ns = np.concatenate([c[2] for c in chunks])
        lengths = np.concatenate([c[3] for c in chunks])
        flat = np.concatenate([c[4] for c in chunks])
        m = int(lengths.max()) if lengths.size else 0
        assert set(np.unique(lengths)) <= {0, m}, f"{entity}: ragged batches"
        values = np.full((k.size, m), np.nan)
        values[lengths == m] = flat.reshape(-1, m)
        order = np.argsort(k, kind="stable")
        out[entity] = Logged(
            k[order], t[order], log_ns[order], values[order], (lengths == 0)[order], len(chunks)
        )
    return out, static


def expected(values: np.ndarray) -> np.ndarray:
    """What the file must hold: the array, with every row that has a non-finite entry a gap."""
    a = np.asarray(values, dtype=np.float64)
    a = a[:, None] if a.ndim == 1 else a
    ok = np.isfinite(a).all(axis=1)
    return np.where(ok[:, None], a, np.nan)


@pytest.fixture(scope="module")
def ks() -> AuditResult:
    # in memory: the tests compare the recording with the whole per-sample traces
    return audit_file(SAMPLES / "three-tank-KS.mcap", options=FAST, keep_traces=True)


@pytest.fixture(scope="module")
def ku() -> AuditResult:
    return audit_file(SAMPLES / "three-tank-KU.mcap", options=FAST, keep_traces=True)


@pytest.fixture(scope="module")
def ks_rrd(ks, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "ks.rrd"
    rrd.write_rrd(ks, path)
    return path


def test_logged_values_equal_the_audit_arrays(ks, ks_rrd) -> None:
    entities, _ = read_back(ks_rrd)
    n = ks.log.samples
    k = ks.estimators["kalman"]
    checks = {
        "/log/y": ks.log.y,
        "/log/xc": ks.log.xc,
        "/estimators/kalman/error": k.error,
        "/estimators/kalman/estimate": k.trace.xc_hat,
        "/estimators/kalman/band": np.hstack([k.band, -k.band]),
        "/estimators/kalman/innovation": k.trace.innovation,
        "/estimators/kalman/nis": k.trace.nis[:, None],
        "/estimators/observer/error": ks.estimators["observer"].error,
        "/estimators/replica/error": ks.estimators["replica"].error,
        "/estimators/replica/estimate": ks.estimators["replica"].trace.xc_hat,
    }
    for entity, array in checks.items():
        np.testing.assert_array_equal(entities[entity].latest_at(n), expected(array), entity)
    # the log10 display trace is log10 of the error norm (exact zeros drawn at ZERO_LOG10)
    norm = np.linalg.norm(k.error, axis=1)
    log10 = entities["/estimators/kalman/log10_error"]
    want = np.where(norm > 0, np.log10(np.where(norm > 0, norm, 1.0)), rrd_entities.ZERO_LOG10)
    np.testing.assert_allclose(log10.values[:, 0], want[log10.k], rtol=1e-12)


def test_timelines_k_and_t(ks, ks_rrd) -> None:
    entities, _ = read_back(ks_rrd)
    y = entities["/log/y"]
    n = ks.log.samples
    np.testing.assert_array_equal(y.k, np.arange(n))  # noisy: every sample is a row
    np.testing.assert_array_equal(y.t_ns, np.arange(n) * 500_000_000)  # k * Ts, Ts = 0.5 s
    for entity, e in entities.items():
        np.testing.assert_array_equal(e.t_ns, e.k * 500_000_000, entity)


def test_the_log_time_timeline_is_the_logs_clock(ks, ks_rrd) -> None:
    """``log_time``: each row at its grid point's log time, the time the log itself stored
    for that sample (read from the log, not computed the writer's way)."""
    from mcap.reader import make_reader

    entities, _ = read_back(ks_rrd)
    with open(SAMPLES / "three-tank-KS.mcap", "rb") as fh:
        stored = np.array(
            [m.log_time for _, _, m in make_reader(fh).iter_messages(topics=["/plant/y"])]
        )
    n = ks.log.samples
    np.testing.assert_array_equal(entities["/log/y"].log_ns, stored[:n])
    for entity, e in entities.items():
        np.testing.assert_array_equal(e.log_ns, stored[e.k], entity)


def test_lean_rows_leave_no_long_gap(ks, ks_rrd) -> None:
    """No two logged rows further apart than a thousandth of the log on any entity, so
    the viewer draws a flat run flat at every zoom; the values are still exact."""
    entities, _ = read_back(ks_rrd)
    n = ks.log.samples
    for entity, e in entities.items():
        assert e.k[0] == 0 and e.k[-1] == n - 1, entity
        assert np.diff(e.k).max() <= (n - 1) / 1000, entity
    band = entities["/estimators/kalman/band"]
    want = np.hstack([ks.estimators["kalman"].band, -ks.estimators["kalman"].band])
    np.testing.assert_array_equal(band.latest_at(n), expected(want))


def test_constant_runs_are_thinned_losslessly(ks, ks_rrd) -> None:
    entities, _ = read_back(ks_rrd)
    k = ks.estimators["kalman"]
    band = entities["/estimators/kalman/band"]
    # the gain freezes at converged_at: after it the band is one value, held every
    # thousandth of the log
    assert k.trace.converged_at is not None
    held = _held_points(ks.log.samples)
    assert band.k.size <= k.trace.converged_at + 3 + held
    assert band.k[-1] == ks.log.samples - 1
    # the replica's error is exactly 0 from some k on
    assert entities["/estimators/replica/error"].k.size < 100 + held
    assert entities["/log/y"].k.size == ks.log.samples  # noisy: not thinned


def _held_points(n: int) -> int:
    """The most rows a constant run of ``n`` samples is held at: every ``floor((n - 1) /
    1000)`` samples, and the last."""
    return n // max(1, (n - 1) // 1000) + 2


def test_bulk_chunks(ks, ks_rrd) -> None:
    entities, _ = read_back(ks_rrd)
    # 4000 samples < one block: one chunk per entity, not one per sample
    assert ks.log.samples < rrd.BLOCK
    assert all(e.chunks == 1 for e in entities.values())


def test_text_document_holds_the_verdict(ks, ks_rrd) -> None:
    _, static = read_back(ks_rrd)
    doc = static[rrd_entities.VERDICT_ENTITY]
    text = doc["TextDocument:text"][0][0]
    assert doc["TextDocument:media_type"][0][0] == "text/markdown"
    assert text.startswith("# Confidentiality audit of three-tank-KS.mcap")
    assert "**Verdict: leaks.**" in text
    assert leak_sentence(ks.theory, ks.log.sample_time) in text
    assert "| `residual_ratio` |" in text
    assert "![" not in text  # no plots in the viewer's text


def test_blueprint_is_in_the_file(ks_rrd) -> None:
    reader = RrdReader(ks_rrd)
    (rec,) = reader.recordings()
    (bp,) = reader.blueprints()
    assert rec.application_id == bp.application_id == rrd.APPLICATION_ID
    views: dict[str, str] = {}
    queries: list[list[str]] = []
    timeline = play = None
    ranges: list[object] = []
    legends: list[bool] = []
    for chunk in reader.stream(store=bp):
        batch = chunk.to_record_batch()
        cols = batch.schema.names
        if "ViewBlueprint:display_name" in cols:
            name = batch.column("ViewBlueprint:display_name").to_pylist()[0][0]
            views[name] = batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
        if "ViewContents:query" in cols:
            queries.append(batch.column("ViewContents:query").to_pylist()[0])
        if "TimePanelBlueprint:timeline" in cols:
            timeline = batch.column("TimePanelBlueprint:timeline").to_pylist()[0][0]
        if "TimePanelBlueprint:play_state" in cols:
            play = batch.column("TimePanelBlueprint:play_state").to_pylist()[0][0]
        if "TimeAxis:view_range" in cols:
            ranges.append(batch.column("TimeAxis:view_range").to_pylist()[0][0])
        if "PlotLegend:visible" in cols:
            legends.append(batch.column("PlotLegend:visible").to_pylist()[0][0])
    assert views["verdict"] == "TextDocument"
    assert views["measurements y"] == "TimeSeries"
    for name in ("kalman", "observer"):
        assert views[f"{name}: error xc − x̂c and its ±√Σc(k) band"] == "TimeSeries"
        assert [f"/estimators/{name}/error", f"/estimators/{name}/band"] in queries
    assert views["replica: error xc − x̂c"] == "TimeSeries"
    assert ["/estimators/kalman/estimate", "/log/xc"] in queries
    assert timeline == "k"
    import inspect

    import rerun.blueprint as rrb

    if "play_state" in inspect.signature(rrb.TimePanel).parameters:
        assert play == 1  # PlayState.Paused: the viewer opens paused, not playing from k = 0
    else:  # the SDK's blueprint has no play state
        assert play is None
    # every time series view spans the whole log, k = 0 .. N - 1, its legend shown
    n_series = sum(kind == "TimeSeries" for kind in views.values())
    assert len(ranges) == len(legends) == n_series and all(legends)
    assert all(r == ranges[0] for r in ranges)


@pytest.mark.slow
def test_rerun_cli_verifies_the_file(ks_rrd, tmp_path) -> None:
    home = tmp_path / "home"  # the CLI writes an analytics id on first use: keep it here
    env = {
        **os.environ,
        "HOME": str(home),
        "XDG_CONFIG_HOME": str(home / "config"),
        "XDG_DATA_HOME": str(home / "data"),
        "XDG_CACHE_HOME": str(home / "cache"),
    }
    proc = subprocess.run(
        [str(RERUN), "rrd", "verify", str(ks_rrd)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


def test_diverged_estimates_and_gaps_write_no_infinity(ku, tmp_path) -> None:
    path = tmp_path / "ku.rrd"
    rrd.write_rrd(ku, path)
    entities, _ = read_back(path)
    n = ku.log.samples
    for entity, e in entities.items():
        assert np.all(np.isfinite(e.values[~e.empty])), entity
    replica = ku.estimators["replica"]
    at = replica.trace.diverged_at
    assert at is not None
    err = entities["/estimators/replica/error"]
    np.testing.assert_array_equal(err.latest_at(n), expected(replica.error))
    # after the overflow a gap, held as one every thousandth of the log
    assert err.empty[-1] and err.k.size <= at + 2 + _held_points(n)
    assert err.empty[err.k > at].all()
    est = entities["/estimators/replica/estimate"]
    np.testing.assert_array_equal(est.latest_at(n), expected(replica.trace.xc_hat))


def test_missing_samples_are_gaps(ks, tmp_path) -> None:
    y = np.array(ks.log.y)
    y[100:150] = np.nan
    y[2000] = np.nan
    log = dataclasses.replace(ks.log, y=y, missing_samples=51)
    res = audit(log, ks.model, FAST, log_path="gappy", theory=ks.theory)
    path = tmp_path / "gaps.rrd"
    rrd.write_rrd(res, path)
    entities, _ = read_back(path)
    ys = entities["/log/y"]
    # a gap is an empty batch at its first sample (and its last, the run being thinned),
    # held every thousandth of the log
    step = (log.samples - 1) // 1000
    gaps = {100, 149, 2000} | set(range(0, log.samples, step)) & set(range(100, 150))
    assert set(ys.k[ys.empty]) == gaps
    np.testing.assert_array_equal(ys.latest_at(log.samples), expected(y))
    innov = entities["/estimators/kalman/innovation"]
    assert set(innov.k[innov.empty]) == gaps
    np.testing.assert_array_equal(
        innov.latest_at(log.samples), expected(res.estimators["kalman"].trace.innovation)
    )


def test_unwritable_target_is_an_output_error(ks, tmp_path) -> None:
    with pytest.raises(OutputError, match="does not exist"):
        rrd.write_rrd(ks, tmp_path / "missing" / "x.rrd")
    target = tmp_path / "x.rrd"
    rrd.write_rrd(ks, target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.rrd"]  # no temp file left


# --- confaudit view -----------------------------------------------------------------------


def test_view_without_display_says_how(ks_rrd, monkeypatch, capsys) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(ks_rrd)]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1  # one paragraph
    assert "no display" in out and "rerun --web-viewer" in out and str(ks_rrd) in out


def test_view_spawns_the_viewer_on_a_display(ks_rrd, tmp_path, monkeypatch, capsys) -> None:
    seen = tmp_path / "argv.txt"
    viewer = tmp_path / "viewer"
    viewer.write_text(
        f"#!{sys.executable}\nimport sys\nopen({str(seen)!r}, 'w').write(sys.argv[1])\n"
    )
    viewer.chmod(0o755)
    monkeypatch.setenv("DISPLAY", ":99")
    assert main(["view", str(ks_rrd), "--viewer", str(viewer)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"opening {ks_rrd}")
    pid = int(out.rsplit("pid ", 1)[1].rstrip(")\n"))
    os.waitpid(pid, 0)  # our child: reap it
    assert seen.read_text() == str(ks_rrd)


@pytest.mark.parametrize("name", ["missing.rrd", "report.md", "fake.rrd"])
def test_view_bad_file_is_one_line_exit_2(name, tmp_path, capsys) -> None:
    path = tmp_path / name
    if name != "missing.rrd":
        path.write_text("# not a recording\n")
    assert main(["view", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err


def test_log_without_controller_state_records_the_actuator_error(ks, tmp_path) -> None:
    log = dataclasses.replace(ks.log, xc=None, n_xc=None)
    res = audit(log, ks.model, FAST, log_path="no-xc", theory=ks.theory)
    path = tmp_path / "no-xc.rrd"
    rrd.write_rrd(res, path)
    entities, static = read_back(path)
    assert "/log/xc" not in entities
    k = res.estimators["kalman"]
    assert k.error is None and k.actuator_error is not None
    assert "/estimators/kalman/error" not in entities
    got = entities["/estimators/kalman/actuator_error"].latest_at(log.samples)
    np.testing.assert_array_equal(got, expected(k.actuator_error))
    np.testing.assert_array_equal(
        entities["/estimators/kalman/estimate"].latest_at(log.samples), expected(k.trace.xc_hat)
    )
    text = static[rrd_entities.VERDICT_ENTITY]["TextDocument:text"][0][0]
    assert "the log has no controller state" in text


# --- detail: full, and the lean envelope of a long log -------------------------------------


def _rerun_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    home = tmp_path / "home"
    for var, sub in (("HOME", ""), ("XDG_CONFIG_HOME", "config"), ("XDG_DATA_HOME", "data")):
        monkeypatch.setenv(var, str(home / sub))


def test_full_detail_holds_every_sample(ks, tmp_path, monkeypatch) -> None:
    """``--rrd-detail full``: written while the (streaming) audit runs, every sample."""
    _rerun_home(tmp_path, monkeypatch)
    path = tmp_path / "full.rrd"
    log = SAMPLES / "three-tank-KS.mcap"
    assert (
        main(["audit", str(log), "--rrd", str(path), "--rrd-detail", "full", "--horizon", "20000"])
        == 0
    )
    entities, static = read_back(path)
    n = ks.log.samples
    k = ks.estimators["kalman"]
    checks = {
        "/log/y": ks.log.y,
        "/estimators/kalman/error": k.error,
        "/estimators/kalman/band": np.hstack([k.band, -k.band]),
        "/estimators/kalman/innovation": k.trace.innovation,
        "/estimators/replica/estimate": ks.estimators["replica"].trace.xc_hat,
    }
    for entity, array in checks.items():
        e = entities[entity]
        np.testing.assert_array_equal(e.k, np.arange(n), entity)  # every sample, no thinning
        np.testing.assert_array_equal(e.values, expected(array), entity)
    assert static[rrd_entities.VERDICT_ENTITY]["TextDocument:text"][0][0].startswith(
        "# Confidentiality audit"
    )
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".rrd") == ["full.rrd"]


def test_lean_detail_of_a_long_log_is_the_bucket_envelope(tmp_path) -> None:
    """More samples than buckets: each bucket's minimum at its first sample and its
    maximum at its last; a series that changes rarely keeps its every change exactly."""
    from confaudit.maths.decimate import BUCKETS
    from confaudit.model.file import bundled_model_path, load_model

    model = load_model(bundled_model_path("three-tank-KS"))
    n = 3 * BUCKETS + 17
    rng = np.random.default_rng(9)
    y = rng.standard_normal((n, 2))
    y[5000:5400] = np.nan  # a gap longer than a bucket
    res = audit(
        __import__("confaudit").logs.logdata.LogData.from_arrays(y, sample_time=0.5),
        model,
        FAST,
        log_path="long",
    )
    path = tmp_path / "long.rrd"
    rrd.write_rrd(res, path)
    entities, _ = read_back(path)
    d = res.series.log["y"]
    got = entities["/log/y"]
    edges = d.edges
    assert got.k.size <= 2 * (edges.size - 1)
    for b in range(edges.size - 1):
        seg = y[edges[b] : edges[b + 1]]
        rows = (got.k >= edges[b]) & (got.k < edges[b + 1])
        vals = got.values[rows]
        if np.isnan(seg).all():
            assert got.empty[rows].all()  # a gap stays a gap
            continue
        np.testing.assert_array_equal(np.nanmin(vals, axis=0), np.nanmin(seg, axis=0))
        np.testing.assert_array_equal(np.nanmax(vals, axis=0), np.nanmax(seg, axis=0))
    # the kalman's band froze: it is logged at its changes, exactly
    band = entities["/estimators/kalman/band"]
    want = np.hstack([res.estimators["kalman"].band, -res.estimators["kalman"].band])
    np.testing.assert_array_equal(band.latest_at(n), expected(want))
    assert band.k.size < 1000 + _held_points(n)  # it grew over the gap and froze again
    for entity, e in entities.items():
        assert np.diff(e.k).max() <= (n - 1) / 1000, entity


@pytest.mark.slow
def test_lean_recording_of_a_million_samples_is_small(tmp_path, monkeypatch) -> None:
    """A 10^6-sample audit's .rrd stays under 60 MB by default (the lean recording)."""
    _rerun_home(tmp_path, monkeypatch)
    from confaudit.model.file import bundled_model_path, load_model
    from confaudit.workflows.record import record

    log = tmp_path / "m.mcap"
    record(load_model(bundled_model_path("three-tank-KS")), log, steps=10**6, seed=2)
    out = tmp_path / "m.rrd"
    assert main(["audit", str(log), "--rrd", str(out)]) == 0
    assert out.stat().st_size <= 60 * 2**20, out.stat().st_size
    entities, _ = read_back(out)
    assert entities["/log/y"].k[-1] == 10**6 - 1  # the whole log is there


_THREADS = """
import os, sys
from pathlib import Path
from confaudit import api
from confaudit.outputs.rrd.write import write_rrd
root = Path(sys.argv[1])
api.record("three-tank-KS", root / "log.mcap", 200)
r = api.audit_log(root / "log.mcap", "three-tank-KS", horizon=1000)
counts = []
for i in range(12):
    write_rrd(r, root / f"{i}.rrd")
    counts.append(len(os.listdir("/proc/self/task")))  # the OS threads, Rust's too
print(*counts)
"""


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
def test_threads_do_not_grow_with_the_number_of_recordings(tmp_path: Path) -> None:
    """``batch --rrd`` writes one recording per log in one process: each recording's
    threads (its own and its blueprint's) end with it. Without the blueprint stream's
    disconnect, two threads more per recording (24 after 12)."""
    proc = subprocess.run(
        [sys.executable, "-c", _THREADS, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    counts = [int(c) for c in proc.stdout.split()]
    assert max(counts[2:]) <= counts[1], counts
    for i in range(12):
        assert RrdReader(tmp_path / f"{i}.rrd").blueprints(), i
