"""Hostile inputs that reached a traceback, a hang or another answer on one of two paths:
ROS 2 ``metadata.yaml`` numbers beyond 64 bits, ``.db3`` timestamps that are no log time,
odd bag file names, ROS 1 serialisation in a ROS 2 bag, an MCAP log whose stated ``t0_ns``
is negative, and a gap of 31 years between two samples.

The contract (docs/log-layout.md, "What the reader does with hostile or damaged input"):
every read ends, in bounded time and memory, with a result or one line and exit 2.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import zstandard
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from confaudit.cli._guard import StopSignals
from confaudit.errors import ModelError
from confaudit.limits import MAX_DB3_VALUE_BYTES, MAX_DECOMPRESSED_BAG_BYTES, MAX_LEVELS
from confaudit.logs.read import read_log
from confaudit.logs.rosbag2_db3 import parse_metadata_yaml
from confaudit.logs.stream import NotStreamable, read_streamed
from confaudit.maths.robustness import sweep
from confaudit.model.file import load_model
from hostile_fixtures import KS, run_cli
from readlog_fixtures import T0_NS, TS, model_toml, signals, write_log
from rosbag_fixtures import (
    STEPS,
    Format,
    grid_ns,
    loop,
    messages,
    ros2_bag_copy,
    store,
)

SAMPLE_KS = str(Path(__file__).parent.parent / "sample_logs" / "three-tank-KS.mcap")
KS_TOPICS = {"/plant/y": 2, "/plant/u": 2, "/controller/xc": 3}
U64 = (1 << 64) - 1


@pytest.fixture
def bag(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh copy of an intact ROS 2 bag directory (``tmp_path/bag``, ``bag.db3``)."""
    return ros2_bag_copy(tmp_path, tmp_path_factory.getbasetemp())


