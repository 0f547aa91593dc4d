"""Read ROS 2 bags in the sqlite3 storage: ``metadata.yaml`` and the ``.db3`` databases.

The salvage path for what the ``rosbags`` reader refuses. A ``.db3`` is an SQLite
database with the tables ``topics(id, name, type, serialization_format, ...)``,
``messages(id, topic_id, timestamp, data)`` and, from rosbag2's schema 4 on,
``message_definitions(topic_type, encoding, encoded_message_definition, ...)``. A cut
database is opened from its bytes in memory (``sqlite3`` ``deserialize``), its header's
page count set to the pages that are there (SQLite's "in-header database size", file
format section 1.3.7), and read in ``id`` order until SQLite meets a page it cannot use;
from there the rows it can still reach are probed at doubling distances. Its pages are
what the damage report counts as chunks. ``metadata.yaml`` (rosbag2's bag information) is
parsed as YAML data only; it gives the files of a bag, its compression, and the start,
duration and message count that tell how much of the bag a damaged database lost.

Nothing in a bag is executed or reaches outside it: ``metadata.yaml`` may not expand
aliases beyond :data:`~confaudit.limits.MAX_YAML_ALIAS_NODES` nodes (a "billion laughs"
document is refused before anything is built from it), the files it names must lie inside
the bag directory (:func:`bag_part`), and of a database only plain tables are read
(:func:`check_tables`: a view, a virtual table or a generated column under the names the
reader uses would run the bag's SQL), on a read-only connection whose every statement has
a deadline and lets SIGINT and SIGTERM through (:class:`Deadline`), and whose values are
bounded by :data:`~confaudit.limits.MAX_DB3_VALUE_BYTES`.
"""

from __future__ import annotations

import os
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import quote

import zstandard

from confaudit.errors import LogError
from confaudit.limits import (
    DB3_BYTES_PER_SECOND,
    DB3_QUERY_SECONDS,
    MAX_DB3_VALUE_BYTES,
    MAX_DECOMPRESSED_BAG_BYTES,
    MAX_YAML_ALIAS_NODES,
)
from confaudit.logs.bagtypes import BagConnection, BagRead, DefinitionFormat, is_log_time

SQLITE_MAGIC = b"SQLite format 3\x00"
#: Rows probed past a page SQLite cannot read: distances 1, 2, 4, ... up to this.
_PROBE_LIMIT = 1 << 24
#: The tables the reader queries, and whether a bag is unreadable without them.
ESSENTIAL_TABLES = ("messages", "topics")
OPTIONAL_TABLES = ("message_definitions", "schema", "metadata")
#: Virtual-machine steps between two looks at the clock (and at a pending signal).
_PROGRESS_STEPS = 10_000
#: The largest log time, count or duration of a bag (unsigned 64-bit in rosbag2).
_MAX_U64 = (1 << 64) - 1


@dataclass(frozen=True)
class BagInfo:
    """What ``metadata.yaml`` says (every field optional in old versions)."""

    storage: str = ""
    files: tuple[str, ...] = ()
    compression_mode: str = ""
    compression_format: str = ""
    message_count: int | None = None
    start_ns: int | None = None
    duration_ns: int | None = None
    file_spans: dict[str, tuple[int, int, int]] = field(default_factory=dict)


