"""Hostile ROS 2 bags: a ``metadata.yaml`` that names files outside the bag or expands
aliases without bound, and ``.db3`` databases whose tables are views (SQL that never ends,
or produces a gigabyte).

The contract (docs/log-layout.md, "What the reader does with hostile or damaged input"): a
bag's parts are inside its directory, nothing in a bag is executed, and every read ends, in
bounded memory, with a result or one line and exit 2; a stop signal ends it with 130.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from confaudit.errors import LogError
from confaudit.logs.read import read_log
from confaudit.logs.rosbag2_db3 import parse_metadata_yaml
from hostile_fixtures import KS, run_cli
from rosbag_fixtures import ros2_bag_copy

#: A query that never ends (and whose sort holds every row it produced).
ENDLESS = (
    "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c) "
    "SELECT x AS id, 1 AS topic_id, x AS timestamp, x'00' AS data FROM c"
)


@pytest.fixture
def bag(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh copy of an intact ROS 2 bag directory (``tmp_path/bag``)."""
    return ros2_bag_copy(tmp_path, tmp_path_factory.getbasetemp())


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _name_files(bag: Path, *names: str) -> None:
    meta = bag / "metadata.yaml"
    listed = "".join(f"\n  - {n}" for n in names)
    text = meta.read_text().replace(
        "relative_file_paths:\n  - bag.db3", f"relative_file_paths:{listed}"
    )
    meta.write_text(text)


def _sql(db3: Path, *statements: str) -> None:
    con = sqlite3.connect(db3)
    try:
        for s in statements:
            con.execute(s)
        con.commit()
    finally:
        con.close()


# --- metadata.yaml naming files outside the bag ---------------------------------------------


@pytest.mark.parametrize("how", ["dotdot", "absolute"])
def test_a_bag_file_outside_the_bag_is_refused_and_never_replaced(bag: Path, how: str) -> None:
    outside = bag.parent / "outside"
    outside.mkdir()
    victim = outside / "victim.db3"
    shutil.move(bag / "bag.db3", victim)  # a real database: read, it would audit
    _name_files(bag, "../outside/victim.db3" if how == "dotdot" else str(victim))
    before = _sha(victim)
    ran = run_cli(["audit", bag, "--model", KS, "--json", victim, "--force"], [victim])
    assert ran.status == 2
    assert "outside the bag directory" in ran.line and "victim.db3" in ran.line
    assert str(bag) in ran.line
    assert _sha(victim) == before


def test_a_bag_file_outside_is_never_opened(bag: Path) -> None:
    # /etc/passwd, or garbage outside: refused by its name, before a byte is read
    garbage = bag.parent / "garbage.db3"
    garbage.write_bytes(b"SQLite format 3\x00" + os.urandom(4000))
    for name in ("/etc/passwd", "../garbage.db3", "./../bag/../garbage.db3"):
        meta = (bag / "metadata.yaml").read_text()
        _name_files(bag, name)
        ran = run_cli(["audit", bag, "--model", KS])
        assert ran.status == 2 and "outside the bag directory" in ran.line, name
        assert repr(name) in ran.line
        (bag / "metadata.yaml").write_text(meta)


@pytest.mark.parametrize("metadata", [True, False])
def test_a_symlink_leading_out_of_the_bag_is_refused(bag: Path, metadata: bool) -> None:
    outside = bag.parent / "victim.db3"
    shutil.move(bag / "bag.db3", outside)
    (bag / "bag.db3").symlink_to(outside)
    if not metadata:
        (bag / "metadata.yaml").unlink()
    ran = run_cli(["audit", bag, "--model", KS])
    assert ran.status == 2 and "outside the bag directory" in ran.line


def test_a_file_inside_the_bag_by_a_longer_path_is_read(bag: Path) -> None:
    _name_files(bag, "./bag.db3")
    d = read_log(bag)
    assert d.y.shape[0] == 400


# --- SQL in a .db3 ------------------------------------------------------------------------