def _cut(db3: Path) -> None:
    data = db3.read_bytes()
    db3.write_bytes(data[: len(data) * 2 // 3])


def _sql(db3: Path, statement: str) -> None:
    con = sqlite3.connect(db3)
    try:
        con.execute(statement)
        con.commit()
    finally:
        con.close()


def _audit(bag: Path, *extra: str) -> tuple[int, dict[str, object] | None, str]:
    out = bag.parent / "out.json"
    ran = run_cli(["audit", bag, "--model", KS, "--json", out, "--force", *extra])
    doc = json.loads(out.read_text()) if ran.status == 0 else None
    return ran.status, doc, ran.line


# --- metadata.yaml numbers -----------------------------------------------------------------

_META_START = "starting_time:\n    nanoseconds_since_epoch: 1700000000000000000"
_META_DURATION = "duration:\n    nanoseconds: 199500000000"


@pytest.mark.parametrize("value", [10**30, U64 - 9, -5])
@pytest.mark.parametrize("key", ["start", "duration"])
def test_metadata_times_beyond_64_bits_are_no_times(key: str, value: int) -> None:
    doc = (
        "rosbag2_bagfile_information:\n  relative_file_paths: [a.db3]\n"
        "  starting_time: {nanoseconds_since_epoch: %s}\n  duration: {nanoseconds: %s}\n"
        "  files:\n  - {path: a.db3, message_count: 3, starting_time: "
        "{nanoseconds_since_epoch: %s}, duration: {nanoseconds: %s}}\n"
    )
    start, dur = (value, 100) if key == "start" else (1000, value)
    info = parse_metadata_yaml(doc % (start, dur, start, dur))
    for first, end in [(info.start_ns, None), *[(s[0], s[1]) for s in info.file_spans.values()]]:
        assert first is None or 0 <= first <= U64
        assert end is None or (first is not None and first <= end <= U64)
    if info.start_ns is not None and info.duration_ns is not None:
        assert info.start_ns + info.duration_ns <= U64
    if value == U64 - 9:
        assert info.file_spans["a.db3"][1] == U64  # the span ends at the top of the clock


@pytest.mark.parametrize("value", [str(10**30), str(U64 - 9), "-5"])
def test_a_damaged_bag_whose_metadata_times_overflow_is_read(bag: Path, value: str) -> None:
    meta = bag / "metadata.yaml"
    text = meta.read_text().replace("1700000000000000000", value)
    meta.write_text(text.replace("nanoseconds: 199500000000", f"nanoseconds: {value}"))
    _cut(bag / "bag.db3")
    status, _, line = _audit(bag)
    assert status in (0, 2), line  # run_cli: never a traceback


@pytest.mark.parametrize("listed", ["12345", "[]", "{a: 1}"])
def test_a_bag_whose_metadata_lists_no_file_is_salvaged(bag: Path, listed: str) -> None:
    meta = bag / "metadata.yaml"
    meta.write_text(
        meta.read_text().replace(
            "relative_file_paths:\n  - bag.db3", f"relative_file_paths: {listed}"
        )
    )
    status, doc, line = _audit(bag)
    assert status == 0, line
    assert doc is not None and doc["samples"] == 400


def test_a_bag_without_metadata_whose_file_has_a_superscript_number(bag: Path) -> None:
    (bag / "metadata.yaml").unlink()
    (bag / "bag.db3").rename(bag / "bag_\u00b2.db3")
    status, doc, line = _audit(bag)
    assert status == 0, line
    assert doc is not None and doc["samples"] == 400


@pytest.mark.parametrize("cut", [False, True])
def test_ros1_serialisation_in_a_ros2_bag_is_one_line(bag: Path, cut: bool) -> None:
    _sql(bag / "bag.db3", "UPDATE topics SET serialization_format = 'ros1'")
    if cut:
        _cut(bag / "bag.db3")
    status, _, line = _audit(bag)
    assert status == 2 and "/plant/y" in line, line


#: Times of rows 1..150 (50 per topic) that are no log time: REAL values 1e4 times larger (above
#: 2^63), and negative ones.
_BAD_TIMES = {
    "real-above-2^63": "timestamp * 1e4",
    "negative": "-timestamp",
}


@pytest.mark.parametrize("cut", [False, True])
@pytest.mark.parametrize("times", list(_BAD_TIMES), ids=list(_BAD_TIMES))
def test_timestamps_that_are_no_log_time_are_dropped_by_both_readers(
    bag: Path, times: str, cut: bool
) -> None:
    _sql(bag / "bag.db3", f"UPDATE messages SET timestamp = {_BAD_TIMES[times]} WHERE id <= 150")
    if cut:
        _cut(bag / "bag.db3")
    status, doc, line = _audit(bag)
    assert status == 0, line
    assert doc is not None
    notes = doc["damage"]["notes"]  # type: ignore[index]
    assert any("150 messages whose time is no unsigned 64-bit" in n for n in notes), notes


def test_metadata_that_is_a_device_is_named(bag: Path) -> None:
    meta = bag / "metadata.yaml"
    meta.unlink()
    meta.symlink_to("/dev/zero")  # read only: never an output
    (bag / "bag.db3").rename(bag / "x.db3")  # no .db3 named after the directory
    status, _, line = _audit(bag)
    assert status == 2 and "metadata.yaml is not a regular file" in line, line


# --- MCAP: a negative stated t0, a gap of 31 years ------------------------------------------

YEARS_31 = 31 * 365 * 86400 * 10**9


def test_a_negative_stated_t0_is_ignored(tmp_path: Path) -> None:
    log = tmp_path / "neg.mcap"
    write_log(log, signals(100, 1, KS_TOPICS), t0_ns=0, stated_t0="-5")
    (tmp_path / "m.toml").write_text(model_toml())
    ran = run_cli(["audit", log, "--model", tmp_path / "m.toml"])
    assert ran.status == 0, ran.err
    assert read_log(log).info.t0_ns == 0  # type: ignore[attr-defined]


def _gap_log(path: Path, at: int = 500, n: int = 1000) -> Path:
    write_log(
        path,
        signals(n, 1, KS_TOPICS),
        times=lambda k: T0_NS + round(k * TS * 1e9) + (YEARS_31 if k >= at else 0),
    )
    return path


def test_a_gap_of_31_years_is_not_a_grid_to_fill(tmp_path: Path) -> None:
    log = _gap_log(tmp_path / "gap.mcap")
    with pytest.raises(NotStreamable, match="gap of more than"):
        read_streamed(log)  # refused at once, never 2e9 rows of NaN
    (tmp_path / "m.toml").write_text(model_toml())
    out = tmp_path / "gap.json"
    ran = run_cli(["audit", log, "--model", tmp_path / "m.toml", "--json", out], seconds=60)
    assert ran.status == 0, ran.err
    doc = json.loads(out.read_text())
    assert doc["samples"] == 500
    assert doc["damage"]["dropped_messages"]["outside_grid"] == 1500


def test_a_batch_over_a_folder_with_a_31_year_gap_ends(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    _gap_log(logs / "gap.mcap")
    (tmp_path / "m.toml").write_text(model_toml())
    ran = run_cli(
        ["batch", logs, "--model", tmp_path / "m.toml", "--out", tmp_path / "out"], seconds=120
    )
    assert ran.status == 0, ran.err


# --- zstd: compressed bags read in bounded memory -------------------------------------------

#: ``confaudit ARGS`` in a Python that writes its peak RSS (KiB, ``VmHWM`` of this process
#: image alone) to the file ``argv[1]``.
_PEAK_SCRIPT = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from confaudit.cli import main
    try:
        status = main(sys.argv[2:])
    finally:
        status_lines = Path("/proc/self/status").read_text().splitlines()
        peak = next(int(s.split()[1]) for s in status_lines if s.startswith("VmHWM:"))
        Path(sys.argv[1]).write_text(str(peak))
    sys.exit(status)
    """
)


def _peak_run(
    args: list[str | Path], work: Path, **env: str
) -> tuple[subprocess.CompletedProcess[str], float]:
    """``confaudit ARGS`` in a child (``env`` added to its environment): its outcome and
    its peak RSS in MiB."""
    peak = work / "peak"
    proc = subprocess.run(
        [sys.executable, "-c", _PEAK_SCRIPT, str(peak), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        # interpreted kernels: the peak is the reader's, not numba compiling a kernel
        env={**os.environ, "CONFAUDIT_KERNELS": "python", **env},
    )
    return proc, int(peak.read_text()) / 1024


def _compressed_bag(root: Path, mode: str) -> Path:
    """The K_S loop as a ROS 2 bag written by rosbags with zstd ``mode`` compression."""
    model = load_model(KS)
    fmt: Format = "ros2"
    channels = messages(fmt, "multiarray", loop(model), model.sample_time)
    ts = store(fmt)
    path = root / f"zstd-{mode}"
    w = Writer2(path, version=9)
    w.set_compression(getattr(CompressionMode, mode), CompressionFormat.ZSTD)
    with w:
        conns = [(w.add_connection(t, m, typestore=ts), m, f) for t, m, f in channels]
        for k in range(STEPS):
            for conn, m, f in conns:
                w.write(conn, grid_ns(k, model.sample_time), ts.serialize_cdr(f(k), m))
    return path


def _zeros_frame(size: int, *, stated: bool) -> bytes:
    """One zstd frame of ``size`` zero bytes (its size in the header when ``stated``)."""
    c = zstandard.ZstdCompressor(level=1).compressobj(size=size if stated else -1)
    block = bytes(64 << 20)
    parts = [c.compress(block[: min(len(block), size - at)]) for at in range(0, size, len(block))]
    return b"".join([*parts, c.flush()])


@pytest.mark.parametrize("mode", ["FILE", "MESSAGE"])
def test_an_intact_compressed_bag_reads_as_the_plain_one(
    bag: Path, tmp_path: Path, mode: str
) -> None:
    zbag = _compressed_bag(tmp_path, mode)
    plain, squeezed = read_log(bag), read_log(zbag)
    assert squeezed.samples == plain.samples == STEPS
    np.testing.assert_array_equal(squeezed.y, plain.y)
    assert squeezed.damage.notes == ()
    if mode == "FILE":
        assert not list(zbag.glob("*.db3")) and list(zbag.glob("*.db3.zstd"))


@pytest.mark.parametrize("stated", [True, False])
def test_a_file_compressed_bomb_is_refused_in_bounded_memory(tmp_path: Path, stated: bool) -> None:
    zbag = _compressed_bag(tmp_path, "FILE")
    (part,) = zbag.glob("*.db3.zstd")
    bomb = _zeros_frame(MAX_DECOMPRESSED_BAG_BYTES + (256 << 20), stated=stated)
    assert len(bomb) < 200_000
    part.write_bytes(bomb)
    tmpdir = tmp_path / "tmpdir"
    tmpdir.mkdir()
    proc, peak = _peak_run(["audit", zbag, "--model", KS], tmp_path, TMPDIR=str(tmpdir))
    assert proc.returncode == 2, proc.stderr
    assert "decompresses to more than the 1024 MiB" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    # stated: refused from the frame header; unstated: at the bound, not at 1.25 GiB + copies
    assert peak < (400 if stated else 1024 + 400), peak
    assert not list(tmpdir.iterdir())


def test_message_compressed_bombs_stop_at_the_bag_budget(tmp_path: Path) -> None:
    zbag = _compressed_bag(tmp_path, "MESSAGE")
    (db3,) = zbag.glob("*.db3")
    bomb = _zeros_frame(MAX_DB3_VALUE_BYTES + (16 << 20), stated=False)
    _sql_args(db3, "UPDATE messages SET data = ?", (bomb,))
    start = time.monotonic()
    proc, peak = _peak_run(["audit", zbag, "--model", KS], tmp_path)
    took = time.monotonic() - start
    assert proc.returncode == 2, proc.stderr
    assert "zstd payloads decompresses to more than" in proc.stderr, proc.stderr
    # 1200 payloads of 272 MiB each: the budget ends the read after four or five of them
    assert peak < 900 and took < 120, (peak, took)


def test_one_payload_beyond_the_value_bound_is_undecodable(tmp_path: Path) -> None:
    zbag = _compressed_bag(tmp_path, "MESSAGE")
    (db3,) = zbag.glob("*.db3")
    bomb = _zeros_frame(MAX_DB3_VALUE_BYTES + (16 << 20), stated=True)
    _sql_args(db3, "UPDATE messages SET data = ? WHERE id = 4", (bomb,))
    log = read_log(zbag)
    assert log.samples == STEPS
    assert log.damage.undecodable_messages == 1


def _sql_args(db3: Path, statement: str, args: tuple[object, ...]) -> None:
    con = sqlite3.connect(db3)
    try:
        con.execute(statement, args)
        con.commit()
    finally:
        con.close()


# --- robustness: counts of levels; a second stop signal ------------------------------------


@pytest.mark.parametrize(
    "option", [["--levels", ",".join(["0.01"] * 101)], ["--identify", ",".join(["50"] * 101)]]
)
def test_robustness_lists_beyond_the_count_bound_are_exit_2(option: list[str]) -> None:
    ran = run_cli(["robustness", KS, *option])
    assert ran.status == 2 and f"at most {MAX_LEVELS} values" in ran.line, ran.line


def test_the_sweep_refuses_too_many_levels_from_the_api() -> None:
    with pytest.raises(ModelError, match="at most 100 values"):
        sweep(load_model(KS), levels=(0.01,) * (MAX_LEVELS + 1), draws=1)


def _interrupted(stop: StopSignals) -> None:
    with stop:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1)  # the handler runs here


def test_stop_signals_after_the_first_are_ignored_until_restored() -> None:
    stop = StopSignals()
    with pytest.raises(KeyboardInterrupt):
        _interrupted(stop)
    assert stop.status == 130
    os.kill(os.getpid(), signal.SIGINT)  # during the shutdown: ignored
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(0.05)
    stop.restore()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_stop_signal_during_shutdown_still_exits_130() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "confaudit", "robustness", KS, "--draws", "10000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "CONFAUDIT_KERNELS": "python"},
    )
    time.sleep(8.0)  # start-up done (a loaded machine too): in the study
    proc.send_signal(signal.SIGINT)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
        time.sleep(0.002)
        proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["confaudit robustness: interrupted by SIGINT: stopped"], err


def test_an_idl_definition_3000_modules_deep_is_one_line(bag: Path) -> None:
    depth = 3000
    idl = "module m {\n" * depth + "struct Float64MultiArray { double x; };\n" + "};\n" * depth
    con = sqlite3.connect(bag / "bag.db3")
    try:
        assert con.execute("SELECT count(*) FROM message_definitions").fetchone()[0] > 0
        con.execute(
            "UPDATE message_definitions SET encoding = 'ros2idl', encoded_message_definition = ?",
            (idl,),
        )
        con.commit()
    finally:
        con.close()
    status, _, line = _audit(bag)
    assert status in (0, 2), line


# --- .rrd recordings: a file-size limit; batch --rrd over many logs ------------------------

_FSIZE = """
import resource, sys
resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))
from confaudit.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("detail", ["lean", "full"])
def test_an_rrd_write_beyond_a_file_size_limit_is_one_line(tmp_path: Path, detail: str) -> None:
    out = tmp_path / "out" / "a.rrd"
    out.parent.mkdir()
    home = tmp_path / "home"
    proc = subprocess.run(
        [sys.executable, "-c", _FSIZE, "audit", SAMPLE_KS, "--rrd", out, "--rrd-detail", detail],
        capture_output=True,
        text=True,
        timeout=300,
        env={
            **{k: v for k, v in os.environ.items() if k != "RUST_LOG"},
            "CONFAUDIT_KERNELS": "python",
            "HOME": str(home),
            "XDG_CACHE_HOME": str(home / "cache"),
            "XDG_DATA_HOME": str(home / "data"),
        },
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "cannot write" in lines[0], proc.stderr
    assert "\x1b" not in proc.stderr  # no coloured log line of the SDK's Rust side
    assert list(out.parent.iterdir()) == []


def _threads() -> int:
    status = Path("/proc/self/status").read_text().splitlines()
    return int(next(s.split()[1] for s in status if s.startswith("Threads:")))


def test_rrd_recordings_release_their_data_threads(tmp_path: Path) -> None:
    """Each recording's batcher and file sink end once it is written; the blueprint's
    own stream in rerun 0.47 keeps two threads per recording that no public call ends
    (measured: four per recording before)."""
    from confaudit.outputs.rrd.write import write_rrd
    from confaudit.workflows.audit_file import audit_file, load_audit_model

    result = audit_file(SAMPLE_KS, model=load_audit_model(KS))
    write_rrd(result, tmp_path / "warm.rrd")  # the SDK's own threads start once
    before = _threads()
    n = 6
    for i in range(n):
        write_rrd(result, tmp_path / f"{i}.rrd")
    assert _threads() - before <= 2 * n + 2, (before, _threads())


# --- message definitions: each parsed once, messages of bounded length -----------------------


def test_a_definition_shared_by_topics_is_parsed_and_registered_once(
    bag: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The three topics of the bag share one definition: one parse and one generated
    typestore, not two parses and a registration per topic."""
    import rosbags.typesys
    from rosbags.typesys.store import Typestore

    from confaudit.logs import fields

    calls = {"parse": 0, "register": 0}
    parse, register = rosbags.typesys.get_types_from_msg, Typestore.register

    def counted_parse(*a: object, **k: object) -> object:
        calls["parse"] += 1
        return parse(*a, **k)  # type: ignore[arg-type]

    def counted_register(self: Typestore, *a: object, **k: object) -> object:
        calls["register"] += 1
        return register(self, *a, **k)  # type: ignore[arg-type]

    fields._parsed.cache_clear()
    fields._DECODERS.clear()
    monkeypatch.setattr(rosbags.typesys, "get_types_from_msg", counted_parse)
    monkeypatch.setattr(Typestore, "register", counted_register)
    log = read_log(bag)
    assert log.samples == STEPS
    assert calls == {"parse": 1, "register": 1}, calls


def test_a_definition_of_4000_scalar_fields_is_one_short_line(tmp_path: Path) -> None:
    from confaudit.errors import LogError
    from confaudit.limits import MAX_DEFINITION_LINES
    from confaudit.logs import fields

    n = 4000  # within the bound on a definition's declarations: its fields are listed
    assert n <= MAX_DEFINITION_LINES
    text = "".join(f"float64 f{i}\n" for i in range(n))
    with pytest.raises(LogError) as exc:
        fields.ros2_plan("/t", "pkg/msg/Big", text, None)
    line = str(exc.value)
    assert "f0, f1" in line and f"and {n - 12} more" in line and len(line) < 400, line


def test_connection_ids_beyond_16_bits_are_counted(tmp_path: Path) -> None:
    """A ROS 1 bag's connection ids are 32-bit: a bag of more than 65,535 topics has ids past
    MCAP's 16 bits, which the message count by channel once assumed (a traceback). A real bag
    of 70,002 connections takes rosbags minutes to write, so the ids of a small bag's scan are
    moved past 2^16; the counts must follow them."""
    import dataclasses

    from confaudit.logs.rosbag import read_bag
    from confaudit.logs.sources.scanned import ScanSource
    from rosbag_fixtures import ros1_bag

    path, _ = ros1_bag(tmp_path)
    scan = read_bag("rosbag1", path)
    before = [(c.id, c.topic, c.messages) for c in ScanSource(scan, "rosbag1").channels()]
    assert sum(m for _, _, m in before) > 0
    shift = 70_000
    scan.channels = {
        i + shift: dataclasses.replace(c, id=c.id + shift) for i, c in scan.channels.items()
    }
    for block in scan.blocks:
        block.table.channel[:] += shift
    after = [(c.id - shift, c.topic, c.messages) for c in ScanSource(scan, "rosbag1").channels()]
    assert after == before
