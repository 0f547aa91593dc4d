"""ROS bags as they are: the K_S loop as a ROS 2 sqlite3 bag and a ROS 1 bag audits to the
verdict and the numbers of the MCAP log of the same data; cut bags are salvaged.

Bags are written by rosbags' own writers (rosbag2 version 9 sqlite3, rosbag1 with small
chunks); the reference is the MCAP log that :func:`confaudit.logs.write.write_arrays`
writes of the same simulated samples.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Reader as Reader1

from confaudit.audit.core import AuditResult
from confaudit.errors import LogError
from confaudit.logs.read import TopicField, read_log
from confaudit.logs.rosbag1_walk import walk_bag
from confaudit.model.records import Model
from confaudit.workflows.audit_file import Selection, audit_file
from rosbag_fixtures import (
    STEPS,
    Format,
    Layout,
    bag_of_loop,
    loop,
    measurement_topics,
    write_mcap,
)

LAYOUTS: tuple[Layout, ...] = ("multiarray", "float64", "temperature")
FORMATS: tuple[Format, ...] = ("ros2", "ros1")
#: What an audit found, without where the log came from (its path, its channels' names).
_FINDINGS = (
    "verdict",
    "samples",
    "missing_samples",
    "t0_ns",
    "sample_time",
    "estimators",
    "consistency",
    "model_matches_log",
    "has_controller_state",
    "has_actuator",
)


@pytest.fixture(scope="module")
def data(model_ks: Model, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("bags")
    sig = loop(model_ks)
    ref = tmp / "loop.mcap"
    write_mcap(ref, sig, model_ks)
    bags = {
        (fmt, layout): bag_of_loop(tmp, fmt, layout, sig, model_ks.sample_time)
        for fmt in FORMATS
        for layout in LAYOUTS
    }
    return {"sig": sig, "ref": ref, "bags": bags, "tmp": tmp}


def _audit(path: Path, model: Model, layout: Layout = "multiarray", **sel: Any) -> AuditResult:
    topics = tuple(TopicField(t) for t in measurement_topics(layout))
    selection = Selection(measurement=topics, **sel)
    return audit_file(path, model=(model, "K_S"), selection=selection, keep_traces=True)


def _findings(result: AuditResult) -> dict[str, Any]:
    doc = result.to_json()
    return {k: doc[k] for k in _FINDINGS}


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("fmt", FORMATS)
def test_bag_audits_like_the_mcap_log(
    data: dict[str, Any], model_ks: Model, fmt: Format, layout: Layout
) -> None:
    ref = _audit(data["ref"], model_ks)
    got = _audit(data["bags"][fmt, layout], model_ks, layout)
    assert _findings(got) == _findings(ref)
    # the same samples, bit for bit
    sig = data["sig"]
    assert np.array_equal(got.log.y, sig["y"])
    assert got.log.xc is not None and np.array_equal(got.log.xc, sig["xc"])
    assert got.log.u is not None and np.array_equal(got.log.u, sig["u"])
    assert not got.log.damage.damaged
    assert got.log.profile == fmt
    assert ref.theory.verdict.value == "leaks"


def test_lone_float_fields_are_taken_and_said(data: dict[str, Any], model_ks: Model) -> None:
    got = _audit(data["bags"]["ros1", "temperature"], model_ks, "temperature")
    meas = [s for s in got.log.sources if s.role == "measurement"]
    assert [(s.topic, s.field, s.field_inferred) for s in meas] == [
        ("/tank/t0", "temperature", True),
        ("/tank/h1", "data", True),
    ]
    assert meas[0].labels == ("temperature",) and meas[0].units == ("°C",)
    doc = got.to_json()
    assert doc["sources"][0]["field"] == "temperature"
    assert doc["sources"][0]["field_inferred"] is True


def test_ros2_bag_directory_without_metadata_yaml(data: dict[str, Any], tmp_path: Path) -> None:
    """A recording that never closed its bag has no metadata.yaml: its .db3 is read."""
    bag = tmp_path / "loop-ros2-multiarray"
    shutil.copytree(data["bags"]["ros2", "multiarray"], bag)
    (bag / "metadata.yaml").unlink()
    log = read_log(bag)
    assert np.array_equal(log.y, data["sig"]["y"])
    assert not log.damage.damaged and not log.damage.summary_intact
    # a folder that merely holds bags is not a bag
    with pytest.raises(LogError, match="not a ROS 2 bag"):
        read_log(tmp_path)


@pytest.mark.parametrize("given", ["directory", "db3", "db3 alone"])
def test_ros2_bag_as_directory_or_database(
    data: dict[str, Any], tmp_path: Path, given: str
) -> None:
    bag = data["bags"]["ros2", "multiarray"]
    (db3,) = bag.glob("*.db3")
    path = bag if given == "directory" else db3
    if given == "db3 alone":  # without its metadata.yaml
        path = tmp_path / "alone.db3"
        shutil.copy(db3, path)
    log = read_log(path)
    assert np.array_equal(log.y, data["sig"]["y"])
    assert not log.damage.damaged


def _cut(src: Path, dst: Path, fraction: float) -> Path:
    raw = src.read_bytes()
    dst.write_bytes(raw[: int(len(raw) * fraction)])
    return dst


def test_cut_db3_is_salvaged_and_reported(
    data: dict[str, Any], model_ks: Model, tmp_path: Path
) -> None:
    bag = tmp_path / "cut"
    shutil.copytree(data["bags"]["ros2", "multiarray"], bag)
    (db3,) = bag.glob("*.db3")
    _cut(db3, db3, 0.6)
    result = _audit(bag, model_ks)
    log, d = result.log, result.log.damage
    assert d.damaged and d.truncated
    assert d.chunks_total is not None and 0 < d.chunks_lost < d.chunks_total
    assert any("SQLite" in n for n in d.notes)
    # metadata.yaml says how long the bag was: the lost tail is missing, not absent
    assert log.samples == STEPS
    ((k0, k1),) = d.missing_ranges
    assert k1 == STEPS and 0 < k0 < STEPS
    sig = data["sig"]
    assert np.array_equal(log.y[:k0], sig["y"][:k0])
    assert np.isnan(log.y[k0:]).all()
    assert result.theory.verdict.value == "leaks"
    doc = result.to_json()
    assert doc["damaged"] is True and doc["damage"]["truncated"] is True


def test_cut_bag_is_salvaged_and_reported(
    data: dict[str, Any], model_ks: Model, tmp_path: Path
) -> None:
    src = data["bags"]["ros1", "multiarray"]
    with Reader1(src) as r:
        chunks = len(r.chunk_infos)
    assert chunks > 3
    path = _cut(src, tmp_path / "cut.bag", 0.6)
    result = _audit(path, model_ks)
    log, d = result.log, result.log.damage
    assert d.damaged and d.truncated and not d.summary_intact
    assert d.chunks_total == chunks  # the bag header still says how many it was closed with
    assert 0 < d.chunks_lost < chunks
    assert any("truncated" in n for n in d.notes)
    n = log.samples
    assert 0 < n < STEPS
    assert np.array_equal(log.y, data["sig"]["y"][:n])
    assert result.to_json()["damaged"] is True


def test_damaged_chunk_inside_a_bag_is_a_gap(data: dict[str, Any], tmp_path: Path) -> None:
    """A chunk whose bytes are overwritten is lost; the intact index places the gap."""
    src = data["bags"]["ros1", "multiarray"]
    with Reader1(src) as r:
        info = r.chunk_infos[2]
        (y_conn,) = [c.id for c in r.connections if c.topic == "/plant/y"]
    raw = bytearray(src.read_bytes())
    at = info.pos + 200
    raw[at : at + 64] = b"\xff" * 64
    path = tmp_path / "hole.bag"
    path.write_bytes(bytes(raw))
    log = read_log(path)
    d = log.damage
    assert d.damaged and not d.truncated and d.chunks_lost == 1
    assert log.samples == STEPS
    assert len(d.missing_ranges) == 1
    (k0, k1), ts_ns = d.missing_ranges[0], 0.5e9
    # the lost chunk's measurements, and only they, are missing
    assert k1 - k0 == info.connection_counts[y_conn]
    assert round((info.start_time - log.t0_ns) / ts_ns) <= k0
    assert k1 - 1 <= round((info.end_time - log.t0_ns) / ts_ns)
    usable = log.usable
    assert np.array_equal(log.y[usable], data["sig"]["y"][usable])


def test_salvage_walk_of_an_intact_bag_equals_rosbags_reader(data: dict[str, Any]) -> None:
    """The salvage reader, on an intact bag, gives exactly what rosbags' reader gives."""
    src = data["bags"]["ros1", "temperature"]
    walked = walk_bag(src.read_bytes())
    assert not walked.damaged and walked.summary_intact
    with Reader1(src) as r:
        topic_of = {c.id: c.topic for c in r.connections}
        expect = sorted((t, topic_of[c.id], bytes(raw)) for c, t, raw in r.messages())
        assert walked.chunks_total == len(r.chunk_infos)
    got = sorted(
        (t, walked.connections[c].topic, p)
        for c, t, p in zip(walked.conn, walked.times, walked.payloads, strict=True)
    )
    assert got == expect