def parse_metadata_yaml(text: str) -> BagInfo:
    """The fields of rosbag2's ``metadata.yaml`` that the reader uses.

    Raises
    ------
    LogError
        Not YAML, or not a ``rosbag2_bagfile_information`` mapping.
    """
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    yaml = YAML(typ="safe", pure=True)
    try:
        _check_aliases(yaml.compose(text))
        doc = yaml.load(text)
    except LogError:
        raise
    except (YAMLError, ValueError, RecursionError) as exc:
        raise LogError(f"metadata.yaml is not YAML ({type(exc).__name__})") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise LogError("metadata.yaml has no rosbag2_bagfile_information")

    def nested(d: Any, *keys: str) -> int | None:
        # a count, a time or a duration: an unsigned 64-bit integer in rosbag2, so
        # anything else (negative, 10**30, a float) says nothing
        for k in keys:
            d = d.get(k) if isinstance(d, dict) else None
        ok = isinstance(d, int) and not isinstance(d, bool) and 0 <= d <= _MAX_U64
        return d if ok else None

    def end(start: int, duration: int) -> int:
        return min(start + duration, _MAX_U64)  # a span that would pass 2**64 ends there

    spans: dict[str, tuple[int, int, int]] = {}
    files_ = info.get("files")
    for f in files_ if isinstance(files_, list) else []:
        if isinstance(f, dict) and isinstance(f.get("path"), str):
            start = nested(f, "starting_time", "nanoseconds_since_epoch")
            dur = nested(f, "duration", "nanoseconds")
            count = nested(f, "message_count")
            if start is not None and dur is not None and count is not None:
                spans[f["path"]] = (start, end(start, dur), count)
    start_ns = nested(info, "starting_time", "nanoseconds_since_epoch")
    duration_ns = nested(info, "duration", "nanoseconds")
    if start_ns is not None and duration_ns is not None:
        duration_ns = end(start_ns, duration_ns) - start_ns
    named = info.get("relative_file_paths")
    files = tuple(p for p in named if isinstance(p, str)) if isinstance(named, list) else ()
    return BagInfo(
        storage=str(info.get("storage_identifier") or ""),
        files=files,
        compression_mode=str(info.get("compression_mode") or "").lower(),
        compression_format=str(info.get("compression_format") or "").lower(),
        message_count=nested(info, "message_count"),
        start_ns=start_ns,
        duration_ns=duration_ns,
        file_spans=spans,
    )


def _check_aliases(root: Any) -> None:
    """Raise :class:`LogError` when the composed document's aliases expand to more than
    :data:`MAX_YAML_ALIAS_NODES` nodes beyond the document's own, or refer to themselves.

    An alias is the node it names (ruamel composes it as the same object), so the size of
    the expanded tree is counted per distinct node, once, in a walk over the graph: a
    document of nested aliases (``a: &a [x, x, ...]``, ``b: &b [*a, *a, ...]``, ...) has
    few nodes and an exponential expansion, which ``str`` or any walk of the loaded data
    would take forever to produce.
    """
    from ruamel.yaml.nodes import MappingNode, SequenceNode

    def children(node: Any) -> list[Any]:
        if isinstance(node, MappingNode):
            return [x for pair in node.value for x in pair]
        if isinstance(node, SequenceNode):
            return list(node.value)
        return []

    size: dict[int, int] = {}  # node id -> nodes of its expanded tree
    distinct = 0
    stack: list[tuple[Any, bool]] = [(root, False)] if root is not None else []
    open_: set[int] = set()
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            open_.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in children(node))
            if size[key] - distinct > MAX_YAML_ALIAS_NODES:
                raise LogError(
                    f"metadata.yaml: its aliases expand beyond {MAX_YAML_ALIAS_NODES} nodes "
                    "(refused)"
                )
            continue
        if key in size:
            continue
        if key in open_:
            raise LogError("metadata.yaml: an alias refers to itself (refused)")
        open_.add(key)
        distinct += 1
        stack.append((node, True))
        stack.extend((c, False) for c in children(node) if id(c) not in size)


def bag_part(bag: Path, name: str) -> Path:
    """The file ``name`` (from ``metadata.yaml``'s ``relative_file_paths``) of the bag
    directory ``bag``, when it lies inside it.

    Raises
    ------
    LogError
        An absolute path, a ``..`` component, or a path that symbolic links lead out of
        the bag directory: a bag's parts are inside it (as ``rosbags`` reads them).
    """
    pure = PurePosixPath(name)
    outside = pure.is_absolute() or ".." in pure.parts or "\\" in name or not pure.parts
    target = bag / name
    if not outside:
        root = os.path.realpath(bag)
        outside = not os.path.realpath(target).startswith(root.rstrip(os.sep) + os.sep)
    if outside:
        raise LogError(f"{bag}: metadata.yaml names {name!r}, outside the bag directory: refused")
    return target


