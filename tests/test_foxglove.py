"""``audit --mcap-out`` and ``--foxglove-layout``: read back with mcap's reader (CRCs
validated), every JSON message held to its channel's JSON Schema by jsonschema, the values
held to the audit's own arrays, the times to the log's clock, the layout to the topics."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from confaudit.cli import main
from confaudit.logs.read import read_log
from confaudit.outputs.foxglove.layout import PANEL_TITLE_KEYS, layout_topics
from confaudit.outputs.foxglove.write import TRACE_SCHEMA, _rows
from confaudit.workflows.audit_file import Selection, audit_file
from foxglove_jsonschema import UnsupportedSchema, parse_json_schema, plottable

REPO = Path(__file__).resolve().parents[1]
KS = REPO / "sample_logs" / "three-tank-KS.mcap"
FAST = ["--horizon", "2000"]
END = 299.0  # seconds: the first 599 samples keep jsonschema's work small


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("fox")
    out, layout = tmp / "audit.mcap", tmp / "layout.json"
    args = ["audit", str(KS), "--end", str(END), "--mcap-out", str(out)]
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert main([*args, "--foxglove-layout", str(layout), *FAST]) == 0
    result = audit_file(KS, selection=Selection(end=END), keep_traces=True)
    return {"mcap": out, "layout": layout, "result": result, "printed": printed.getvalue()}


def _messages(path: Path) -> tuple[Any, list[tuple[Any, Any, Any]]]:
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        return summary, list(reader.iter_messages())


def test_every_message_validates_against_its_channels_schema(written: dict[str, Any]) -> None:
    summary, msgs = _messages(written["mcap"])
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(msgs) > 0
    validators = {
        sid: jsonschema.validators.validator_for(doc := json.loads(s.data))(doc)
        for sid, s in summary.schemas.items()
    }
    for s in summary.schemas.values():
        assert s.encoding == "jsonschema"
        jsonschema.validators.validator_for(json.loads(s.data)).check_schema(json.loads(s.data))
    for schema, channel, message in msgs:
        assert channel.message_encoding == "json"
        validators[schema.id].validate(json.loads(message.data))
    assert {s.name for s in summary.schemas.values()} == {"confaudit.Trace", "foxglove.Log"}


def test_traces_are_the_audits_arrays_on_the_logs_clock(written: dict[str, Any]) -> None:
    result = written["result"]
    log = result.log
    _, msgs = _messages(written["mcap"])
    by_topic: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for _, channel, message in msgs:
        by_topic.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    # the original log's measurement times are the audit file's times
    original = read_log(KS, end=END)
    with open(KS, "rb") as fh:
        times = [m.log_time for _, c, m in make_reader(fh).iter_messages(topics=["/plant/y"])]
    assert [t for t, _ in by_topic["/audit/log/y"]] == times[: original.samples]

    def column(topic: str) -> np.ndarray:
        rows = by_topic[topic]
        for k, (t, doc) in enumerate(rows):
            assert doc["k"] == k
            assert doc["timestamp"]["sec"] * 10**9 + doc["timestamp"]["nsec"] == t
        width = max(len(doc["values"]) for _, doc in rows)
        return np.array([doc["values"] if doc["values"] else [math.nan] * width for _, doc in rows])

    assert np.array_equal(column("/audit/log/y"), log.y, equal_nan=True)
    assert np.array_equal(column("/audit/log/xc"), log.xc, equal_nan=True)
    for name, f in result.estimators.items():
        root = f"/audit/estimators/{name}"
        assert np.array_equal(column(f"{root}/estimate"), f.trace.xc_hat, equal_nan=True)
        if f.error is not None:
            assert np.array_equal(column(f"{root}/error"), f.error, equal_nan=True)
        if f.band is not None:
            assert np.array_equal(column(f"{root}/band"), np.hstack([f.band, -f.band]))
    (verdict,) = by_topic["/audit/verdict"]
    assert verdict[0] == log.t0_ns
    assert verdict[1]["level"] == 3  # WARNING: the K_S loop leaks
    assert "verdict: leaks" in verdict[1]["message"]


def test_channels_carry_labels_and_units(written: dict[str, Any]) -> None:
    summary, _ = _messages(written["mcap"])
    chans = {c.topic: c for c in summary.channels.values()}
    y = chans["/audit/log/y"].metadata
    assert json.loads(y["labels"]) == list(written["result"].log.sources[0].labels)
    assert len(json.loads(y["units"])) == 2


def test_layout_names_only_topics_of_the_audit_file(written: dict[str, Any]) -> None:
    layout = json.loads(written["layout"].read_text())
    summary, _ = _messages(written["mcap"])
    topics = {c.topic for c in summary.channels.values()}
    named = layout_topics(layout)
    assert named and named <= topics
    widths = {c.topic: None for c in summary.channels.values()}
    _, msgs = _messages(written["mcap"])
    for _, channel, message in msgs:
        if widths[channel.topic] is None and channel.topic != "/audit/verdict":
            widths[channel.topic] = len(json.loads(message.data)["values"])
    for config in layout["configById"].values():
        for p in config.get("paths", []):
            topic, _, rest = p["value"].partition(".values[")
            assert int(rest.rstrip("]")) < widths[topic]
    # the blueprint's arrangement: one tab per estimator
    (tab,) = [c for pid, c in layout["configById"].items() if pid.startswith("Tab!")]
    assert [t["title"] for t in tab["tabs"]] == list(written["result"].estimators)
    ids = set(layout["configById"])

    def leaves(node: Any) -> set[str]:
        if isinstance(node, str):
            return {node}
        return leaves(node["first"]) | leaves(node["second"])

    inner = set().union(*(leaves(t["layout"]) for t in tab["tabs"]))
    assert leaves(layout["layout"]) | inner == ids


def test_outputs_never_overwrite_the_input(tmp_path: Path) -> None:
    log = tmp_path / "log.mcap"
    log.write_bytes(KS.read_bytes())
    before = log.read_bytes()
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        assert main(["audit", str(log), "--mcap-out", str(log), *FAST]) == 2
    assert "never overwrites" in err.getvalue()
    assert log.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.mcap"]  # nothing left beside


def test_foxglove_parser_accepts_every_channel(written: dict[str, Any]) -> None:
    """Foxglove's MCAP source parses each channel's schema (``parseJsonSchema``, ported in
    tests/foxglove_jsonschema.py) and skips the channel if it throws."""
    summary, _ = _messages(written["mcap"])
    assert len(summary.channels) == 21
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        types = parse_json_schema(json.loads(schema.data), schema.name)
        assert schema.name in types, channel.topic
    trace = parse_json_schema(TRACE_SCHEMA, "confaudit.Trace")["confaudit.Trace"]
    values = next(f for f in trace if f.name == "values")
    assert (values.type, values.is_array) == ("float64", True)


def test_the_ported_parser_rejects_a_nullable_number_array() -> None:
    schema = {
        "type": "object",
        "properties": {"v": {"type": "array", "items": {"type": ["number", "null"]}}},
    }
    with pytest.raises(
        UnsupportedSchema, match=r'Unsupported type \["number", "null"\] for array item v'
    ):
        parse_json_schema(schema, "x")


def test_rows_with_gaps_have_no_values_and_name_the_missing_entries() -> None:
    a = np.array([[1.0, 2.0], [math.nan, 3.0], [math.inf, -math.inf], [0.5, -0.0]])
    docs = [
        json.loads('{"timestamp": {"sec": 0, "nsec": 0}, "k": 0, "values": ' + r + "}")
        for r in _rows(a)
    ]
    for doc in docs:
        jsonschema.validate(doc, TRACE_SCHEMA)
    assert [d["values"] for d in docs] == [[1.0, 2.0], [], [], [0.5, -0.0]]
    assert [d.get("missing") for d in docs] == [None, [0], [0, 1], None]


def test_every_plot_path_names_a_plottable_field(written: dict[str, Any]) -> None:
    """Each Plot path ``TOPIC.values[i]`` resolves, through the datatypes Foxglove derives
    from the channel's schema, to a float64 array, and the messages hold a number there."""
    layout = json.loads(written["layout"].read_text())
    summary, msgs = _messages(written["mcap"])
    chans = {c.topic: c for c in summary.channels.values()}
    docs: dict[str, list[dict[str, Any]]] = {}
    for _, channel, message in msgs:
        docs.setdefault(channel.topic, []).append(json.loads(message.data))
    plots = [c for pid, c in layout["configById"].items() if pid.startswith("Plot!")]
    assert len(plots) == 12
    for config in plots:
        assert "title" not in config
        assert all(config[key] for key in PANEL_TITLE_KEYS)
        assert config["paths"]
        for p in config["paths"]:
            topic, field, index = _parse_path(p["value"])
            schema = summary.schemas[chans[topic].schema_id]
            fields = {
                f.name: f
                for f in parse_json_schema(json.loads(schema.data), schema.name)[schema.name]
            }
            assert field in fields and fields[field].type == "float64" and fields[field].is_array
            assert all(plottable(d[field][index]) for d in docs[topic] if d[field]), p["value"]
            assert any(d[field] for d in docs[topic])


def _parse_path(path: str) -> tuple[str, str, int]:
    """``/topic.field[i]`` (the only message path form the layout writes)."""
    topic, rest = path.split(".", 1)
    field, _, index = rest.partition("[")
    return topic, field, int(index.rstrip("]"))
