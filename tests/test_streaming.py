"""The streaming reader and audit against the in-memory ones, to the last bit.

Every log here is read twice, by :func:`confaudit.logs.read.read_log` (the whole file in
memory) and by :func:`confaudit.logs.stream.read_streamed` (one pass, bounded memory,
rows collected), and the two :class:`LogData` must agree in every field, the arrays
bitwise; and audited twice, by ``audit_file`` streaming and in memory
(``keep_traces=True``), whose JSON documents must be equal. The logs: the sample logs,
windows, other topics, foreign encodings and layouts, gaps, damage of every kind
(hypothesis cuts and flips), a controller-only model, no ``xc``, no ``u``; and a log that
cannot be streamed (log times that go back), which must fall back to memory.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from confaudit.audit.core import AuditOptions
from confaudit.errors import LogError
from confaudit.logs.logdata import LogData, TopicField
from confaudit.logs.read import read_log
from confaudit.logs.stream import NotStreamable, read_streamed
from confaudit.logs.write import write_arrays
from confaudit.maths.theory import TheoryOptions
from confaudit.model.file import bundled_model_path, load_model, save_model
from confaudit.model.records import Controller, Model
from confaudit.workflows.audit_file import Selection, audit_file, load_audit_model
from readlog_fixtures import log_bytes, signals

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs"
FAST = AuditOptions(theory=TheoryOptions(horizon=20_000))
audit_file_module = importlib.import_module("confaudit.workflows.audit_file")


def same_log(a: LogData, b: LogData) -> None:
    """Every field equal; arrays bitwise (NaN where NaN)."""
    for f in dataclasses.fields(LogData):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert (x is None) == (y is None), f.name
            if x is not None:
                assert x.shape == y.shape and x.tobytes() == y.tobytes(), f.name
        else:
            assert x == y, f.name


def both(path: Path, *, may_refuse: bool = False, **options: Any) -> None:
    """The two readers agree on ``path`` (both raise the same error, or give one log).

    ``may_refuse``: a damaged file whose chunks the salvage recovers out of order (the
    summary's index finds one after the walk) may be refused by the stream, which the
    audit then reads into memory."""
    try:
        want = read_log(path, **options)
    except LogError as exc:
        refused = str(exc)
    else:
        refused = None
    if refused is not None:
        with pytest.raises((LogError, NotStreamable)) as info:
            read_streamed(path, **options)
        if not (may_refuse and info.type is NotStreamable):
            assert str(info.value) == refused
        return
    try:
        got = read_streamed(path, **options)
    except NotStreamable:
        assert may_refuse
        return
    same_log(got, want)


def audits_agree(path: Path, *, streams: bool = True, **kw: Any) -> dict[str, Any]:
    """The streaming and the in-memory audit give the same JSON; it is returned."""
    mem = audit_file(path, keep_traces=True, **kw).to_json()
    if streams:
        real = audit_file_module._in_memory
        try:
            audit_file_module._in_memory = _no_fallback  # type: ignore[assignment]
            got = audit_file(path, **kw).to_json()
        finally:
            audit_file_module._in_memory = real  # type: ignore[assignment]
    else:
        got = audit_file(path, **kw).to_json()
    assert got == mem
    assert audit_file(path, traces=False, **kw).to_json() == mem  # the JSON needs no traces
    return got


def _no_fallback(*args: Any) -> Any:
    raise AssertionError("the streaming audit fell back to memory")


# --- the sample logs and their options -------------------------------------------------------


@pytest.mark.parametrize("path", sorted(SAMPLES.glob("*.mcap")), ids=lambda p: p.stem)
def test_sample_logs(path: Path) -> None:
    both(path)
    audits_agree(path, options=FAST)


@pytest.mark.parametrize(
    "kw",
    [
        {"start": 100.0, "end": 600.0},
        {"start": 1999.0},
        {"end": 0.0},
        {"measurement": [TopicField("/plant/x")]},
        {"measurement": [TopicField("/plant/y"), TopicField("/plant/u")]},
        {"sample_time": 0.5},
        {"sample_time": 0.25},
        {"model_sample_time": 1.0},
        {"start": 5000.0},
    ],
    ids=str,
)
def test_reader_options(kw: dict[str, Any]) -> None:
    # on a grid finer than the log's rate, xc and u are held between their messages:
    # aligned in memory, not streamed
    both(SAMPLES / "three-tank-KS.mcap", may_refuse=kw == {"sample_time": 0.25}, **kw)


def test_windowed_and_controller_only_audits(tmp_path: Path) -> None:
    ks = SAMPLES / "three-tank-KS.mcap"
    audits_agree(ks, options=FAST, selection=Selection(start=100.0, end=600.0))
    audits_agree(ks, options=FAST, selection=Selection(start=1500.0))
    c = load_model(bundled_model_path("three-tank-KS")).controller
    only = tmp_path / "ctrl.toml"
    save_model(Model(0.5, Controller(c.A, c.B), name="replica only"), only)
    audits_agree(ks, options=FAST, model=load_audit_model(only))
    est = AuditOptions(theory=FAST.theory, estimators=("kalman",), cross_check=300)
    audits_agree(ks, options=est)


# --- foreign layouts, gaps, missing channels --------------------------------------------------


@pytest.mark.parametrize("encoding", ["protobuf", "ros2", "json"])
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("chunked", [True, False])
def test_foreign_encodings_and_layouts(
    tmp_path: Path, encoding: str, compression: str, chunked: bool
) -> None:
    sig = signals(700, seed=4)
    path = tmp_path / "f.mcap"
    path.write_bytes(
        log_bytes(sig, encoding=encoding, compression=compression, chunked=chunked, chunk_size=4000)  # type: ignore[arg-type]
    )
    both(path)
    both(path, start=30.0, end=200.0)
    both(path, allow_fast=False)


def test_without_metadata_attachment_or_crcs(tmp_path: Path) -> None:
    sig = signals(900, seed=8)
    path = tmp_path / "bare.mcap"
    path.write_bytes(
        log_bytes(sig, attach_model=False, metadata=False, crcs=False, chunk_size=3000)
    )
    both(path)
    both(path, model_sample_time=0.5)
    both(path, model_sample_time=0.7)  # refuted by the spacing: a second pass


@pytest.mark.parametrize("drop", [["/controller/xc"], ["/plant/u"], ["/controller/xc", "/plant/u"]])
def test_logs_without_xc_or_u(tmp_path: Path, drop: list[str]) -> None:
    model = load_model(bundled_model_path("three-tank-KS"))
    from confaudit.maths.simulate import simulate

    run = simulate(model, 3000, 2)
    arrays = {"y": run.y, "u": run.u, "x": run.x, "xc": run.xc}
    for topic in drop:
        arrays.pop({"/controller/xc": "xc", "/plant/u": "u"}[topic])
    path = tmp_path / "partial.mcap"
    with open(path, "wb") as fh:
        write_arrays(fh, arrays, sample_time=0.5, model=model)
    both(path)
    audits_agree(path, options=FAST)


def test_gaps_and_nonfinite_samples(tmp_path: Path) -> None:
    model = load_model(bundled_model_path("three-tank-KS"))
    from confaudit.maths.simulate import simulate

    run = simulate(model, 5000, 3)
    y = np.array(run.y)
    y[100:160] = np.nan
    y[2000, 1] = np.inf
    y[4990:] = np.nan
    xc = np.array(run.xc)
    xc[300:310] = np.nan
    path = tmp_path / "gaps.mcap"
    with open(path, "wb") as fh:
        write_arrays(fh, {"y": y, "u": run.u, "xc": xc}, sample_time=0.5, model=model)
    both(path)
    doc = audits_agree(path, options=FAST)
    assert doc["missing_samples"] == 60 + 1 + 10
    both(path, start=50.0, end=2495.0)


# --- damage ------------------------------------------------------------------------------------


@functools.cache
def _damaged_base() -> bytes:
    return log_bytes(signals(400, seed=21), chunk_size=1500)


def _from_bytes(tmp_path: Path, raw: bytes, name: str = "d.mcap") -> Path:
    path = tmp_path / name
    path.write_bytes(raw)
    return path


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.data())
def test_cuts(tmp_path: Path, data: st.DataObject) -> None:
    raw = _damaged_base()
    cut = data.draw(st.integers(8, len(raw)))
    both(_from_bytes(tmp_path, raw[:cut]), may_refuse=True)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.data())
def test_flipped_bytes(tmp_path: Path, data: st.DataObject) -> None:
    raw = bytearray(_damaged_base())
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(8, len(raw) - 1))
        raw[at] ^= data.draw(st.integers(1, 255))
    both(_from_bytes(tmp_path, bytes(raw)), may_refuse=True)


def test_damaged_sample_log_audits(tmp_path: Path) -> None:
    raw = (SAMPLES / "three-tank-KS.mcap").read_bytes()
    cut = _from_bytes(tmp_path, raw[: int(len(raw) * 0.6)], "cut.mcap")
    both(cut)
    audits_agree(cut, options=FAST)
    flipped = bytearray(raw)
    flipped[len(raw) // 3] ^= 0x5A
    hit = _from_bytes(tmp_path, bytes(flipped), "hit.mcap")
    both(hit)
    audits_agree(hit, options=FAST)


# --- what does not stream ----------------------------------------------------------------------


def test_log_times_that_go_back_fall_back_to_memory(tmp_path: Path) -> None:
    sig = signals(300, seed=5)
    raw = log_bytes(sig, chunk_size=2000)
    path = _from_bytes(tmp_path, raw)
    # the same messages with the first chunk's samples written last: times go back
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        msgs = [(ch, m) for _, ch, m in reader.iter_messages(log_time_order=False)]
    late = msgs[40:] + msgs[:40]
    back = tmp_path / "back.mcap"
    with open(back, "wb") as out:
        w = Writer(out, chunk_size=2000)
        w.start()
        assert summary is not None
        (schema,) = summary.schemas.values()
        sid = w.register_schema(schema.name, schema.encoding, schema.data)
        ids = {
            c.topic: w.register_channel(c.topic, c.message_encoding, sid)
            for c in summary.channels.values()
        }
        for ch, m in late:
            w.add_message(ids[ch.topic], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    with pytest.raises(NotStreamable):
        read_streamed(back, sample_time=0.5)
    want = read_log(back, sample_time=0.5)
    assert want.samples == 300


def _jittery_log(path: Path, n: int, ts: float, stated: str | None, seed: int = 1) -> None:
    """A log whose log times jitter (a real clock): far more distinct spacings than the
    streaming reader counts one by one."""
    from mcap.writer import Writer

    from confaudit.logs.schemas import Encoding, channel_encoding

    rng = np.random.default_rng(seed)
    enc = channel_encoding(Encoding.PROTOBUF)
    times = (np.arange(n) * ts * 1e9 + rng.integers(-200_000, 200_000, n)).astype(np.int64)
    times += 1_700_000_000_000_000_000
    y = rng.standard_normal((n, 2))
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=64 * 1024)
        w.start()
        sid = w.register_schema(enc.schema_name, enc.schema_encoding, enc.schema_data)
        ch = w.register_channel("/plant/y", enc.message_encoding, sid)
        for t, payload in zip(times.tolist(), enc.encode(y), strict=True):
            w.add_message(ch, t, payload, t, 0)
        if stated is not None:
            w.add_metadata("confaudit", {"sample_time": stated})
        w.finish()


@pytest.mark.parametrize("stated", ["0.01", "0.0125", None])
def test_jittery_log_times(tmp_path: Path, stated: str | None) -> None:
    """Thousands of distinct spacings: a stated sample time that the median spacing
    bears out is checked in one pass from the counts around it; one it refutes, or none,
    needs the exact median, and the stream leaves the log to the in-memory reader."""
    path = tmp_path / "jitter.mcap"
    _jittery_log(path, 30_000, 0.01, stated)
    want = read_log(path)
    if stated == "0.01":
        same_log(read_streamed(path), want)
        assert want.sample_time_source == "metadata"
    else:
        with pytest.raises(NotStreamable):
            read_streamed(path)
    same_log(read_streamed(path, sample_time=0.01), read_log(path, sample_time=0.01))


def test_agreeing_spacings_are_the_readers() -> None:
    from confaudit.logs.assemble import SAMPLE_TIME_RTOL
    from confaudit.logs.streamgrid import agreeing_spacings

    for ts in (0.5, 0.01, 1e-3, 0.1, 1 / 3, 2.5e-5, 7.0):
        lo, hi = agreeing_spacings(ts)
        for d in (lo - 1, lo, (lo + hi) // 2, hi, hi + 1):
            agrees = not abs(ts - d / 1e9) > SAMPLE_TIME_RTOL * ts
            assert agrees == (lo <= d <= hi), (ts, d)


# --- hostile timelines against the one pass -------------------------------------------------------


def _rewritten(src: Path, dst: Path, change: Any) -> Path:
    """``src`` written again by the ``mcap`` library with every message's log time and
    payload passed through ``change(i, topic, log_time, data) -> (log_time, data) | None``
    (``None`` drops it); metadata and attachments kept."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        msgs = [(ch, m) for _, ch, m in reader.iter_messages(log_time_order=False)]
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        attachments = [(a.name, a.media_type, a.data) for a in reader.iter_attachments()]
    with open(dst, "wb") as out:
        w = Writer(out, chunk_size=4096)
        w.start()
        sids = {
            sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        ids = {
            c.id: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id])
            for c in summary.channels.values()
        }
        for i, (ch, m) in enumerate(msgs):
            got = change(i, ch.topic, m.log_time, m.data)
            if got is not None:
                w.add_message(ids[ch.id], got[0], got[1], got[0], m.sequence)
        for name, data in metadata:
            w.add_metadata(name, data)
        for name, media, data in attachments:
            w.add_attachment(0, 0, name, media, data)
        w.finish()
    return dst