class Deadline:
    """A connection's progress handler: SQLite's work on one database ends by the
    deadline, and a stop signal (SIGINT, SIGTERM) arriving during a long statement ends
    it too.

    SQLite calls the handler every :data:`_PROGRESS_STEPS` virtual-machine steps; Python
    runs a pending signal handler there, and the ``sqlite3`` module turns any exception
    (the :class:`KeyboardInterrupt` of the command line's handler) into an aborted
    statement. :meth:`stopped` tells, from the ``OperationalError`` that comes out, what
    ended it: raised again as the deadline's :class:`LogError` or as the interrupt.
    """

    def __init__(self, con: sqlite3.Connection, name: str, seconds: float) -> None:
        self.name = name
        self.seconds = seconds
        self.end = time.monotonic() + seconds
        self.late = False
        con.set_progress_handler(self, _PROGRESS_STEPS)

    def __call__(self) -> int:
        if time.monotonic() > self.end:
            self.late = True
            return 1
        return 0

    def stopped(self, exc: BaseException) -> None:
        """Raise what ended the statement when ``exc`` is an abort of this handler."""
        if not isinstance(exc, sqlite3.OperationalError) or "interrupt" not in str(exc):
            return
        if self.late:
            raise LogError(
                f"{self.name}: SQLite did not finish within {self.seconds:.0f} s (refused)"
            ) from None
        raise KeyboardInterrupt


def db3_seconds(size: int) -> float:
    """The time SQLite may take over a database of ``size`` bytes."""
    return DB3_QUERY_SECONDS + size / DB3_BYTES_PER_SECOND


def guard_connection(con: sqlite3.Connection, name: str, seconds: float) -> Deadline:
    """Bound what ``con`` may do: no writes, values of at most
    :data:`MAX_DB3_VALUE_BYTES`, and all its work within ``seconds`` (the
    :class:`Deadline` returned)."""
    con.setlimit(sqlite3.SQLITE_LIMIT_LENGTH, MAX_DB3_VALUE_BYTES)
    con.execute("PRAGMA query_only = 1")
    con.execute("PRAGMA trusted_schema = 0")
    return Deadline(con, name, seconds)


