"""ROS 2 bags as older or damaged recorders leave them: a ``.db3`` holding fewer messages
than its ``metadata.yaml`` counts, and a ``.db3`` without a ``message_definitions`` table
(rosbag2 before it stored definitions). Written with rosbags' writer, then changed with
sqlite3 as the loss or the older recorder would have left them."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from confaudit.errors import LogError
from confaudit.logs.read import TopicField, read_log

STEPS = 40
T0 = 1_700_000_000 * 10**9
CUSTOM = "my_pkg/msg/Val"


def _bag(path: Path) -> Path:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg("float64 float64_value\n", CUSTOM))
    f64 = "std_msgs/msg/Float64"
    with Writer(path, version=9) as w:
        a = w.add_connection("/plant/y", f64, typestore=ts)
        b = w.add_connection("/val", CUSTOM, typestore=ts)
        for k in range(STEPS):
            t = T0 + k * 10**8
            w.write(a, t, ts.serialize_cdr(ts.types[f64](data=float(k)), f64))
            w.write(b, t, ts.serialize_cdr(ts.types[CUSTOM](float64_value=-float(k)), CUSTOM))
    return path


def _sql(bag: Path, *statements: str) -> None:
    (db,) = bag.glob("*.db3")
    con = sqlite3.connect(db)
    for s in statements:
        con.execute(s)
    con.commit()
    con.execute("VACUUM")
    con.close()


def test_fewer_messages_than_metadata_counts_is_damage(tmp_path: Path) -> None:
    bag = _bag(tmp_path / "b")
    intact = read_log(bag, measurement=[TopicField("/plant/y", "data")])
    assert not intact.damage.damaged
    kept = 2 * STEPS - 20  # the last ten samples of both topics lost
    _sql(bag, f"DELETE FROM messages WHERE id > {kept}")
    log = read_log(bag, measurement=[TopicField("/plant/y", "data")])
    assert log.damage.damaged
    assert f"{kept} of the {2 * STEPS} messages that metadata.yaml counts were read" in (
        log.damage.notes
    )
    # the bag's span says the grid went on: the lost samples are missing, not cut off
    assert log.samples == STEPS and log.missing_samples == 10
    np.testing.assert_array_equal(log.y[:30, 0], np.arange(30.0))


def test_a_db3_without_message_definitions_reads_standard_types(tmp_path: Path) -> None:
    bag = _bag(tmp_path / "old")
    _sql(bag, "DROP TABLE message_definitions")
    log = read_log(bag, measurement=[TopicField("/plant/y", "data")])
    np.testing.assert_array_equal(log.y[:, 0], np.arange(float(STEPS)))
    assert any(
        "no message_definitions table" in n and "definitions are missing" in n
        for n in log.damage.notes
    )
    with pytest.raises(LogError, match="holds no definition of its type") as info:
        read_log(bag, measurement=[TopicField("/val", "float64_value")])
    assert "fields there: none" not in str(info.value)