@functools.cache
def _hostile_base(t0: int = 1_700_000_000_000_000_000) -> bytes:
    import tempfile

    from confaudit.workflows.record import record

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "base.mcap"
        record(load_model(bundled_model_path("three-tank-KS")), p, steps=3000, t0_ns=t0)
        return p.read_bytes()


def _case(tmp_path: Path, name: str) -> Path:
    base = tmp_path / "base.mcap"
    if name == "across 2^63":
        t0 = (1 << 63) - 1000 * 500_000_000
        base.write_bytes(_hostile_base(t0))
        return base
    base.write_bytes(_hostile_base())
    step = 500_000_000  # three-tank-KS: Ts = 0.5 s
    t0 = 1_700_000_000_000_000_000

    def y_at(topic: str, t: int, *ks: int) -> bool:
        return topic == "/plant/y" and (t - t0) // step in ks and (t - t0) % step == 0

    def forged_far(i: int, topic: str, t: int, data: bytes) -> tuple[int, bytes]:
        # one measurement 10^7 samples late: a second timeline, outside the grid
        return (t + 10**7 * step if y_at(topic, t, 1000) else t), data

    def forged_phase(i: int, topic: str, t: int, data: bytes) -> tuple[int, bytes] | None:
        # the first measurement 0.45 samples early: the others' phase wins
        return (t - int(0.45 * step) if y_at(topic, t, 0) else t), data

    def wrong_width(i: int, topic: str, t: int, data: bytes) -> tuple[int, bytes]:
        # three measurements of another width: missing samples, by the majority width
        return t, (three if y_at(topic, t, 200, 400, 600) else data)

    from confaudit.logs.schemas import Encoding, channel_encoding

    (three,) = channel_encoding(Encoding.PROTOBUF).encode(np.array([[1.0, 2.0, 3.0]]))

    change = {"far": forged_far, "phase": forged_phase, "width": wrong_width}[name]
    return _rewritten(base, tmp_path / f"{name}.mcap", change)