def check_tables(
    con: sqlite3.Connection, name: str, deadline: Deadline
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The tables of the reader that are plain tables, and the optional ones
    (``message_definitions``, ...) present but left unread; raise when ``messages`` or
    ``topics`` is anything but a plain table.

    A plain table is a ``CREATE TABLE`` of ``sqlite_master`` without generated columns:
    a view (or a virtual table, or a generated column) would run the bag's own SQL on
    every read, which can take forever (a recursive CTE) or produce a value of any size
    (``zeroblob``). Anything under an optional table's name that is not a plain table is
    left unread.

    Raises
    ------
    LogError
        ``messages`` or ``topics`` is missing or not a plain table.
    sqlite3.DatabaseError, UnicodeDecodeError
        SQLite cannot read the schema.
    """
    wanted = ESSENTIAL_TABLES + OPTIONAL_TABLES
    try:
        rows = con.execute(
            "SELECT type, name, sql FROM sqlite_master WHERE lower(name) IN "
            f"({', '.join('?' * len(wanted))})",
            wanted,
        ).fetchall()
    except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
        deadline.stopped(exc)
        raise
    kinds: dict[str, list[str]] = {}
    for kind, table, sql in rows:
        virtual = kind == "table" and not str(sql or "").lstrip().upper().startswith("CREATE TABLE")
        kinds.setdefault(str(table).lower(), []).append("virtual table" if virtual else str(kind))
    good, odd = [], []
    for table in wanted:
        seen = kinds.get(table, [])
        if seen == ["table"] and not _generated(con, table, deadline):
            good.append(table)
        elif table in OPTIONAL_TABLES and seen:
            odd.append(table)
        elif table in ESSENTIAL_TABLES:
            if not seen:
                raise LogError(f"{name}: no {table} table: not a rosbag2 database")
            what = "a table with generated columns" if seen == ["table"] else "a " + seen[0]
            what = next((f"a {k}" for k in seen if k != "table"), what)
            raise LogError(
                f"{name}: its {table} is {what}, not a plain table: SQL in a bag is never "
                "run (refused)"
            )
    return tuple(good), tuple(odd)


def _generated(con: sqlite3.Connection, table: str, deadline: Deadline) -> bool:
    """Whether ``table`` has a generated column (``table_xinfo``'s hidden 2 or 3)."""
    try:
        return any(r[6] in (2, 3) for r in con.execute(f"PRAGMA table_xinfo({table})"))
    except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
        deadline.stopped(exc)
        return True


def db3_tables(path: Path) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
    """:func:`check_tables` of the ``.db3`` file at ``path``, opened read-only and
    immutable; ``None`` when SQLite cannot open it (the salvage reader then reads it from
    its bytes).

    Raises
    ------
    LogError
        ``messages`` or ``topics`` is not a plain table.
    """
    uri = f"file:{quote(os.path.abspath(path))}?mode=ro&immutable=1"
    try:
        con = sqlite3.connect(uri, uri=True)
    except sqlite3.DatabaseError:
        return None
    try:
        deadline = guard_connection(con, path.name, db3_seconds(os.path.getsize(path)))
        return check_tables(con, path.name, deadline)
    except (sqlite3.DatabaseError, UnicodeDecodeError):
        return None
    finally:
        con.close()


class Budget:
    """What the zstd decompression of one bag may still produce, in bytes
    (:data:`~confaudit.limits.MAX_DECOMPRESSED_BAG_BYTES` at the start)."""

    def __init__(self, left: int = MAX_DECOMPRESSED_BAG_BYTES) -> None:
        self.left = left

    def refuse(self, name: str, what: str) -> LogError:
        return LogError(
            f"{name}: {what} decompresses to more than the {MAX_DECOMPRESSED_BAG_BYTES >> 20} "
            "MiB a bag may hold (refused)"
        )


#: Compressed bytes handed to the decompressor at a time: a zstd block of at most
#: 128 KiB takes 4 bytes at least (an RLE block), so one step produces at most 32 MiB.
_ZSTD_STEP = 1024


def unzstd(data: bytes, limit: int) -> tuple[bytes | None, bool, int]:
    """The first zstd frame of ``data`` decompressed (``None`` when it states, or reaches,
    more than ``limit`` bytes), whether it was complete, and the bytes decompressed.

    Incremental: the frame header's content size (when stated) is held to ``limit`` before
    anything is decompressed, and the output is measured after every
    :data:`_ZSTD_STEP` bytes of input, so a bomb costs ``limit`` plus 32 MiB at most
    (``rosbags``' reader decompresses a whole file, first to ``$TMPDIR``).
    """
    try:
        stated = zstandard.get_frame_parameters(data).content_size
    except zstandard.ZstdError:
        return b"", False, 0
    if stated != zstandard.CONTENTSIZE_UNKNOWN and stated > limit:
        return None, False, 0
    d = zstandard.ZstdDecompressor().decompressobj()
    parts: list[bytes] = []
    size = 0
    view = memoryview(data)
    try:
        for at in range(0, len(data), _ZSTD_STEP):
            part = d.decompress(view[at : at + _ZSTD_STEP])
            size += len(part)
            if size > limit:
                return None, False, size
            parts.append(part)
            if d.eof:
                break
    except zstandard.ZstdError:
        return b"".join(parts), False, size
    return b"".join(parts), bool(d.eof), size


def decompress_file(data: bytes, name: str, budget: Budget) -> tuple[bytes, bool]:
    """A ``.db3.zstd`` file's database, and whether the stream was complete.

    Raises
    ------
    LogError
        It states or reaches more than the bag's :class:`Budget`.
    """
    out, complete, _ = unzstd(data, budget.left)
    if out is None:
        raise budget.refuse(name, "its zstd stream")
    budget.left -= len(out)
    return out, complete


class _Db:
    """One database opened from its (possibly cut) bytes."""

    def __init__(self, data: bytes, name: str) -> None:
        if not data.startswith(SQLITE_MAGIC) or len(data) < 100:
            raise LogError(f"{name}: not an SQLite database (a .db3 bag file)")
        ps = int.from_bytes(data[16:18], "big")
        self.page_size = 65536 if ps == 1 else ps
        if self.page_size < 512 or self.page_size & (self.page_size - 1):
            raise LogError(f"{name}: SQLite header damaged (page size {ps})")
        self.pages_in_file = len(data) // self.page_size
        stated = int.from_bytes(data[28:32], "big")
        valid = data[24:28] == data[92:96] and stated > 0
        self.pages_stated = stated if valid else None
        self.truncated = len(data) % self.page_size != 0 or (
            self.pages_stated is not None and self.pages_stated > self.pages_in_file
        )
        image = bytearray(data[: self.pages_in_file * self.page_size])
        image[28:32] = self.pages_in_file.to_bytes(4, "big")
        image[18:20] = b"\x01\x01"  # rollback journal: a WAL header would ask for the -wal file
        self.con = sqlite3.connect(":memory:")
        # a damaged page can hold any bytes in a TEXT column (names sqlite3 still decodes
        # strictly: hence UnicodeDecodeError beside DatabaseError below)
        self.con.text_factory = lambda raw: raw.decode("utf-8", "replace")
        self.deadline = guard_connection(self.con, name, db3_seconds(len(data)))
        try:
            self.con.deserialize(bytes(image))
            self.con.execute("PRAGMA query_only = 1")
        except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
            self.deadline.stopped(exc)
            raise LogError(f"{name}: SQLite cannot open it ({exc})") from None
        try:
            self.tables, self.ignored = check_tables(self.con, name, self.deadline)
        except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
            raise LogError(f"{name}: SQLite cannot read its schema ({exc})") from None

    def columns(self, table: str) -> list[str]:
        if table not in self.tables:
            return []  # missing, or not a plain table: never queried
        try:
            return [str(r[1]) for r in self.con.execute(f"PRAGMA table_info({table})")]
        except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
            self.deadline.stopped(exc)
            return []


def read_db3(
    data: bytes,
    name: str,
    bag: BagRead,
    ids: dict[str, int],
    *,
    message_zstd: bool,
    budget: Budget | None = None,
) -> int:
    """Add the connections and messages of one ``.db3`` to ``bag``; return messages read.

    ``ids`` maps topic names to the bag's connection ids (shared by the files of one
    bag, whose topic tables may number them differently); ``budget`` what the
    decompression of message-compressed payloads may still produce (shared likewise).

    Raises
    ------
    LogError
        Not an SQLite database, or its ``topics`` table unreadable (nothing to read); its
        payloads decompress beyond ``budget``.
    """
    budget = Budget() if budget is None else budget
    db = _Db(data, name)
    if db.truncated:
        bag.truncated = bag.damaged = True
        have = f"{db.pages_in_file} of its {db.pages_stated}" if db.pages_stated else "part of its"
        bag.notes.append(f"{name} is cut: {have} pages are in the file (truncated)")
    if db.pages_stated is not None:
        bag.chunks_total = (bag.chunks_total or 0) + db.pages_stated
        bag.chunks_lost += max(0, db.pages_stated - db.pages_in_file)
    else:
        bag.chunks_total = None
    if "message_definitions" in db.ignored:
        bag.notes.append(f"{name}: its message_definitions is not a plain table: ignored")
    elif not db.columns("message_definitions"):
        bag.notes.append(
            f"{name}: no message_definitions table (an older rosbag2): the definitions are "
            "missing; standard types (std_msgs, sensor_msgs, geometry_msgs, ...) are read "
            "with rosbags' type store"
        )
    local = _topics(db, name, bag, ids)
    count = 0
    last = 0  # the last id read
    base = 0  # no probe starts at or before this id
    first_error: str | None = None
    at_error = 0
    while True:
        rows, error = _rows_from(db, last)
        for rowid, topic_id, stamp, payload in rows:
            last = rowid if isinstance(rowid, int) else last
            conn = local.get(topic_id)
            if conn is None:
                continue
            if not is_log_time(stamp):
                bag.bad_times += 1  # its stamp is no time (SQLite stores any type)
                continue
            blob = bytes(payload) if isinstance(payload, bytes | memoryview) else b""
            if message_zstd:
                blob = _unzstd(blob, name, budget)
            bag.add(conn, int(stamp), blob)
            count += 1
        if error is None:
            break
        if first_error is None:
            first_error = f"after the message with id {last}" if last else "before any message"
            first_error += f" ({error})"
            at_error = count
        bag.damaged = True
        base = max(base, last)
        nxt = _probe(db, base)
        if nxt is None or nxt <= base:
            break
        base, last = nxt, nxt - 1
    if first_error is not None:
        later = count - at_error
        bag.notes.append(
            f"{name}: SQLite cannot read the messages {first_error}"
            + (f"; {later} later messages were still reached" if later else "")
        )
    return count


def _topics(db: _Db, name: str, bag: BagRead, ids: dict[str, int]) -> dict[int, int]:
    """The database's topic ids -> the bag's connection ids (new connections added)."""
    defs = _definitions(db)
    cols = db.columns("topics")
    want = [c for c in ("id", "name", "type", "serialization_format") if c in cols]
    if len(want) < 4:
        raise LogError(f"{name}: its topics table is unreadable or not rosbag2's")
    try:
        rows = db.con.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
    except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
        db.deadline.stopped(exc)
        raise LogError(f"{name}: its topics table is unreadable ({exc})") from None
    local: dict[int, int] = {}
    for tid, topic, msgtype, fmt in rows:
        if not isinstance(tid, int):
            continue  # a damaged row of the topics table
        topic, msgtype = str(topic), str(msgtype)
        if topic not in ids:
            ids[topic] = len(ids) + 1
            text, enc = defs.get(msgtype, ("", ""))
            bag.connections[ids[topic]] = BagConnection(
                id=ids[topic],
                topic=topic,
                msgtype=msgtype,
                definition=text,
                definition_format=enc,
                serialization=str(fmt),
            )
        local[int(tid)] = ids[topic]
    return local


def _definitions(db: _Db) -> dict[str, tuple[str, DefinitionFormat]]:
    if "encoded_message_definition" not in db.columns("message_definitions"):
        return {}
    try:
        rows = db.con.execute(
            "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
        ).fetchall()
    except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
        db.deadline.stopped(exc)
        return {}
    out: dict[str, tuple[str, DefinitionFormat]] = {}
    for typ, enc, text in rows:
        fmt: DefinitionFormat = "ros2idl" if enc == "ros2idl" else "ros2msg"
        if isinstance(text, str) and text:
            out[str(typ)] = (text, fmt)
    return out


def _rows_from(db: _Db, last: int) -> tuple[list[tuple[Any, ...]], str | None]:
    """Rows with ``id > last`` in id order, up to the first page SQLite cannot read."""
    rows: list[tuple[Any, ...]] = []
    try:
        cur = db.con.execute(
            "SELECT id, topic_id, timestamp, data FROM messages WHERE id > ? ORDER BY id", (last,)
        )
        for row in cur:
            rows.append(row)
    except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
        db.deadline.stopped(exc)
        return rows, str(exc)
    return rows, None


def _probe(db: _Db, last: int) -> int | None:
    """The first id past ``last`` that SQLite can still reach, or None."""
    step = 1
    while step <= _PROBE_LIMIT:
        try:
            row = db.con.execute(
                "SELECT id FROM messages WHERE id >= ? ORDER BY id LIMIT 1", (last + step,)
            ).fetchone()
        except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
            db.deadline.stopped(exc)
            step *= 2
            continue
        return None if row is None else int(row[0])
    return None


def _unzstd(blob: bytes, name: str, budget: Budget) -> bytes:
    """A message-compressed payload; ``b""`` (undecodable: counted as such when decoded)
    when it is damaged or beyond :data:`MAX_DB3_VALUE_BYTES`.

    Raises
    ------
    LogError
        The bag's payloads decompress to more than its :class:`Budget`.
    """
    before = budget.left
    out, complete, produced = unzstd(blob, min(MAX_DB3_VALUE_BYTES, before))
    # what was decompressed counts, kept or not: a bag of payloads that each stop at the
    # bound of a value runs out of budget after a few of them, not after hours
    budget.left -= min(produced, before)
    if out is None and before <= MAX_DB3_VALUE_BYTES:
        raise budget.refuse(name, "its messages' zstd payloads")
    return out if out is not None and complete else b""
