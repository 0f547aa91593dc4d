"""Fuzz: the schema and SQL of a ROS 2 bag's ``.db3`` (docs/log-layout.md, "What the
reader does with hostile or damaged input").

Seeded databases whose tables have the wrong column types or constraints, are missing,
are shadowed by views or virtual tables, carry triggers, hold values of the wrong type
(NULLs, text where integers belong, a blob of many MiB, a huge or garbled definition), or
name topics that do not exist: the contract of the command line (exit 0, or exit 2 with
one clean line), within the case deadline, the bag itself unchanged (the reader opens it
read-only: no trigger fires, no journal is written).
"""

from __future__ import annotations

import contextlib
import functools
import shutil
import sqlite3
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from confaudit.model.file import load_model
from hostile_fixtures import KS, case_deadline, cases, digest, rng, run_cli
from rosbag_fixtures import bag_of_loop, loop

_TABLES = ("messages", "topics", "message_definitions", "schema", "metadata")


@functools.cache
def _intact(root: Path) -> Path:
    model = load_model(KS)
    root.mkdir(parents=True, exist_ok=True)
    return bag_of_loop(root, "ros2", "multiarray", loop(model), model.sample_time)


def _retyped(con: sqlite3.Connection, g: np.random.Generator) -> str:
    """``messages`` or ``topics`` made again with other column types, no constraints, and
    its values cast (SQLite keeps whatever type a value has)."""
    table = str(g.choice(["messages", "topics"]))
    cols = [r[1] for r in con.execute(f"PRAGMA table_info({table})")]
    types = [str(g.choice(["TEXT", "BLOB", "REAL", "INTEGER", "", "NUMERIC"])) for _ in cols]
    casts = [
        f"CAST({c} AS {t})" if t and g.random() < 0.7 else (c if g.random() < 0.9 else "NULL")
        for c, t in zip(cols, types, strict=True)
    ]
    con.execute(f"ALTER TABLE {table} RENAME TO old_{table}")
    con.execute(
        f"CREATE TABLE {table} ({', '.join(f'{c} {t}' for c, t in zip(cols, types, strict=True))})"
    )
    con.execute(f"INSERT INTO {table} SELECT {', '.join(casts)} FROM old_{table}")
    con.execute(f"DROP TABLE old_{table}")
    return f"retyped {table}: {types}"


def _missing(con: sqlite3.Connection, g: np.random.Generator) -> str:
    table = str(g.choice(_TABLES))
    con.execute(f"DROP TABLE {table}")
    return f"no {table}"


def _trigger(con: sqlite3.Connection, g: np.random.Generator) -> str:
    # a trigger that would wreck the bag if anything wrote to it
    table = str(g.choice(["messages", "topics"]))
    con.execute(f"CREATE TRIGGER wreck AFTER INSERT ON {table} BEGIN DELETE FROM messages; END")
    con.execute("CREATE TRIGGER wreck2 BEFORE DELETE ON topics BEGIN SELECT 1; END")
    return f"trigger on {table}"


def _shadowed(con: sqlite3.Connection, g: np.random.Generator) -> str:
    """A table replaced by a view of itself or by a virtual table of the same name."""
    table = str(g.choice(_TABLES))
    con.execute(f"ALTER TABLE {table} RENAME TO real_{table}")
    kind = str(g.choice(["view", "fts5", "rtree"]))
    if kind == "view":
        con.execute(f"CREATE VIEW {table} AS SELECT * FROM real_{table}")
    elif kind == "fts5":
        with contextlib.suppress(sqlite3.OperationalError):  # an SQLite without fts5
            con.execute(f"CREATE VIRTUAL TABLE {table} USING fts5(id, topic_id, timestamp, data)")
    else:
        with contextlib.suppress(sqlite3.OperationalError):
            con.execute(f"CREATE VIRTUAL TABLE {table} USING rtree(id, a, b)")
    return f"{table} a {kind}"


def _values(con: sqlite3.Connection, g: np.random.Generator) -> str:
    """Values of the wrong type or size in the reader's columns."""
    what = str(g.choice(["null", "blob", "definition", "garbage", "dangling", "duplicate", "type"]))
    share = int(g.integers(1, 400))
    where = f"WHERE id % 400 < {share}"
    con.execute("PRAGMA ignore_check_constraints = 1")
    if what == "null":
        col = str(g.choice(["timestamp", "topic_id", "data"]))
        # NOT NULL columns: a copy without the constraint
        con.execute("CREATE TABLE m2 (id INTEGER, topic_id INTEGER, timestamp INTEGER, data BLOB)")
        con.execute("INSERT INTO m2 SELECT * FROM messages")
        con.execute("DROP TABLE messages")
        con.execute("ALTER TABLE m2 RENAME TO messages")
        con.execute(f"UPDATE messages SET {col} = NULL {where}")
    elif what == "blob":
        size = int(g.choice([1 << 20, 24 << 20]))
        con.execute(f"UPDATE messages SET data = zeroblob({size}) WHERE id = {share}")
    elif what == "definition":
        text = str(g.choice(["", "\x00\xff", "float64 " * 40_000, "int32[" * 500, "MSG: x\n==="]))
        con.execute("UPDATE message_definitions SET encoded_message_definition = ?", (text,))
    elif what == "garbage":
        con.execute(f"UPDATE messages SET data = randomblob(id % 97) {where}")
    elif what == "dangling":
        con.execute(f"UPDATE messages SET topic_id = topic_id + 1000 {where}")
    elif what == "duplicate":
        con.execute("UPDATE topics SET name = '/plant/y'")
    else:
        con.execute(
            "UPDATE topics SET type = ?",
            (str(g.choice(["", "x" * 100_000, "a/b/c/d/e", "\x1b[2J", "std_msgs/msg/String"])),),
        )
    return f"values: {what}"


_MUTATIONS: tuple[Callable[[sqlite3.Connection, np.random.Generator], str], ...] = (
    _retyped,
    _missing,
    _trigger,
    _shadowed,
    _values,
)


def test_hostile_db3_schema_and_sql(tmp_path_factory: pytest.TempPathFactory) -> None:
    src = _intact(Path(tmp_path_factory.getbasetemp()) / "fuzz-db3")
    g = rng(31)
    for case in range(cases(15)):
        root = Path(tmp_path_factory.mktemp("db3"))
        bag = root / "bag"
        shutil.copytree(src, bag)
        (db3,) = bag.glob("*.db3")
        con = sqlite3.connect(db3)
        what = _MUTATIONS[case % len(_MUTATIONS)](con, g)
        con.commit()
        con.close()
        before = digest(db3)
        with case_deadline(60, f"case {case}: {what}"):
            run_cli(["audit", bag, "--model", KS, "--json", root / "out.json"], [db3])
            # a .db3 given alone (no metadata.yaml) takes the same path
            run_cli(["audit", db3, "--model", KS], [db3])
        assert digest(db3) == before, what
        assert sorted(p.name for p in bag.iterdir()) == sorted([db3.name, "metadata.yaml"]), (
            f"{what}: a journal or other file was left in the bag"
        )
