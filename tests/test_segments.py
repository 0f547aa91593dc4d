"""Segments where the loop is not the model: found, reported, left out of the audit.

A closed-loop log of the bundled K_S loop is written with a disarmed stretch (an
``/armed`` flag published sparsely, 0 there, and ``u`` held at 0) and a saturated stretch
(``u[0]`` pinned at a limit). The audit must report both and audit the rest: its result
must equal, figure for figure, the audit of the window the test computes itself. The PX4
sample log, armed and on the ground for most of its 6.5 s (its rate integrator frozen),
cannot answer.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import Writer

from confaudit.cli import main
from confaudit.errors import ModelError
from confaudit.maths.segments import find_segments, required_samples
from confaudit.maths.simulate import simulate
from confaudit.model.file import bundled_model_path, dumps_model, load_model, loads_model
from readlog_fixtures import VECTOR_JSON_SCHEMA

N = 3000
TS = 0.5
T0 = 1_000_000_000
DISARMED = (0, 400)
SATURATED = (2500, 2700)
ULOG = Path(__file__).resolve().parents[1] / "sample_logs" / "ulog" / "sample_log_small.ulg"
FAST = ["--horizon", "5000"]


def _write(path: Path, y: Any, u: Any, armed_at: list[tuple[int, int]]) -> None:
    """y and u at every sample; ``/armed`` (field ``armed``) only at the given samples."""
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(library="confaudit-tests")
        sid = w.register_schema("confaudit.Vector", "jsonschema", VECTOR_JSON_SCHEMA)
        flag = w.register_schema(
            "Armed",
            "jsonschema",
            b'{"type": "object", "properties": {"armed": {"type": "integer"}}}',
        )
        ids = {t: w.register_channel(t, "json", sid) for t in ("/plant/y", "/plant/u")}
        arm = w.register_channel("/armed", "json", flag)
        marks = dict(armed_at)
        for k in range(y.shape[0]):
            t = T0 + round(k * TS * 1e9)
            if k in marks:
                w.add_message(arm, t, json.dumps({"armed": marks[k]}).encode(), t)
            for topic, v in (("/plant/y", y[k]), ("/plant/u", u[k])):
                w.add_message(ids[topic], t, json.dumps({"data": v.tolist()}).encode(), t)
        w.finish()


@pytest.fixture(scope="module")
def loop(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, float]:
    """The log, the model and the limit ``u[0]`` is pinned at."""
    tmp = tmp_path_factory.mktemp("seg")
    model = load_model(bundled_model_path("three-tank-KS"))
    run = simulate(model, N, 11)
    y, u = np.array(run.y), np.array(run.u)
    u[slice(*DISARMED)] = 0.0
    limit = float(u[DISARMED[1] :, 0].max()) + 1.0
    u[slice(*SATURATED), 0] = limit
    # armed from 400 on, restated every 100 samples (each message holds until the next)
    marks = [(0, 0), (200, 0)] + [(k, 1) for k in range(DISARMED[1], N, 100)]
    log = tmp / "loop.mcap"
    _write(log, y, u, marks)
    path = tmp / "ks.toml"
    path.write_text(dumps_model(model))
    return log, path, limit


def _audit(args: list[str], out: Path) -> tuple[int, dict[str, Any]]:
    rc = main(["audit", *args, *FAST, "--json", str(out), "--force"])
    return rc, json.loads(out.read_text())


def test_a_disarmed_and_a_saturated_stretch_are_reported_and_the_rest_audited(
    loop: tuple[Path, Path, float], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, model, _ = loop
    rc, doc = _audit(
        [str(log), "--model", str(model), "--active", "/armed:armed"], tmp_path / "a.json"
    )
    out = capsys.readouterr().out
    assert rc == 0
    seg = doc["segments"]
    got = [(e["kind"], e["start"], e["stop"]) for e in seg["excluded"]]
    assert got == [("inactive", *DISARMED), ("saturated", *SATURATED)]
    assert seg["excluded"][1]["channels"] == [0] and seg["limits_from"] == "detected"
    assert [(a["start"], a["stop"]) for a in seg["active"]] == [(400, 2500), (2700, N)]
    assert (seg["audited"]["start"], seg["audited"]["stop"]) == (400, 2500)
    assert seg["active_samples"] == N - 400 - 200 and seg["can_answer"] is True
    assert seg["excluded_samples"] == {"inactive": 400, "saturated": 200, "constant": 0}
    assert "not the model: 400 samples inactive" in out
    assert "not the model: 200 samples saturated" in out
    # the audit is that of the window [400, 2500), as the test selects it itself
    assert doc["samples"] == 2100 and doc["t0_ns"] == T0 + round(400 * TS * 1e9)
    rc2, ref = _audit(
        [str(log), "--model", str(model), "--whole-log", "--start", "200", "--end", "1249.5"],
        tmp_path / "ref.json",
    )
    assert rc2 == 0 and "segments" not in ref
    for key in ("verdict", "leak_time", "model_matches_log", "consistency", "estimators"):
        assert doc[key] == ref[key], key


def test_limits_from_the_model_file_mark_saturation(
    loop: tuple[Path, Path, float], tmp_path: Path
) -> None:
    log, model, limit = loop
    text = model.read_text() + f"\n[actuator_limits]\nupper = [{limit!r}, nan]\n"
    limited = tmp_path / "limited.toml"
    limited.write_text(text)
    rc, doc = _audit([str(log), "--model", str(limited)], tmp_path / "l.json")
    assert rc == 0
    seg = doc["segments"]
    assert seg["limits_from"] == "model"
    # without the flag the disarmed stretch is u held at 0 for 400 samples: constant
    kinds = [(e["kind"], e["start"], e["stop"]) for e in seg["excluded"]]
    assert kinds == [("constant", *DISARMED), ("saturated", *SATURATED)]


def test_too_little_active_cannot_answer(
    loop: tuple[Path, Path, float], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, model, _ = loop
    args = [str(log), "--model", str(model), "--active", "/armed:armed", "--end", "1399.5"]
    rc, doc = _audit(
        [*args, "--min-active", "0.8", "--report", str(tmp_path / "r.md")], tmp_path / "c.json"
    )
    out = capsys.readouterr().out
    # the window [0, 2800) has 2400 active samples: 2100 then 100, the longest below 0.8
    assert rc == 6
    assert doc["verdict"] == "cannot-answer" and doc["segments"]["audited"] is None
    assert doc["segments"]["samples"] == 2800
    assert f"fewer than the {required_samples(2800, 0.8)} an audit needs" in doc["reason"]
    assert "verdict: cannot-answer" in out and "not written" in out
    assert not (tmp_path / "r.md").exists()


def test_the_px4_sample_log_cannot_answer(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "rate.toml"
    model.write_text(
        "sample_time = 0.004888\n[plant]\nA = [[0.95]]\nB = [[0.05]]\nC = [[1.0]]\n"
        "Sigma_w = [[0.01]]\nSigma_v = [[0.01]]\n[controller]\nK = [[0.5]]\nL = [[0.3]]\n"
    )
    args = [str(ULOG), "--measurement", "sensor_combined:gyro_rad[0]"]
    args += ["--actuator", "actuator_controls_0:control[0]", "--model", str(model)]
    args += ["--sample-time", "0.004888", "--active", "actuator_armed:armed"]
    args += ["--inactive", "vehicle_land_detected:maybe_landed"]
    rc, doc = _audit(args, tmp_path / "px4.json")
    assert rc == 6 and doc["verdict"] == "cannot-answer"
    seg = doc["segments"]
    # armed from the start to 25.83 s of log time; off the ground 22.674 s to 23.519 s
    t0 = doc["t0_ns"]
    (run,) = seg["active"]
    assert run["start"] == round((22_673_775_000 - t0) / 4_888_000)
    assert run["stop"] == round((23_519_380_000 - t0) / 4_888_000)
    assert seg["active_samples"] == run["stop"] - run["start"] < seg["samples"] / 2


def test_find_segments_priorities_and_detected_limits() -> None:
    rng = np.random.default_rng(3)
    u = rng.normal(size=(400, 2))
    u[50:80, 0] = u[:, 0].max() + 1.0  # a constant extreme: saturated
    u[100:130, 1] = 0.25  # held, not an extreme: constant
    u[200:210, 1] = 0.25  # too short to count
    active = np.ones(400, dtype=bool)
    active[60:70] = False  # inside the saturated run: inactive wins
    seg = find_segments(400, u, active, min_active=0.1)
    got = [(e.kind, e.start, e.stop, e.channels) for e in seg.excluded]
    assert got == [
        ("saturated", 50, 60, (0,)),
        ("inactive", 60, 70, ()),
        ("saturated", 70, 80, (0,)),
        ("constant", 100, 130, (1,)),
    ]
    assert seg.active == ((0, 50), (80, 100), (130, 400)) and seg.audited == (130, 400)
    # a channel constant over the whole log is not pinned at a limit
    flat = np.zeros((300, 1))
    assert [e.kind for e in find_segments(300, flat).excluded] == ["constant"]
    assert find_segments(300, flat).audited is None
    # a NaN sample breaks a run
    u2 = rng.normal(size=(300, 1))
    u2[10:25] = 1.0
    u2[25] = np.nan
    u2[26:40] = 1.0
    assert find_segments(300, u2).whole_log
    # nothing excluded: the whole log, however short
    assert find_segments(30, rng.normal(size=(30, 1))).audited == (0, 30)
    with pytest.raises(ModelError, match="fraction"):
        find_segments(10, min_active=1.5)


def test_actuator_limits_in_the_model_file() -> None:
    base = dumps_model(load_model(bundled_model_path("three-tank-KS")))
    m = loads_model(base + "\n[actuator_limits]\nlower = [0.0, nan]\nupper = [1.0, 2.0]\n")
    assert m.actuator_limits is not None
    assert m.actuator_limits.lower[0] == 0.0 and np.isnan(m.actuator_limits.lower[1])
    again = loads_model(dumps_model(m))
    assert again.actuator_limits is not None
    assert np.array_equal(again.actuator_limits.upper, [1.0, 2.0])
    for bad, match in (
        ("upper = [1.0]", "has 1 entries, u has 2"),
        ("lower = [1.0, 1.0]\nupper = [0.5, 2.0]", "must be below"),
        ("top = [1.0, 2.0]", "unknown key"),
        ('upper = ["a", 1.0]', "list of numbers"),
    ):
        with pytest.raises(ModelError, match=match):
            loads_model(base + f"\n[actuator_limits]\n{bad}\n")


def test_identify_reads_the_armed_segment_and_refuses_too_little(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["identify", str(ULOG), "--measurement", "sensor_combined:gyro_rad[0]"]
    args += ["--actuator", "actuator_controls_0:control[0]", "--from-io", "--order", "1"]
    args += ["-o", str(tmp_path / "id.toml"), "--active", "actuator_armed:armed"]
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    seg = doc["segments"]
    # disarmed at 25.829739 s of log time (actuator_armed's message), to the end
    stop = round((25_829_739_000 - seg["t0_ns"]) / (seg["sample_time"] * 1e9))
    assert (seg["audited"]["start"], seg["audited"]["stop"]) == (0, stop)
    assert doc["samples"] == stop
    (tmp_path / "id.toml").unlink()
    rc = main([*args, "--inactive", "vehicle_land_detected:maybe_landed"])
    assert rc == 6 and not (tmp_path / "id.toml").exists()
    assert "cannot answer" in capsys.readouterr().out


def test_a_log_with_nothing_to_exclude_is_read_once(
    loop: tuple[Path, Path, float], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from confaudit.logs.stream import LogStream
    from confaudit.workflows.record import record

    model = load_model(bundled_model_path("three-tank-KS"))
    log = tmp_path / "ks.mcap"
    record(model, log, steps=3000, seed=2)
    passes: list[str] = []
    opened = LogStream.__init__

    def counted(self: LogStream, path: Any, *args: Any, **kwargs: Any) -> None:
        passes.append(str(path))
        opened(self, path, *args, **kwargs)

    monkeypatch.setattr(LogStream, "__init__", counted)
    rc, doc = _audit([str(log)], tmp_path / "once.json")
    assert rc == 0 and "segments" not in doc and doc["samples"] == 3000
    assert passes == [str(log)]  # one pass over the file: the audit, which found no segment
    passes.clear()
    rc, whole = _audit([str(log), "--whole-log"], tmp_path / "whole.json")
    assert rc == 0 and len(passes) == 1
    for key in ("verdict", "leak_time", "model_matches_log", "consistency", "estimators"):
        assert doc[key] == whole[key], key
    # something excluded: the audit that found it, then the audit of the longest segment
    passes.clear()
    saturated, model_path, _ = loop
    rc, doc = _audit([str(saturated), "--model", str(model_path)], tmp_path / "two.json")
    assert rc == 0 and doc["segments"]["excluded"] and len(passes) == 2
