"""PX4 ULog files read through the log-source seam: the values held to pyulog's own arrays
on real logs (sample_logs/ulog, from pyulog's test folder), topics at several rates, the
logging dropouts, the info and parameters in the audit JSON, an audit and a batch from the
command line, a cut file reported, and garbage with the ULog magic refused with a LogError."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from pyulog import ULog

from align_refs import hold, rate_stats
from confaudit.cli import main
from confaudit.errors import LogError
from confaudit.logs.read import TopicField, read_log
from confaudit.logs.sources import detect, open_source
from confaudit.logs.sources.base import ULOG_MAGIC

ULOGS = Path(__file__).parent.parent / "sample_logs" / "ulog"
SMALL = ULOGS / "sample_log_small.ulg"
APPENDED = ULOGS / "sample_appended_multiple.ulg"

MODEL = (Path(__file__).parent / "data" / "ulog" / "roll-rate-toy.toml").read_text()


@pytest.mark.parametrize(
    ("path", "topic", "name", "multi_id", "field"),
    [
        (SMALL, "sensor_combined", "sensor_combined", 0, "gyro_rad[0]"),
        (SMALL, "actuator_controls_0", "actuator_controls_0", 0, "control[2]"),
        (SMALL, "vehicle_rates_setpoint", "vehicle_rates_setpoint", 0, "roll"),
        (SMALL, "battery_status.1", "battery_status", 1, "voltage_v"),
        (SMALL, "battery_status.0", "battery_status", 0, "voltage_v"),
        (APPENDED, "sensor_combined", "sensor_combined", 0, "gyro_rad[1]"),
    ],
)
def test_values_and_times_are_pyulogs(
    path: Path, topic: str, name: str, multi_id: int, field: str
) -> None:
    ref = ULog(str(path)).get_dataset(name, multi_id)
    series = open_source(path).series(topic, field, clock="log", allow_fast=True)
    np.testing.assert_array_equal(series.values[:, 0], ref.data[field].astype(np.float64))
    np.testing.assert_array_equal(series.times, ref.data["timestamp"].astype(np.int64) * 1000)


def test_an_array_base_name_is_its_columns() -> None:
    ref = ULog(str(SMALL)).get_dataset("sensor_combined")
    s = open_source(SMALL).series("sensor_combined", "gyro_rad", clock="log", allow_fast=True)
    expect = np.column_stack([ref.data[f"gyro_rad[{i}]"] for i in range(3)]).astype(np.float64)
    np.testing.assert_array_equal(s.values, expect)
    assert s.labels == ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]")


def test_topics_fields_and_clocks_refused_in_one_line() -> None:
    src = open_source(SMALL)
    assert detect(SMALL).format.name == "ulog"
    assert "battery_status" in src.topics() and "battery_status.1" in src.topics()
    with pytest.raises(LogError, match=r"no field 'gyro' \(fields there: gyro_rad\[0\]"):
        src.series("sensor_combined", "gyro", clock="log", allow_fast=True)
    with pytest.raises(LogError, match="name a field"):
        src.series("sensor_combined", None, clock="log", allow_fast=True)
    with pytest.raises(LogError, match="no header time"):
        src.series("sensor_combined", "gyro_rad[0]", clock="header", allow_fast=True)
    with pytest.raises(LogError, match="topic nothing is not in the log"):
        read_log(SMALL, measurement=[TopicField("nothing", "x")])


def test_channels_count_every_message() -> None:
    ref = ULog(str(SMALL))
    counts = {c.topic: c.messages for c in open_source(SMALL).channels()}
    for d in ref.data_list:
        topic = d.name if d.multi_id == 0 else f"{d.name}.{d.multi_id}"
        assert counts[topic] == len(d.data["timestamp"])


def test_topics_at_several_rates_on_the_measurement_grid() -> None:
    """Each topic at its own rate: the gyro at about 205 Hz sets the grid, the rates
    setpoint at about 51 Hz and the actuator at about 400 Hz are held onto it (the latest
    message of each grid point), as the loop reference of the stated rule does."""
    ts = 0.004888
    log = read_log(
        SMALL,
        measurement=[TopicField("sensor_combined", "gyro_rad[0]")],
        actuator=TopicField("actuator_controls_0", "control[0]"),
        controller_state=TopicField("vehicle_rates_setpoint", "roll"),
        sample_time=ts,
    )
    ref = ULog(str(SMALL))
    gyro = ref.get_dataset("sensor_combined").data
    t = gyro["timestamp"].astype(np.int64) * 1000
    k = np.rint((t - log.t0_ns) / (ts * 1e9)).astype(np.int64)
    np.testing.assert_array_equal(log.y[k, 0], gyro["gyro_rad[0]"].astype(np.float64))
    assert log.samples == k.max() + 1
    assert log.xc is not None and log.u is not None
    for column, topic, field in (
        (log.xc[:, 0], "vehicle_rates_setpoint", "roll"),
        (log.u[:, 0], "actuator_controls_0", "control[0]"),
    ):
        data = ref.get_dataset(topic).data
        times = [int(v) * 1000 for v in data["timestamp"]]
        rows = np.array(hold(times, log.t0_ns, ts * 1e9, log.samples))
        want = np.where(rows >= 0, data[field].astype(np.float64)[np.maximum(rows, 0)], np.nan)
        assert column.tobytes() == want.tobytes(), topic
        s = next(s for s in log.sources if s.topic == topic)
        stats = rate_stats(times)
        assert s.alignment == "hold" and s.duplicates == 0
        assert (s.dropouts, s.dropout_messages) == (stats["dropouts"], stats["dropout_messages"])
        assert s.period_s == pytest.approx(stats["period_s"], rel=1e-12)
        assert s.missing_samples == int(np.isnan(column).sum())
    act = next(s for s in log.sources if s.role == "actuator")
    n_act = len(ref.get_dataset("actuator_controls_0").data["timestamp"])
    assert act.messages == n_act
    # the faster actuator: the messages no grid point takes are unused, not dropped
    assert act.unused > 0 and act.unused + act.outside + len(set(rows[rows >= 0])) == n_act
    assert log.damage.duplicate_messages == 0


def test_dropouts_are_lost_spans_at_the_loggers_time() -> None:
    ref = ULog(str(SMALL))
    assert [d.duration for d in ref.dropouts] == [30]
    damage = open_source(SMALL).damage()
    assert damage.damaged and not damage.truncated
    (span,) = damage.lost_spans
    # pyulog stamps it with the largest timestamp seen (a stale `mission` message at
    # 1194 s); the logger lost it at the start, before the first gyro sample
    first = int(ref.get_dataset("sensor_combined").data["timestamp"][0])
    assert abs(span.start_time - ref.start_timestamp * 1000) < 1e6  # within 1 ms of the start
    assert span.start_time <= first * 1000
    assert span.end_time - span.start_time == 30_000_000
    assert span.channels == frozenset()
    assert "1 logging dropouts (30 ms in all)" in damage.notes[0]


def test_info_and_parameters_are_metadata() -> None:
    ref = ULog(str(SMALL))
    meta = dict(open_source(SMALL).metadata())
    assert meta["ulog.info"]["sys_name"] == "PX4"
    assert meta["ulog.info"]["ver_sw"] == ref.msg_info_dict["ver_sw"]
    assert meta["ulog.info"]["ver_hw"] == "CUBEPILOT_CUBEORANGE"
    params = meta["ulog.parameters"]
    assert len(params) == len(ref.initial_parameters)
    for name, value in ref.initial_parameters.items():
        assert float(params[name]) == pytest.approx(value, rel=1e-7)
    assert float(params["MC_ROLLRATE_P"]) == np.float32(ref.initial_parameters["MC_ROLLRATE_P"])


@pytest.fixture
def model(tmp_path: Path) -> Path:
    path = tmp_path / "rate.toml"
    path.write_text(MODEL)
    return path


def test_audit_from_the_command_line(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "a.json"
    args = ["audit", str(SMALL), "--measurement", "sensor_combined:gyro_rad[0]"]
    args += ["--actuator", "actuator_controls_0:control[0]", "--model", str(model)]
    args += ["--report", str(tmp_path / "r.md")]
    status = main([*args, "--sample-time", "0.004888", "--json", str(out)])
    assert status == 0
    recorder = "PX4 v1.11.2_w_rc_sysid on CUBEPILOT_CUBEORANGE (NuttX); 980 parameters"
    assert f"  recorder: {recorder}" in capsys.readouterr().out.splitlines()
    assert f"| recorder | {recorder} |" in (tmp_path / "r.md").read_text()
    doc = json.loads(out.read_text())
    assert doc["verdict"] in ("leaks", "private", "partially private")
    assert doc["damaged"] is True and doc["sample_time"] == 0.004888
    assert [s["topic"] for s in doc["sources"]] == ["sensor_combined", "actuator_controls_0"]
    meta = doc["log_metadata"]
    assert meta["ulog.info"]["sys_name"] == "PX4"
    assert "MC_ROLLRATE_P" in meta["ulog.parameters"]
    assert any("logging dropouts" in n for n in doc["damage"]["notes"])


def test_identify_reads_a_ulog(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["identify", str(SMALL), "--measurement", "sensor_combined:gyro_rad[0]"]
    args += ["--actuator", "actuator_controls_0:control[0]", "--from-io", "--order", "1"]
    status = main([*args, "--sample-time", "0.004888", "-o", str(tmp_path / "m.toml")])
    out, err = capsys.readouterr()
    assert status == 0, err
    assert (tmp_path / "m.toml").exists()
    assert "realized the controller from y and u" in out


def test_batch_discovers_a_ulg(tmp_path: Path, model: Path) -> None:
    folder = tmp_path / "flights"
    folder.mkdir()
    (folder / "flight.ulg").write_bytes(SMALL.read_bytes())
    out = tmp_path / "out"
    args = ["batch", str(folder), "--out", str(out), "--jobs", "1", "--model", str(model)]
    args += ["--measurement", "sensor_combined:gyro_rad[0]", "--sample-time", "0.004888"]
    assert main(args) == 0
    rows = json.loads((out / "summary.json").read_text())["rows"]
    assert [Path(r["log"]).name for r in rows] == ["flight.ulg"]
    assert rows[0].get("error") is None


def test_import_says_audit_reads_ulog_directly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["import", str(SMALL), "-o", str(tmp_path / "x.mcap")])
    _, err = capsys.readouterr()
    assert status == 2 and not (tmp_path / "x.mcap").exists()
    (line,) = err.strip().splitlines()
    assert "a log (PX4 ULog (.ulg)), not an array file: audit it directly" in line


@pytest.mark.parametrize("keep", [0.999, 0.6, 0.2])
def test_a_cut_file_is_reported_not_raised(tmp_path: Path, keep: float) -> None:
    data = SMALL.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: int(len(data) * keep)])
    try:
        damage = open_source(cut).damage()
    except LogError:
        return  # cut before any data of a topic: refused in one line
    assert damage.damaged and damage.truncated
    assert any("the file is cut" in n for n in damage.notes)


def test_a_cut_file_through_the_audit(tmp_path: Path, model: Path) -> None:
    data = SMALL.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) * 3 // 4])
    out = tmp_path / "a.json"
    args = ["audit", str(cut), "--measurement", "sensor_combined:gyro_rad[0]"]
    args += ["--model", str(model), "--sample-time", "0.004888", "--json", str(out)]
    assert main(args) == 0
    doc = json.loads(out.read_text())
    assert doc["damaged"] and doc["damage"]["truncated"]


def test_a_header_cut_short_is_a_log_error(tmp_path: Path) -> None:
    for n in (7, 12):
        path = tmp_path / f"h{n}.ulg"
        path.write_bytes(SMALL.read_bytes()[:n])
        with pytest.raises(LogError):
            read_log(path)


def test_a_file_pyulog_loops_on_is_refused(tmp_path: Path) -> None:
    """Bytes overwritten among the definitions, then the file cut: pyulog steps back
    further than it read, forever; the guard refuses it in one line."""
    junk = bytes.fromhex(
        "9681f4a1336aa2140d0597a3e6c8a0cc2020a2e939806ef0b6845d6a9d657eb8298f2de52ead74c79d"
        "15a75fa29b7dab332f7d70"
    )
    data = bytearray(SMALL.read_bytes()[:60_000])
    data[16 + 24_790 : 16 + 24_790 + len(junk)] = junk
    path = tmp_path / "loop.ulg"
    path.write_bytes(bytes(data))
    with pytest.raises(LogError, match="loop.ulg: an unreadable ULog file .*without end"):
        open_source(path)


@seed(2207)
@settings(
    max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    body=st.one_of(
        st.binary(max_size=400),
        st.tuples(st.integers(0, 180_000), st.binary(min_size=1, max_size=64)),
    )
)
def test_bytes_with_the_ulog_magic_raise_only_log_errors(
    tmp_path: Path, body: bytes | tuple[int, bytes]
) -> None:
    if isinstance(body, tuple):  # a real file with bytes overwritten somewhere
        at, junk = body
        data = bytearray(SMALL.read_bytes()[:200_000])  # definitions, then data
        data[16 + at : 16 + at + len(junk)] = junk
        blob = bytes(data)
    else:
        blob = ULOG_MAGIC + body
    path = tmp_path / "fuzz.ulg"
    path.write_bytes(blob)
    with contextlib.suppress(LogError):  # anything else fails the test
        read_log(path, measurement=[TopicField("sensor_combined", "gyro_rad[0]")])
