"""Huge message definitions (docs/commands.md, "Limits"): a definition beyond
:data:`~confaudit.limits.MAX_DEFINITION_CHARS` characters or
:data:`~confaudit.limits.MAX_DEFINITION_LINES` declarations is refused before ``rosbags``
parses it (which takes over a minute for 1 MB): an MCAP schema is one line and exit 2, a
bag connection's definition makes its topic undecodable, with a note.
"""

from __future__ import annotations

import shutil
import sqlite3
import time
from pathlib import Path

import pytest

from confaudit.errors import LogError
from confaudit.limits import MAX_DEFINITION_CHARS, MAX_DEFINITION_LINES
from confaudit.logs.fields import ros2_types
from confaudit.logs.read import read_log
from confaudit.model.file import load_model
from hostile_fixtures import KS, run_cli
from rosbag_fixtures import bag_of_loop, loop


def _fields(n: int) -> str:
    return "\n".join(f"float64 field_{i}" for i in range(n))


#: About 1 MB of fields (rosbags: over a minute), and more declarations than the bound in
#: fewer characters than the size bound.
HUGE = _fields(60_000)
MANY = _fields(MAX_DEFINITION_LINES + 1)


@pytest.mark.parametrize(
    ("text", "match"), [(HUGE, "characters, more than"), (MANY, "declarations, more than")]
)
def test_a_huge_schema_is_refused_within_a_second(text: str, match: str) -> None:
    assert len(HUGE) > 1_000_000 and len(MANY) < MAX_DEFINITION_CHARS
    start = time.monotonic()
    with pytest.raises(LogError, match=match):
        ros2_types("/plant/y", "pkg/msg/Huge", text)
    assert time.monotonic() - start < 1.0


def test_comments_do_not_count_as_declarations() -> None:
    text = "\n".join(["# a comment"] * (MAX_DEFINITION_LINES + 10) + ["float64 x", ""])
    main, types = ros2_types("/t", "pkg/msg/Small", text)
    assert main == "pkg/msg/Small" and types[main][1][0][0] == "x"


def test_a_bag_with_a_huge_definition_is_read_within_a_second(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    model = load_model(KS)
    root = Path(tmp_path_factory.getbasetemp()) / "huge-definition"
    if not root.exists():
        root.mkdir()
        bag_of_loop(root, "ros2", "multiarray", loop(model), model.sample_time)
    bag = tmp_path / "bag"
    shutil.copytree(next(p for p in root.iterdir() if p.is_dir()), bag)
    (db3,) = bag.glob("*.db3")
    con = sqlite3.connect(db3)
    con.execute("UPDATE message_definitions SET encoded_message_definition = ?", (HUGE,))
    con.commit()
    con.close()
    start = time.monotonic()
    with pytest.raises(LogError, match="characters, more than") as info:
        read_log(bag)
    assert time.monotonic() - start < 1.0, "the definition was parsed"
    assert "\n" not in str(info.value)
    ran = run_cli(["audit", bag, "--model", KS], [db3])
    assert ran.status == 2 and "characters, more than" in ran.line, ran.line


def test_a_ros1_connection_with_a_huge_definition_is_undecodable_with_a_note(
    tmp_path: Path,
) -> None:
    """A ROS 1 definition is parsed to convert its payloads: beyond the bound that topic
    is undecodable (a note says why) and the others are read, within a second."""
    import numpy as np
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    Arr = ts.types["std_msgs/msg/Float64MultiArray"]
    Layout = ts.types["std_msgs/msg/MultiArrayLayout"]
    path = tmp_path / "huge.bag"
    with Writer(path) as w:
        y = w.add_connection("/plant/y", Arr.__msgtype__, typestore=ts)
        huge = w.add_connection("/huge", "pkg/msg/Huge", msgdef=HUGE, md5sum="0" * 32)
        for k in range(200):
            t = 1_000_000_000 + k * 100_000_000
            msg = Arr(layout=Layout(dim=[], data_offset=0), data=np.array([k, -k], float))
            w.write(y, t, ts.serialize_ros1(msg, Arr.__msgtype__))
            w.write(huge, t, b"\x00" * 8)
    read_log(path, sample_time=0.1)  # the readers' imports, outside the timing
    start = time.monotonic()
    d = read_log(path, sample_time=0.1)
    assert time.monotonic() - start < 1.0, "the definition was parsed"
    assert d.samples == 200 and np.array_equal(d.y[:, 0], np.arange(200.0))
    assert any("characters, more than" in n and "/huge" in n for n in d.damage.notes), d.damage
