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
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass, field
from typing import Any

import zstandard

from confaudit.errors import LogError
from confaudit.logs.bagtypes import BagConnection, BagRead, DefinitionFormat

SQLITE_MAGIC = b"SQLite format 3\x00"
#: Rows probed past a page SQLite cannot read: distances 1, 2, 4, ... up to this.
_PROBE_LIMIT = 1 << 24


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

    try:
        doc = YAML(typ="safe", pure=True).load(text)
    except (YAMLError, ValueError, RecursionError) as exc:
        raise LogError(f"metadata.yaml is not YAML ({type(exc).__name__})") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise LogError("metadata.yaml has no rosbag2_bagfile_information")

    def nested(d: Any, *keys: str) -> int | None:
        for k in keys:
            d = d.get(k) if isinstance(d, dict) else None
        return d if isinstance(d, int) and not isinstance(d, bool) else None

    spans: dict[str, tuple[int, int, int]] = {}
    for f in info.get("files") or []:
        if isinstance(f, dict) and isinstance(f.get("path"), str):
            start = nested(f, "starting_time", "nanoseconds_since_epoch")
            dur = nested(f, "duration", "nanoseconds")
            count = nested(f, "message_count")
            if start is not None and dur is not None and count is not None:
                spans[f["path"]] = (start, start + dur, count)
    files = tuple(str(p) for p in info.get("relative_file_paths") or [] if isinstance(p, str))
    return BagInfo(
        storage=str(info.get("storage_identifier") or ""),
        files=files,
        compression_mode=str(info.get("compression_mode") or "").lower(),
        compression_format=str(info.get("compression_format") or "").lower(),
        message_count=nested(info, "message_count"),
        start_ns=nested(info, "starting_time", "nanoseconds_since_epoch"),
        duration_ns=nested(info, "duration", "nanoseconds"),
        file_spans=spans,
    )


def decompress_file(data: bytes) -> tuple[bytes, bool]:
    """A ``.db3.zstd`` file's database, and whether the stream was complete."""
    d = zstandard.ZstdDecompressor().decompressobj()
    try:
        out = d.decompress(data)
    except zstandard.ZstdError:
        return b"", False
    return out, bool(d.eof)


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
        try:
            self.con.deserialize(bytes(image))
            self.con.execute("PRAGMA query_only = 1")
        except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
            raise LogError(f"{name}: SQLite cannot open it ({exc})") from None

    def columns(self, table: str) -> list[str]:
        try:
            return [str(r[1]) for r in self.con.execute(f"PRAGMA table_info({table})")]
        except (sqlite3.DatabaseError, UnicodeDecodeError):
            return []


def read_db3(
    data: bytes, name: str, bag: BagRead, ids: dict[str, int], *, message_zstd: bool
) -> int:
    """Add the connections and messages of one ``.db3`` to ``bag``; return messages read.

    ``ids`` maps topic names to the bag's connection ids (shared by the files of one
    bag, whose topic tables may number them differently).

    Raises
    ------
    LogError
        Not an SQLite database, or its ``topics`` table unreadable (nothing to read).
    """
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
            if conn is None or not isinstance(stamp, int) or not 0 <= stamp < 1 << 64:
                continue  # a damaged row: its stamp is no time (SQLite stores any type)
            blob = bytes(payload) if isinstance(payload, bytes | memoryview) else b""
            if message_zstd:
                blob = _unzstd(blob)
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
    except (sqlite3.DatabaseError, UnicodeDecodeError):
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
        except (sqlite3.DatabaseError, UnicodeDecodeError):
            step *= 2
            continue
        return None if row is None else int(row[0])
    return None


def _unzstd(blob: bytes) -> bytes:
    try:
        return bytes(zstandard.ZstdDecompressor().decompressobj().decompress(blob))
    except zstandard.ZstdError:
        return b""  # undecodable: counted as such when decoded