def test_a_messages_view_that_never_ends_is_refused_within_a_second(bag: Path) -> None:
    _sql(
        bag / "bag.db3",
        "ALTER TABLE messages RENAME TO real_messages",
        f"CREATE VIEW messages AS {ENDLESS}",
    )
    proc = subprocess.run(
        [sys.executable, "-m", "confaudit", "audit", str(bag), "--model", KS],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "messages is a view, not a plain table" in proc.stderr
    start = time.monotonic()
    with pytest.raises(LogError, match="messages is a view"):
        read_log(bag)
    assert time.monotonic() - start < 1.0


def test_a_view_of_a_gigabyte_blob_is_refused_without_allocating_it(bag: Path) -> None:
    _sql(
        bag / "bag.db3",
        "ALTER TABLE messages RENAME TO real_messages",
        "CREATE VIEW messages AS SELECT 1 AS id, 1 AS topic_id, 1 AS timestamp, "
        "zeroblob(1000000000) AS data",
    )
    ran = run_cli(["audit", bag / "bag.db3", "--model", KS])
    assert ran.status == 2 and "messages is a view" in ran.line


@pytest.mark.parametrize(
    ("statements", "found"),
    [
        (["ALTER TABLE topics RENAME TO t2", "CREATE VIEW topics AS SELECT * FROM t2"], "a view"),
        (
            [
                "ALTER TABLE messages RENAME TO m2",
                "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, "
                "timestamp INTEGER, data BLOB AS (zeroblob(1000000000)))",
            ],
            "generated columns",
        ),
    ],
)
def test_other_sql_under_the_reader_s_table_names_is_refused(
    bag: Path, statements: list[str], found: str
) -> None:
    _sql(bag / "bag.db3", *statements)
    for target in (bag, bag / "bag.db3"):
        ran = run_cli(["audit", target, "--model", KS])
        assert ran.status == 2 and found in ran.line and "not a plain table" in ran.line


def test_a_view_under_an_optional_table_name_is_never_run(bag: Path) -> None:
    # rosbags reads `schema` and `message_definitions`: the bag is read without them
    _sql(
        bag / "bag.db3",
        "DROP TABLE IF EXISTS schema",
        f"CREATE VIEW schema AS SELECT id AS schema_version FROM ({ENDLESS}) ORDER BY id DESC",
        "ALTER TABLE message_definitions RENAME TO md2",
        f"CREATE VIEW message_definitions AS SELECT md2.* FROM md2, ({ENDLESS}) AS e ORDER BY e.id",
    )
    out = bag.parent / "out.json"
    ran = subprocess.run(
        [sys.executable, "-m", "confaudit", "audit", str(bag), "--model", KS, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ran.returncode == 0, ran.stderr
    notes = json.loads(out.read_text())["damage"]["notes"]
    assert "bag.db3: its message_definitions is not a plain table: ignored" in notes


_SIGINT_SCRIPT = textwrap.dedent(
    """
    import sqlite3, sys
    from confaudit.cli._guard import StopSignals
    from confaudit.logs.rosbag2_db3 import guard_connection
    con = sqlite3.connect(":memory:")
    deadline = guard_connection(con, "x.db3", 600.0)
    with StopSignals() as stop:
        try:
            print("ready", flush=True)
            try:
                con.execute(sys.argv[1] + " ORDER BY x").fetchall()
            except sqlite3.DatabaseError as exc:
                deadline.stopped(exc)
                raise
        except KeyboardInterrupt:
            sys.exit(stop.status)
    """
)


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_stop_signal_ends_a_long_sqlite_statement(sig: signal.Signals, status: int) -> None:
    """The reader's connection lets the command line's stop signals through a statement
    that runs in SQLite (without the progress handler, Python never sees the signal)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _SIGINT_SCRIPT, ENDLESS.replace("x'00' AS data", "1")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)  # inside the statement
    sent = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - sent < 2.0
    assert proc.returncode == status, err


def test_the_command_line_stops_on_sigint_while_reading_a_hostile_bag(bag: Path) -> None:
    _sql(
        bag / "bag.db3",
        "ALTER TABLE messages RENAME TO real_messages",
        f"CREATE VIEW messages AS {ENDLESS}",
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "confaudit", "audit", str(bag), "--model", KS],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(3.0)  # start-up done: in the read (or the refusal made)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode in (2, 130), err
    assert err.count("\n") == 1 and "Traceback" not in err, err


def _run(con: sqlite3.Connection, deadline: Any, sql: str) -> None:
    """``sql`` on ``con``, an abort of its progress handler raised as what caused it."""
    try:
        con.execute(sql).fetchall()
    except sqlite3.DatabaseError as exc:
        deadline.stopped(exc)
        raise


def test_sqlite_work_has_a_deadline() -> None:
    from confaudit.logs.rosbag2_db3 import guard_connection

    con = sqlite3.connect(":memory:")
    deadline = guard_connection(con, "x.db3", 0.3)
    start = time.monotonic()
    with pytest.raises(LogError, match=r"x.db3: SQLite did not finish within 0 s"):
        _run(con, deadline, ENDLESS + " ORDER BY x")
    assert time.monotonic() - start < 1.5


def test_a_value_beyond_the_bound_is_an_error_not_an_allocation() -> None:
    from confaudit.logs.rosbag2_db3 import guard_connection

    con = sqlite3.connect(":memory:")
    guard_connection(con, "x.db3", 60.0)
    with pytest.raises(sqlite3.DataError):
        con.execute("SELECT zeroblob(1000000000)").fetchall()


# --- metadata.yaml: a billion laughs -------------------------------------------------------


def billion_laughs(levels: int = 9) -> str:
    """rosbag2 metadata whose ``storage_identifier`` expands to 10**levels strings."""
    lines = ['a0: &a0 "lol"']
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]")
    lines += [
        "rosbag2_bagfile_information:",
        "  version: 9",
        f"  storage_identifier: *a{levels}",
        "  relative_file_paths: [bag.db3]",
        f"  compression_mode: *a{levels}",
    ]
    return "\n".join(lines) + "\n"


#: ``confaudit ARGS`` in a Python that writes its peak RSS (KiB) to the file ``argv[1]``:
#: ``VmHWM``, the high-water mark of this process image alone (``ru_maxrss`` keeps that of
#: the image before ``exec``, which under ``vfork`` is the parent's: pytest's own peak).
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


def test_a_billion_laughs_metadata_is_refused_in_bounded_time_and_memory(bag: Path) -> None:
    text = billion_laughs()
    assert len(text) < 2000
    (bag / "metadata.yaml").write_text(text)
    peak, out = bag.parent / "peak", bag.parent / "out.json"
    json_out = ("--json", str(out))
    start = time.monotonic()
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            _PEAK_SCRIPT,
            str(peak),
            "audit",
            str(bag),
            "--model",
            KS,
            *json_out,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        # the kernels interpreted: the peak is the reader's, not numba compiling a kernel
        # that is not in the cache yet (over 1 GiB of LLVM on its own)
        env={**os.environ, "CONFAUDIT_KERNELS": "python"},
    )
    took = time.monotonic() - start
    peak_mib = int(peak.read_text()) / 1024
    assert proc.returncode == 0, proc.stderr
    notes = json.loads(out.read_text())["damage"]["notes"]
    assert any("aliases expand beyond" in n for n in notes), notes
    assert took < 60 and peak_mib < 1024, (took, peak_mib)


def test_aliases_within_the_bound_are_data() -> None:
    small = "a: &a [1, 2]\nrosbag2_bagfile_information:\n  relative_file_paths: [x.db3]\n  b: [*a, *a]\n"
    assert parse_metadata_yaml(small).files == ("x.db3",)
    with pytest.raises(LogError, match="aliases expand beyond"):
        parse_metadata_yaml(billion_laughs(6))
    with pytest.raises(LogError, match="refers to itself"):
        parse_metadata_yaml("rosbag2_bagfile_information: &a {x: *a}\n")
