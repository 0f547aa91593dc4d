"""Header stamps that cannot place a topic on the grid: zero, constant, going backwards.

Real ROS 2 bags (rosbags' writer) whose ``sensor_msgs/Temperature`` header stamps are
never set, copied from one message, reset half-way, or missing on a few messages; the
reader's verdict is held to counts made in the test from the stamps written.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tests.rosbag_fixtures import T0_NS, TEMPERATURE, temperature, write_bag

from confaudit.errors import LogError
from confaudit.logs.read import TopicField, read_log
from confaudit.logs.stamps import check_stamps

TS = 0.1
STEPS = 60
TOPIC = "/tank/t0"


def _bag(tmp_path: Path, stamp: Callable[[int], int], name: str) -> Path:
    rng = np.random.default_rng(7)
    values = rng.standard_normal(STEPS)
    channel = (TOPIC, TEMPERATURE, lambda k: temperature("ros2", values[k], stamp(k)))
    return write_bag(
        tmp_path / name, "ros2", [channel], lambda _t, k: T0_NS + round(k * TS * 1e9), STEPS
    )


def _grid(k: int) -> int:
    return T0_NS + round(k * TS * 1e9)


CASES: dict[str, tuple[Callable[[int], int], str]] = {
    "zero": (lambda k: 0, f"its {STEPS} header stamps are all zero"),
    "constant": (lambda k: T0_NS, f"its {STEPS} non-zero header stamps all hold one value"),
    # a stamp clock reset half-way: every stamp after the reset is earlier than the last
    "backwards": (
        lambda k: _grid(k) if k < STEPS // 2 else _grid(k - STEPS // 2),
        f"{STEPS // 2 - 1} of its {STEPS} header stamps go backwards",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_unusable_stamps_are_refused_naming_the_clock_to_use(tmp_path: Path, case: str) -> None:
    stamp, why = CASES[case]
    bag = _bag(tmp_path, stamp, case)
    with pytest.raises(LogError, match=why) as info:
        read_log(bag, measurement=[TopicField(TOPIC)], clock="header")
    text = str(info.value)
    assert TOPIC in text and "place it on its log time" in text
    assert "publish time" not in text  # a ROS bag has no publish time
    # the log clock reads the same bag: every sample
    assert read_log(bag, measurement=[TopicField(TOPIC)]).samples == STEPS


def test_the_cli_refuses_all_zero_stamps_in_one_line(tmp_path: Path) -> None:
    bag = _bag(tmp_path, lambda k: 0, "zero")
    env = {**os.environ, "HOME": str(tmp_path), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    args = ["audit", str(bag), "--measurement", TOPIC, "--time", "header"]
    r = subprocess.run(
        [sys.executable, "-m", "confaudit", *args], capture_output=True, text=True, env=env
    )
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "all zero" in lines[0] and "its log time" in lines[0]
    assert lines[0].startswith("confaudit audit: --time: topic /tank/t0: ")


def test_a_few_unset_stamps_are_missing_samples_reported_by_topic(tmp_path: Path) -> None:
    unset = {5, 17, 40}
    bag = _bag(tmp_path, lambda k: 0 if k in unset else _grid(k), "few")
    log = read_log(bag, measurement=[TopicField(TOPIC)], clock="header")
    assert log.samples == STEPS
    missing = set(np.flatnonzero(np.isnan(log.y[:, 0])).tolist())
    assert missing == unset
    (source,) = log.sources
    assert source.to_json()["header_stamps"] == {
        "messages": STEPS,
        "zero": len(unset),
        "repeated": 0,
        "backwards": 0,
    }
    assert any("3 messages on /tank/t0 have a zero header stamp" in n for n in log.damage.notes)
    # the log clock checks no stamp
    assert (
        read_log(bag, measurement=[TopicField(TOPIC)]).sources[0].to_json()["header_stamps"] is None
    )
    json.dumps(source.to_json())


def test_the_text_names_the_topic_with_unset_stamps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from confaudit.cli import main

    bag = _bag(tmp_path, lambda k: 0 if k in {3, 9} else _grid(k), "few")
    model = tmp_path / "m.toml"
    model.write_text(
        "sample_time = 0.1\n[plant]\nA = [[0.9]]\nB = [[0.1]]\nC = [[1.0]]\n"
        "Sigma_w = [[0.01]]\nSigma_v = [[0.01]]\n[controller]\nK = [[0.5]]\nL = [[0.3]]\n"
    )
    out = tmp_path / "a.json"
    args = ["audit", str(bag), "--measurement", TOPIC, "--time", "header", "--model", str(model)]
    assert main([*args, "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    (src,) = doc["sources"]
    assert src["header_stamps"] == {"messages": STEPS, "zero": 2, "repeated": 0, "backwards": 0}
    text = capsys.readouterr().out
    want = f"  header stamps of {TOPIC}: 2 of {STEPS} zero (never set: missing), 0 repeating"
    assert want in text


def test_check_stamps_counts_against_a_loop() -> None:
    rng = np.random.default_rng(3)
    s = rng.integers(0, 50, 400)
    c = check_stamps("t", s.astype(np.int64))
    zero = backwards = repeated = 0
    latest = prev = None
    for v in s.tolist():
        if v == 0:
            zero += 1
            continue
        if prev is not None:
            repeated += v == prev
            backwards += v < latest
        prev = v
        latest = v if latest is None else max(latest, v)
    assert (c.zero, c.repeated, c.backwards) == (zero, repeated, backwards)
    assert c.problem() is not None and "go backwards" in str(c.problem())