@pytest.mark.parametrize(
    ("name", "content", "pattern"),
    [
        ("empty.bag", b"", "empty file"),
        ("junk.bag", b"not a bag at all", "not a ROS 1 bag"),
        ("junk.db3", b"not a database" * 20, "not an SQLite database"),
        ("short.bag", b"#ROSBAG V2", "cut after 10 bytes"),
    ],
)
def test_what_is_no_bag_is_one_clear_error(
    tmp_path: Path, name: str, content: bytes, pattern: str
) -> None:
    (tmp_path / name).write_bytes(content)
    with pytest.raises(LogError, match=pattern):
        read_log(tmp_path / name)


def test_publish_time_of_a_bag_is_refused(data: dict[str, Any]) -> None:
    with pytest.raises(LogError, match="no publish time") as exc:
        read_log(data["bags"]["ros1", "multiarray"], clock="publish")
    assert exc.value.parameter == "clock"


def test_header_time_without_header_is_refused(data: dict[str, Any]) -> None:
    with pytest.raises(LogError, match="no header.stamp"):
        read_log(data["bags"]["ros2", "multiarray"], clock="header")


# -- time as the robot saw it ------------------------------------------------------------------

_STAMPED = (
    "std_msgs/Header header\nfloat64[] data\n"
    "================================================================================\n"
    "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    "================================================================================\n"
    "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)


def _delays(steps: int, ts: float, seed: int) -> np.ndarray:
    """Transport delays between 0 and 0.9 Ts, varying message to message (ns)."""
    return np.random.default_rng(seed).uniform(0.0, 0.9 * ts * 1e9, steps).astype(np.int64)


def _stamped_mcap(path: Path, sig: dict[str, np.ndarray], ts: float, delay: np.ndarray) -> None:
    """An MCAP log (mcap_ros2's writer) whose header stamps are the sampling instants and
    whose log times are when the messages arrived: stamp + a varying delay."""
    from mcap_ros2.writer import Writer as Ros2Writer

    from rosbag_fixtures import grid_ns

    with open(path, "wb") as fh:
        w = Ros2Writer(fh, chunk_size=4096)
        schema = w.register_msgdef("tank_msgs/msg/Stamped", _STAMPED)
        for k in range(sig["y"].shape[0]):
            stamp = grid_ns(k, ts)
            for topic, key in (("/plant/y", "y"), ("/plant/u", "u"), ("/controller/xc", "xc")):
                msg = {
                    "header": {
                        "stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9},
                        "frame_id": "tank",
                    },
                    "data": sig[key][k].tolist(),
                }
                t = stamp + int(delay[k])
                w.write_message(topic, schema, msg, log_time=t, publish_time=stamp, sequence=k)
        w.finish()


def _stamped_bag(path: Path, sig: dict[str, np.ndarray], ts: float, delay: np.ndarray) -> None:
    """A ROS 1 bag of the two sensors only, a Temperature and a Float64, recorded late by
    ``delay``; the Temperature header holds the sampling instant."""
    from rosbag_fixtures import grid_ns, messages, write_bag

    channels = [c for c in messages("ros1", "temperature", sig, ts) if c[0].startswith("/tank")]
    write_bag(path, "ros1", channels, lambda _t, k: grid_ns(k, ts) + int(delay[k]), len(delay))


def test_header_time_aligns_a_delayed_log_and_log_time_shows_false_gaps(
    data: dict[str, Any], model_ks: Model, tmp_path: Path
) -> None:
    ts = model_ks.sample_time
    sig = data["sig"]
    delay = _delays(STEPS, ts, seed=3)
    path = tmp_path / "delayed.mcap"
    _stamped_mcap(path, sig, ts, delay)
    ref = _audit(data["ref"], model_ks)

    good = _audit(path, model_ks, clock="header")
    assert _findings(good) == _findings(ref)
    assert np.array_equal(good.log.y, sig["y"]) and good.log.missing_samples == 0
    j = good.log.time_jitter
    assert j is not None and (j.clock, j.rms_s, j.max_s) == ("header", 0.0, 0.0)
    assert good.to_json()["time_jitter"] == {"clock": "header", "rms_s": 0.0, "max_s": 0.0}
    # publish_time holds the stamps too (the writer set it so): the same grid
    assert np.array_equal(read_log(path, clock="publish").y, sig["y"])

    # on arrival times the median spacing is Ts only within its jitter's standard error:
    # the model's sample time stands, and the grid shows the false gaps
    arrival = _audit(path, model_ks, clock="log")
    assert (arrival.log.sample_time, arrival.log.sample_time_source) == (ts, "model")
    assert arrival.log.missing_samples > 0
    wrong = _audit(path, model_ks, clock="log", sample_time=ts)
    assert wrong.log.missing_samples > 0  # gaps that the loop never had
    assert any("share a grid point" in n for n in wrong.log.damage.notes)
    assert not wrong.log.damage.damaged  # nothing is wrong with the file
    jw = wrong.log.time_jitter
    assert jw is not None and jw.clock == "log"
    # the arrival times scatter around their grid points by up to Ts/2
    assert 0.1 * ts < jw.rms_s and jw.max_s <= ts / 2 + 1e-9
    rows = np.isfinite(wrong.log.y).all(axis=1)
    assert not np.array_equal(wrong.log.y[rows], sig["y"][: rows.sum()])


def test_header_time_of_a_ros1_bag(data: dict[str, Any], model_ks: Model, tmp_path: Path) -> None:
    """Temperature's header stamp aligns its topic; the Float64 topic has no header."""
    ts = model_ks.sample_time
    delay = _delays(STEPS, ts, seed=4)
    path = tmp_path / "delayed.bag"
    _stamped_bag(path, data["sig"], ts, delay)
    log = read_log(path, measurement=[TopicField("/tank/t0")], clock="header")
    assert np.array_equal(log.y[:, 0], data["sig"]["y"][:, 0])
    assert log.missing_samples == 0
    late = read_log(path, measurement=[TopicField("/tank/t0")], clock="log")
    assert late.missing_samples > 0
    with pytest.raises(LogError, match="no header.stamp"):
        read_log(path, measurement=[TopicField("/tank/h1")], clock="header")


# -- a folder of bags ---------------------------------------------------------------------------


def test_batch_audits_a_folder_of_bags(data: dict[str, Any], tmp_path: Path) -> None:
    """Bags of every kind below one directory: each is one log (a bag directory is not
    searched for its .db3), resumed by content, redone when the channels change."""
    import contextlib
    import io
    import json

    from confaudit.cli import main

    folder = tmp_path / "robot"
    (folder / "day2").mkdir(parents=True)
    shutil.copytree(data["bags"]["ros2", "multiarray"], folder / "run1")
    shutil.copy(data["bags"]["ros1", "multiarray"], folder / "day2" / "run2.bag")
    (db3,) = data["bags"]["ros2", "multiarray"].glob("*.db3")
    shutil.copy(db3, folder / "day2" / "run3.db3")
    shutil.copy(data["ref"], folder / "run4.mcap")
    out = tmp_path / "out"
    args = ["batch", str(folder), "--out", str(out), "--model", "three-tank-KS", "--jobs", "1"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*args, "--horizon", "2000", "--strict"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    rows = {Path(r["log"]).name: r for r in summary["rows"]}
    assert set(rows) == {"run1", "run2.bag", "run3.db3", "run4.mcap"}
    verdicts = {
        json.loads((out / f"{n}.json").read_text())["verdict"]
        for n in ("run1", "run2", "run3", "run4")
    }
    assert verdicts == {"leaks"}
    docs = [json.loads((out / f"{n}.json").read_text()) for n in ("run1", "run2", "run3")]
    ref = json.loads((out / "run4.json").read_text())
    for doc in docs:
        assert doc["estimators"] == ref["estimators"]
    # unchanged content: skipped; a bag directory's content is its files'
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert main([*args, "--horizon", "2000"]) == 0
    assert "4 skipped" in printed.getvalue() or "skipped 4" in printed.getvalue()
    (folder / "run1" / "metadata.yaml").write_text(
        (folder / "run1" / "metadata.yaml").read_text() + "\n"
    )
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert main([*args, "--horizon", "2000"]) == 0
    assert "3 skipped" in printed.getvalue() or "skipped 3" in printed.getvalue()


def test_multiarray_conversion_is_rosbags_ros1_to_cdr() -> None:
    """The byte-level shortcut for Float64MultiArray gives rosbags' own conversion."""
    from rosbags.typesys import Stores, get_typestore

    from confaudit.logs.rosbag import _multiarray_ros1_to_cdr

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    name = "std_msgs/msg/Float64MultiArray"
    dims = [T["std_msgs/msg/MultiArrayDimension"](label="rows", size=2, stride=2)]
    convert = _multiarray_ros1_to_cdr(ts, name)
    rng = np.random.default_rng(2)
    for dim in ([], dims):
        for n in (0, 1, 5):
            layout = T["std_msgs/msg/MultiArrayLayout"](dim=dim, data_offset=3)
            raw = bytes(
                ts.serialize_ros1(T[name](layout=layout, data=rng.standard_normal(n)), name)
            )
            assert convert(raw) == bytes(ts.ros1_to_cdr(raw, name))
    assert convert(b"\x00" * 5) == b""  # not a message: undecodable


@pytest.mark.parametrize("fmt", FORMATS)
def test_identify_reads_bags(data: dict[str, Any], fmt: Format) -> None:
    """``identify`` fits the same controller from a bag as from the MCAP log."""
    from confaudit.workflows.identify_log import identify_log

    ref = identify_log(data["ref"]).to_json()
    got = identify_log(data["bags"][fmt, "multiarray"]).to_json()
    for key in ("samples", "Ac", "Bc", "Cc", "Dc", "residual_state", "condition_number"):
        assert got[key] == ref[key], key