@pytest.mark.parametrize("name", ["across 2^63", "far", "phase", "width"])
def test_hostile_timelines_give_the_in_memory_result(tmp_path: Path, name: str) -> None:
    """Whatever one pass cannot place as the in-memory reader does, it leaves to it: the
    audit is the same either way; a log whose first message is off the phase still
    streams (the phase is the median of the first messages')."""
    path = _case(tmp_path, name)
    both(path, may_refuse=name != "phase")
    got = audits_agree(path, streams=name == "phase", options=FAST)
    assert got["samples"] == 3000
    if name == "far":
        assert got["damage"]["dropped_messages"]["outside_grid"] == 1
    if name == "width":
        assert got["damage"]["dropped_messages"]["undecodable"] == 3
        assert got["missing_samples"] == 3


def test_a_sparse_measurement_topic_beside_a_dense_one_streams(tmp_path: Path) -> None:
    """Fewer first measurements than the phase is taken from, among many chunks of another
    topic: the grid is planned after a bounded number of chunks, not at the end of the
    file, and the result is the in-memory reader's."""
    from mcap.writer import Writer

    from confaudit.logs.schemas import Encoding, channel_encoding

    rng = np.random.default_rng(3)
    enc = channel_encoding(Encoding.PROTOBUF)
    step, n = 500_000_000, 300
    path = tmp_path / "sparse.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=2048)
        w.start()
        sid = w.register_schema(enc.schema_name, enc.schema_encoding, enc.schema_data)
        y = w.register_channel("/plant/y", enc.message_encoding, sid)
        imu = w.register_channel("/imu", enc.message_encoding, sid)
        noise = enc.encode(rng.standard_normal((50, 3)))
        for k, payload in enumerate(enc.encode(rng.standard_normal((n, 2)))):
            t = 1_000_000_000 + k * step
            w.add_message(y, t, payload, t, 0)
            for i, other in enumerate(noise):
                w.add_message(imu, t + i * 1000, other, t + i * 1000, 0)
        w.add_metadata("confaudit", {"sample_time": "0.5"})
        w.finish()
    want = read_log(path)
    assert want.samples == n and want.damage.chunks_total > 100
    import confaudit.logs.stream as stream_module

    held: list[int] = []
    announce = stream_module.LogStream._announce

    def watched(self: Any, *, done: bool) -> None:
        held.append(len(self.buffered))
        announce(self, done=done)

    stream_module.LogStream._announce = watched  # type: ignore[method-assign]
    try:
        same_log(read_streamed(path), want)
    finally:
        stream_module.LogStream._announce = announce  # type: ignore[method-assign]
    assert max(held) <= stream_module._PLAN_BLOCKS  # never the whole file held
