"""Channels at different rates on one grid (``--grid``, ``--align``), and ``import
--time-column``: held to the loop references of :mod:`align_refs`."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import Writer

from align_refs import hold, nearest, rate_stats
from confaudit.cli import main
from confaudit.cli._channels import add_channel_options, selection
from confaudit.errors import LogError
from confaudit.logs.read import TopicField, read_log, read_log_bytes
from confaudit.logs.stream import NotStreamable, read_streamed
from confaudit.workflows.audit_file import Selection, read_options, read_streaming

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def three_rates(seed: int = 4) -> dict[str, list[int]]:
    """Log times of a gyro at 250 Hz with two dropouts, a setpoint at about 84 Hz with
    jitter and one dropout, and an actuator at 50 Hz whose intervals are 20 or 24 ms."""
    rng = np.random.default_rng(seed)
    gyro = [T0 + 4 * MS * k for k in range(800) if not (100 <= k < 105 or 400 <= k < 412)]
    step = 1e9 / 84
    sp, t = [], T0 + 2 * MS
    for i in range(260):
        t += round(step + rng.uniform(-2.5, 2.5) * MS)
        if not 120 <= i < 123:
            sp.append(t)
    act, t = [], T0 + 1 * MS
    while t < T0 + 3_300 * MS:
        act.append(t)
        t += 24 * MS if rng.random() < 0.3 else 20 * MS
    return {"/imu": gyro, "/setpoint": sp, "/motor": act}


def write_log(times: dict[str, list[int]]) -> bytes:
    """An MCAP file (the mcap library's writer, json messages in file = time order); the
    value of message ``i`` of a topic is ``i`` (the reference can tell which was taken)."""
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=4096)
    w.start()
    ids = {topic: w.register_channel(topic, "json", 0) for topic in times}
    events = sorted((t, topic, i) for topic, ts in times.items() for i, t in enumerate(ts))
    for t, topic, i in events:
        w.add_message(ids[topic], t, json.dumps({"data": [float(i)]}).encode(), t)
    w.finish()
    return buf.getvalue()


CHANNELS: dict[str, Any] = {
    "measurement": [TopicField("/imu", "data")],
    "controller_state": TopicField("/setpoint", "data"),
    "actuator": TopicField("/motor", "data"),
}


def _taken(column: np.ndarray) -> list[int]:
    return [-1 if np.isnan(v) else int(v) for v in column]


@pytest.mark.parametrize("rule", ["hold", "nearest"])
def test_three_rates_on_the_measurement_grid(rule: str) -> None:
    times = three_rates()
    log = read_log_bytes(write_log(times), align=rule, **CHANNELS)  # type: ignore[arg-type]
    gyro = times["/imu"]
    ts_ns = 4 * MS
    assert (log.t0_ns, log.sample_time, log.sample_time_source) == (T0, 0.004, "message spacing")
    assert log.samples == 800
    ref = hold if rule == "hold" else nearest
    assert log.xc is not None and log.u is not None
    assert _taken(log.xc[:, 0]) == ref(times["/setpoint"], T0, ts_ns, 800)
    assert _taken(log.u[:, 0]) == ref(times["/motor"], T0, ts_ns, 800)
    ks = [round((t - T0) / ts_ns) for t in gyro]
    assert _taken(log.y[:, 0]) == [ks.index(k) if k in ks else -1 for k in range(800)]
    by_topic = {s.topic: s for s in log.sources}
    for topic, ts in times.items():
        s = by_topic[topic]
        got = s.to_json()
        want = rate_stats(ts)
        for key in ("period_s", "rate_hz", "jitter_rms_s", "jitter_max_s"):
            assert got[key] == pytest.approx(want[key], rel=1e-12, abs=1e-15), (topic, key)
        assert (got["dropouts"], got["dropout_messages"]) == (
            want["dropouts"],
            want["dropout_messages"],
        ), topic
        column = {"/imu": log.y, "/setpoint": log.xc, "/motor": log.u}[topic][:, 0]
        assert got["missing_samples"] == int(np.isnan(column).sum()), topic
        assert got["alignment"] == ("grid" if topic == "/imu" else rule)
        used = len({v for v in _taken(column) if v >= 0})
        inside = sum(1 for t in ts if 0 <= round((t - T0) / ts_ns) < 800)
        assert got["unused_messages"] == (0 if topic == "/imu" else inside - used)
        assert s.outside == len(ts) - inside
        assert got["messages"] == len(ts)
    # the figures the log was built with
    imu, sp, motor = (by_topic[t] for t in ("/imu", "/setpoint", "/motor"))
    assert (imu.rate_hz, imu.dropouts, imu.dropout_messages, imu.missing_samples) == (
        250.0,
        2,
        17,
        17,
    )
    assert imu.jitter_rms_s == 0.0
    assert sp.rate_hz == pytest.approx(84, rel=0.02) and sp.dropouts == 1
    assert sp.dropout_messages == 3 and 0.0005 < sp.jitter_rms_s < 0.0025
    assert motor.period_s == 0.020 and motor.dropouts == 0 and motor.jitter_max_s == 0.004
    # a dropout is missing samples: the gyro's, and the setpoint's three lost messages
    assert log.missing_samples == 17
    assert log.damage.missing_ranges == ((100, 105), (400, 412))
    # no message is lost as a duplicate (the motor's last ones are past the grid)
    assert log.damage.duplicate_messages == 0
    assert log.damage.outside_messages == motor.outside > 0
    # the setpoint has no value before its first message, inside its dropout and a period
    # after its last message only
    sp_t = times["/setpoint"]
    a, b = sp_t[119], sp_t[120]  # the messages either side of the dropout
    gap = [k for k in range(800) if np.isnan(log.xc[k, 0])]
    inside_gap = [k for k in gap if a + sp.period_s * 1e9 / 2 < T0 + k * ts_ns < b]
    assert len(inside_gap) >= 6
    assert all(
        T0 + k * ts_ns < sp_t[0] or k in inside_gap or T0 + k * ts_ns > sp_t[-1] for k in gap
    )


def test_grid_of_another_topic_and_the_streaming_fallback(tmp_path: Path) -> None:
    times = three_rates()
    raw = write_log(times)
    path = tmp_path / "rates.mcap"
    path.write_bytes(raw)
    # the actuator's times make the grid: the gyro is brought onto it
    log = read_log(path, grid=TopicField("/motor"), **CHANNELS)
    assert log.sample_time == 0.020 and log.t0_ns == times["/motor"][0]
    samples = log.samples
    assert _taken(log.y[:, 0]) == hold(times["/imu"], log.t0_ns, 20 * MS, samples)
    assert [s.alignment for s in log.sources] == ["hold", "hold", "grid"]
    # one pass cannot align: the stream refuses, the audit's reader reads it into memory
    with pytest.raises(NotStreamable):
        read_streamed(path, **CHANNELS)
    sel = Selection(
        measurement=tuple(CHANNELS["measurement"]),
        controller_state=CHANNELS["controller_state"],
        actuator=CHANNELS["actuator"],
        align="nearest",
    )
    got = read_streaming(path, sel)
    want = read_log(path, **read_options(None, sel))
    assert [s.to_json() for s in got.sources] == [s.to_json() for s in want.sources]
    assert got.xc is not None and want.xc is not None
    assert got.xc.tobytes() == want.xc.tobytes()
    with pytest.raises(LogError, match="grid topic /nothing is not in the log"):
        read_log(path, grid=TopicField("/nothing"), **CHANNELS)
    with pytest.raises(LogError, match="expected one of hold, nearest"):
        Selection(align="linear")  # type: ignore[arg-type]


def test_channel_options_reach_the_selection() -> None:
    import argparse

    p = argparse.ArgumentParser()
    add_channel_options(p, window=True)
    sel = selection(p.parse_args(["--grid", "/motor:data", "--align", "nearest"]))
    assert (sel.grid, sel.align) == (TopicField("/motor", "data"), "nearest")
    assert selection(p.parse_args([])).align == "hold"
    with pytest.raises(SystemExit):
        p.parse_args(["--align", "linear"])


# --- import --time-column -----------------------------------------------------------------


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        status = main(args)
    except SystemExit as exc:
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


def test_import_time_column_keeps_gaps_as_missing_samples(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    t_ms = [0, 10, 20, 50, 60, 70, 100]  # 30, 40, 80 and 90 ms are not in the file
    y = [0.5, 1.5, 2.5, 5.5, 6.5, 7.5, 10.5]
    sensor = tmp_path / "sensor.csv"
    sensor.write_text("t,y\n" + "".join(f"{t},{v}\n" for t, v in zip(t_ms, y, strict=True)))
    # the actuator in a file of its own, at 25 ms
    u_ms = [0, 25, 50, 75, 100]
    motor = tmp_path / "motor.csv"
    motor.write_text("t,u\n" + "".join(f"{t},{i * 10.0}\n" for i, t in enumerate(u_ms)))
    out = tmp_path / "joined.mcap"
    status, text, err = _run(
        [
            "import",
            str(sensor),
            str(motor),
            "-o",
            str(out),
            "--y",
            "y",
            "--u",
            "u",
            "--time-column",
            "t",
            "--time-unit",
            "ms",
        ],
        capsys,
    )
    assert status == 0, err
    assert "4 grid points at Ts = 0.01 s have no row of sensor.csv" in text
    assert "source sensor.csv sha256" in text and "source motor.csv sha256" in text
    log = read_log(out)
    assert (log.samples, log.sample_time, log.t0_ns) == (11, 0.01, 0)
    want = np.full(11, np.nan)
    want[[t // 10 for t in t_ms]] = y
    assert log.y[:, 0].tobytes() == want.tobytes()
    assert log.missing_samples == 4
    assert log.damage.missing_ranges == ((3, 5), (8, 10))
    assert log.u is not None
    u_times = [t * MS for t in u_ms]
    taken = hold(u_times, 0, 10 * MS, 11)
    assert _taken(log.u[:, 0] / 10.0) == taken
    # without the time column the rows would be taken as evenly spaced: 7 samples
    status, _, err = _run(
        ["import", str(sensor), str(motor), "-o", str(tmp_path / "x.mcap"), "--y", "y"],
        capsys,
    )
    assert status == 2 and "name the time column" in err


def _same_rate(kind: str) -> dict[str, list[int]]:
    """A 100 Hz log of three topics; ``kind`` spoils the actuator's times."""
    y = [T0 + 10 * MS * k for k in range(300)]
    u = [t + MS for t in y]  # logged a millisecond after its grid point
    if kind == "gap":
        del u[50]  # one message lost: a dropout (20 ms > 1.5 periods)
    elif kind == "duplicate":
        u.insert(80, u[79] + 2 * MS)  # a second message on grid point 79
    elif kind == "half-rate":
        u = u[::2]
    elif kind == "late-start":
        u = u[10:]
    return {"/imu": y, "/setpoint": list(y), "/motor": u}


@pytest.mark.parametrize(
    ("kind", "rule", "streams"),
    [
        ("plain", "hold", True),
        ("plain", "nearest", True),
        ("gap", "hold", True),  # a dropout is left empty: the placement's own result
        ("gap", "nearest", True),
        ("late-start", "hold", True),
        ("duplicate", "hold", False),  # hold takes the later message: aligned in memory
        ("half-rate", "hold", False),
        ("half-rate", "nearest", False),
    ],
)
def test_streaming_and_memory_give_the_same_channels(
    tmp_path: Path, kind: str, rule: str, streams: bool
) -> None:
    times = _same_rate(kind)
    path = tmp_path / f"{kind}.mcap"
    path.write_bytes(write_log(times))
    want = read_log(path, align=rule, **CHANNELS)  # type: ignore[arg-type]
    try:
        got = read_streamed(path, align=rule, **CHANNELS)
    except NotStreamable:
        assert not streams
        return
    assert streams
    for f in ("samples", "t0_ns", "sample_time", "missing_samples", "sources", "damage"):
        assert getattr(got, f) == getattr(want, f), f
    for key in ("y", "xc", "u"):
        a, b = getattr(got, key), getattr(want, key)
        assert a.tobytes() == b.tobytes(), key
    motor = want.sources[2]
    lost = {"gap": 1, "late-start": 10}.get(kind, 0)
    assert (motor.missing_samples, motor.dropouts, motor.dropout_messages) == (
        lost,
        int(kind == "gap"),
        int(kind == "gap"),
    )


ULOG_SMALL = Path(__file__).parent.parent / "sample_logs" / "ulog" / "sample_log_small.ulg"


def _dropout_limit(steps: np.ndarray) -> float:
    """1.5 times the regular interval: the 90 % quantile of the intervals (the smallest that
    nine tenths do not exceed), at least the median (numpy's quantile, not the code's)."""
    q = float(np.quantile(steps, 0.9, method="inverted_cdf"))
    return 1.5 * max(q, float(np.median(steps)))


def test_a_channel_of_two_intervals_has_only_its_real_dropouts() -> None:
    """PX4's ``actuator_controls_0`` alternates 2.5 and 5 ms: the long intervals are its
    rhythm, not dropouts; only the logger's 164 ms gap is one, and under ``hold`` a grid
    point without a value lies in that gap or outside the channel's messages."""
    from pyulog import ULog

    ts = 0.004888
    log = read_log(
        ULOG_SMALL,
        measurement=[TopicField("sensor_combined", "gyro_rad[0]")],
        actuator=TopicField("actuator_controls_0", "control[0]"),
        sample_time=ts,
    )
    times = ULog(str(ULOG_SMALL)).get_dataset("actuator_controls_0").data["timestamp"]
    t = times.astype(np.int64) * 1000
    steps = np.diff(t)
    steps = steps[steps > 0]
    median = float(np.median(steps))
    assert int(np.count_nonzero(steps > 1.5 * median)) > 700  # the median rule's "dropouts"
    limit = _dropout_limit(steps)
    gaps = steps[steps > limit]
    assert gaps.size == 1 and gaps[0] > 0.1e9  # the logger's dropout
    regular = steps[steps <= limit]
    act = next(s for s in log.sources if s.role == "actuator")
    assert act.dropouts == gaps.size
    assert act.dropout_messages == max(round(float(gaps[0]) / float(regular.mean())) - 1, 1)
    assert act.jitter_max_s == pytest.approx(float(np.max(np.abs(regular - median))) / 1e9)
    assert log.u is not None
    empty = np.flatnonzero(np.isnan(log.u[:, 0]))
    assert act.missing_samples == empty.size
    at = np.flatnonzero(np.diff(t) > limit)[0]  # the messages either side of the gap
    g = log.t0_ns + empty * ts * 1e9
    in_gap = (g > t[at]) & (g < t[at + 1])
    assert np.all(in_gap | (g < t[0] + ts * 1e9 / 2) | (g > t[-1]))
    assert np.count_nonzero(in_gap) >= 25  # the gap's 164 ms are 33 grid points


def _bimodal(lost: range) -> list[int]:
    """A channel whose intervals alternate 2.5 and 5 ms (with 0.1 ms of jitter), its
    messages ``lost`` removed."""
    rng = np.random.default_rng(7)
    out, t = [], T0 + MS // 2
    for i in range(1300):
        out.append(t)
        t += round((2.5 if i % 2 else 5.0) * MS + rng.uniform(-0.1, 0.1) * MS)
    return [v for i, v in enumerate(out) if i not in lost]


@pytest.mark.parametrize("rule", ["hold", "nearest"])
def test_a_true_dropout_of_a_channel_of_two_intervals_is_found(rule: str) -> None:
    """Three messages lost from the alternating channel: one dropout, lacking three
    messages, and the grid points inside it missing; the other long intervals are none."""
    act = _bimodal(range(600, 603))
    times = {"/imu": [T0 + 4 * MS * k for k in range(1200)], "/setpoint": [T0], "/motor": act}
    log = read_log_bytes(write_log(times), align=rule, **CHANNELS)  # type: ignore[arg-type]
    motor = log.sources[2]
    steps = np.diff(np.array(act))
    limit = _dropout_limit(steps)
    assert int(np.count_nonzero(steps > limit)) == 1
    want = rate_stats(act)
    assert (motor.dropouts, motor.dropout_messages) == (1, 3)
    assert (want["dropouts"], want["dropout_messages"]) == (1, 3)
    assert motor.period_s == pytest.approx(want["period_s"], rel=1e-12)
    assert log.u is not None
    ref = hold if rule == "hold" else nearest
    taken = ref(act, T0, 4 * MS, 1200)
    assert _taken(log.u[:, 0]) == taken
    a, b = act[599], act[600]  # either side of the dropout
    empty = [k for k, v in enumerate(taken) if v < 0]
    assert empty and all(a < T0 + k * 4 * MS < b for k in empty)
    assert motor.missing_samples == len(empty)


def test_a_pass_counts_the_same_timing_as_memory() -> None:
    """:class:`ChannelPass` over blocks (across its batches) gives :func:`grid.timing`."""
    from confaudit.logs import grid
    from confaudit.logs.streamgrid import RATE_BATCH, ChannelPass

    rng = np.random.default_rng(11)
    steps = np.where(np.arange(3 * RATE_BATCH) % 2, 2_500_000, 5_000_000)
    steps = steps + 1000 * rng.integers(-50, 50, steps.size)  # microsecond jitter
    steps[[1000, 90_000, 150_000]] = [20_000_000, 40_000_000, 11_000_000]
    t = (T0 + np.cumsum(steps)).astype(np.int64)
    seen = ChannelPass(T0, 4e6, 10, 0, 10, "hold")
    for block in np.array_split(t, 37):
        seen.add(block)
    want = grid.timing(t)
    assert seen.timing() == want
    # round(interval / 3.75 ms) - 1 each: the mean interval of the alternating rhythm
    assert (want.dropouts, want.dropout_messages) == (3, 4 + 10 + 2)


ROLL_MODEL = (Path(__file__).parent / "data" / "ulog" / "roll-rate-toy.toml").read_text()


def test_summary_and_report_give_each_channel_its_rate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Three PX4 topics at 205, 51 and 404 Hz: one summary line and one report row per
    channel, with the figures of the JSON's ``sources``."""
    model = tmp_path / "roll.toml"
    model.write_text(ROLL_MODEL)
    out, report = tmp_path / "a.json", tmp_path / "r.md"
    args = ["audit", str(ULOG_SMALL), "--measurement", "sensor_combined:gyro_rad[0]"]
    args += ["--actuator", "actuator_controls_0:control[0]", "--model", str(model)]
    args += ["--controller-state", "vehicle_rates_setpoint:roll", "--sample-time", "0.004888"]
    status, text, _ = _run([*args, "--json", str(out), "--report", str(report)], capsys)
    assert status == 0
    sources = json.loads(out.read_text())["sources"]
    lines = [v for v in text.splitlines() if v.startswith("  channel ")]
    rows = [v for v in report.read_text().splitlines() if v.startswith("| `")]
    assert len(lines) == len(sources) == 3
    for s, line in zip(sources, lines, strict=True):
        name = f"{s['topic']}:{s['field']}"
        role = s["role"].replace("_", " ")
        rate = f"{s['rate_hz']:.4g} Hz (period {s['period_s']:.3g} s)"
        lacking = f"{s['dropouts']} dropout ({s['dropout_messages']} messages lacking)"
        assert line == (
            f"  channel {name} ({role}, {s['alignment']}): {rate}, jitter "
            f"{s['jitter_rms_s']:.3g} s rms, {s['jitter_max_s']:.3g} s at most, {lacking}, "
            f"{s['missing_samples']} grid points without a value"
        )
        row = next(r for r in rows if r.startswith(f"| `{name}` |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1:] == [
            role,
            s["alignment"],
            rate,
            f"{s['jitter_rms_s']:.3g} s rms, {s['jitter_max_s']:.3g} s max",
            lacking,
            str(s["missing_samples"]),
        ]
    # the faster actuator's regular long intervals are no dropouts: one, the logger's
    assert [s["dropouts"] for s in sources] == [1, 1, 1]


@pytest.mark.parametrize("kind", ["plain", "gap"])
def test_a_log_at_one_rate_says_nothing_new(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    """Three topics at 100 Hz: nothing new in the summary and the report, unless the
    actuator lost a message (a dropout): then a line and a row per channel."""
    model = tmp_path / "m.toml"
    model.write_text(ROLL_MODEL.replace("0.004888", "0.01"))
    log, report = tmp_path / "log.mcap", tmp_path / "r.md"
    log.write_bytes(write_log(_same_rate(kind)))
    args = ["audit", str(log), "--model", str(model), "--measurement", "/imu:data"]
    args += ["--controller-state", "/setpoint:data", "--actuator", "/motor:data"]
    status, text, _ = _run([*args, "--report", str(report)], capsys)
    assert status == 0
    lines = [v for v in text.splitlines() if v.startswith("  channel ")]
    table = "Each channel at its own rate" in report.read_text()
    if kind == "plain":
        assert not lines and not table
    else:
        assert len(lines) == 3 and table
        assert lines[2].startswith("  channel /motor:data (actuator, hold): 100 Hz")
        assert lines[2].endswith("1 dropout (1 message lacking), 1 grid point without a value")
