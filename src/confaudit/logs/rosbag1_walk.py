"""Read a ROS 1 bag (format 2.0) in file order and recover every intact chunk.

The salvage path for ``.bag`` files that the ``rosbags`` reader refuses (truncated,
unindexed, damaged): records are framed from the magic (``header_len u32, header,
data_len u32, data``; a header is ``field_len u32, name=value`` fields; ROS wiki, "Bag
Format 2.0"). A chunk (op ``0x05``) is used only if it lies wholly in the file,
decompresses (``none``, ``bz2``, ``lz4``) to exactly its stated size and its records frame
exactly; any other chunk is counted lost. When a top-level record cannot be framed, the walk
re-synchronises on the next chunk header that frames. The bag header's ``chunk_count`` gives
the number of chunks the bag was closed with; the index section (connections and chunk
infos at ``index_pos``), when it is intact, gives the time span of each lost chunk. ROS 1
bags carry no checksums, so damage inside a payload is found only when it breaks the
framing. Nothing is executed.
"""

from __future__ import annotations

import bz2
import struct
from dataclasses import dataclass

import lz4.frame

from confaudit.logs.bagtypes import BagConnection, BagRead

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG_DATA = 0x02
OP_BAG_HEADER = 0x03
OP_INDEX_DATA = 0x04
OP_CHUNK = 0x05
OP_CHUNK_INFO = 0x06
OP_CONNECTION = 0x07
#: A header field longer than this is not a header (a bag's largest are definitions).
_MAX_FIELD = 1 << 24
#: How far before an ``op=\x05`` field a chunk record may start (its other fields are short).
_RESYNC_BACK = 512


class _Bad(Exception):
    """A record that does not frame."""


@dataclass(frozen=True)
class _Record:
    start: int
    header: dict[str, bytes]
    data_start: int
    end: int

    @property
    def op(self) -> int:
        v = self.header.get("op", b"")
        if len(v) != 1:
            raise _Bad
        return v[0]


def _fields(buf: bytes | memoryview, start: int, end: int) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = start
    while pos < end:
        if end - pos < 4:
            raise _Bad
        (n,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if n > end - pos or n > _MAX_FIELD:
            raise _Bad
        item = bytes(buf[pos : pos + n])
        name, eq, value = item.partition(b"=")
        if not eq:
            raise _Bad
        try:
            out[name.decode("ascii")] = value
        except UnicodeDecodeError:
            raise _Bad from None
        pos += n
    return out


def _record(buf: bytes | memoryview, pos: int) -> _Record:
    """The record at ``pos`` (raises :class:`_Bad` if it runs past the end or is malformed)."""
    size = len(buf)
    if size - pos < 4:
        raise _Bad
    (hlen,) = struct.unpack_from("<I", buf, pos)
    hstart = pos + 4
    if hlen > size - hstart:
        raise _Bad
    header = _fields(buf, hstart, hstart + hlen)
    dpos = hstart + hlen
    if size - dpos < 4:
        raise _Bad
    (dlen,) = struct.unpack_from("<I", buf, dpos)
    if dlen > size - dpos - 4:
        raise _Bad
    rec = _Record(pos, header, dpos + 4, dpos + 4 + dlen)
    _ = rec.op
    return rec


def _u32(v: bytes) -> int:
    if len(v) != 4:
        raise _Bad
    return int(struct.unpack("<I", v)[0])


def _u64(v: bytes) -> int:
    if len(v) != 8:
        raise _Bad
    return int(struct.unpack("<Q", v)[0])


def _time(v: bytes) -> int:
    """A ROS 1 ``time`` (``secs u32, nsecs u32``) in ns."""
    if len(v) != 8:
        raise _Bad
    secs, nsecs = struct.unpack("<II", v)
    return int(secs) * 1_000_000_000 + int(nsecs)


def _text(v: bytes) -> str:
    try:
        return v.decode("utf-8")
    except UnicodeDecodeError:
        raise _Bad from None


def _connection(buf: bytes | memoryview, rec: _Record) -> BagConnection:
    conn = _u32(rec.header.get("conn", b""))
    topic = _text(rec.header.get("topic", b""))
    inner = _fields(buf, rec.data_start, rec.end)
    msgtype = _text(inner.get("type", b""))
    if not topic or not msgtype:
        raise _Bad
    return BagConnection(
        id=conn,
        topic=topic,
        msgtype=msgtype,
        definition=_text(inner.get("message_definition", b"")),
        definition_format="ros1msg",
        serialization="ros1",
    )


class _Walker:
    def __init__(self, data: bytes) -> None:
        self.data = data
        self.out = BagRead(kind="rosbag1", summary_intact=False)
        self.index_pos = 0
        self.chunk_count: int | None = None
        self.recovered: set[int] = set()
        self.lost: set[int] = set()
        self.infos: list[tuple[int, int, int, frozenset[int]]] = []

    def run(self) -> BagRead:
        out, data = self.out, self.data
        pos = self._bag_header(len(MAGIC))
        end = self.index_pos if self.index_pos and self.index_pos <= len(data) else len(data)
        self._walk(pos, end)
        if self.index_pos and self.index_pos <= len(data):
            self._index()
        elif self.index_pos:
            out.truncated = out.damaged = True
            out.notes.append(
                f"file ends at byte {len(data)} before its index (at byte {self.index_pos}): "
                "truncated"
            )
        else:
            out.damaged = True
            out.notes.append("the bag is not indexed (its recording did not close it)")
        if self.chunk_count is not None:
            out.chunks_total = self.chunk_count
            out.chunks_lost = max(self.chunk_count - len(self.recovered), len(self.lost))
        else:
            out.chunks_lost = len(self.lost)
        for start, t0, t1, conns in self.infos:
            if start not in self.recovered:
                out.lost_spans.append((t0, t1, conns))
        if out.chunks_lost:
            out.damaged = True
        return out

    def _bag_header(self, pos: int) -> int:
        try:
            rec = _record(self.data, pos)
            if rec.op != OP_BAG_HEADER:
                raise _Bad
            self.index_pos = _u64(rec.header.get("index_pos", b""))
            if self.index_pos:
                self.chunk_count = _u32(rec.header.get("chunk_count", b""))
            return rec.end
        except _Bad:
            self.out.damaged = True
            self.out.notes.append("bag header unreadable: total number of chunks unknown")
            return self._resync(pos)

    def _walk(self, pos: int, end: int) -> None:
        data = self.data
        while pos < end:
            try:
                rec = _record(data[:end], pos)
                op = rec.op
            except _Bad:
                if end - pos < 8 or _record_cut(data, pos, end):
                    self.out.truncated = self.out.damaged = True
                    self.out.notes.append(
                        f"file cut at byte {len(data)} inside the record at byte {pos}"
                    )
                    return
                self.out.damaged = True
                nxt = self._resync(pos + 1, end)
                self.out.notes.append(
                    f"bytes {pos}..{nxt} do not frame as records: skipped to the next chunk"
                )
                pos = nxt
                continue
            if op == OP_CHUNK:
                self._chunk(rec)
            elif op == OP_CONNECTION:
                self._add_connection(rec)
            pos = rec.end

    def _chunk(self, rec: _Record) -> None:
        data = self.data
        try:
            compression = _text(rec.header.get("compression", b""))
            size = _u32(rec.header.get("size", b""))
            raw = data[rec.data_start : rec.end]
            if compression == "none":
                body = raw
            elif compression == "bz2":
                body = bz2.decompress(raw)
            elif compression == "lz4":
                body = lz4.frame.decompress(raw)
            else:
                self.out.notes.append(f"chunk at byte {rec.start}: compression {compression!r}")
                raise _Bad
            if len(body) != size:
                raise _Bad
            found = self._chunk_records(body)
        except (_Bad, OSError, ValueError, RuntimeError, EOFError):
            self.lost.add(rec.start)
            self.out.damaged = True
            self.out.notes.append(f"chunk at byte {rec.start} is damaged: lost")
            return
        self.recovered.add(rec.start)
        for conn in found[0]:
            self.out.connections.setdefault(conn.id, conn)
        for c, t, payload in found[1]:
            self.out.add(c, t, payload)

    def _chunk_records(
        self, body: bytes
    ) -> tuple[list[BagConnection], list[tuple[int, int, bytes]]]:
        """The connection and message records of a decompressed chunk (every record must
        frame exactly). Message records, nearly all of them, are framed inline: the
        general :func:`_record` costs a dict per record."""
        conns: list[BagConnection] = []
        msgs: list[tuple[int, int, bytes]] = []
        unpack = struct.unpack_from
        pos, size = 0, len(body)
        while pos < size:
            if size - pos < 4:
                raise _Bad
            (hlen,) = unpack("<I", body, pos)
            q, he = pos + 4, pos + 4 + hlen
            if he + 4 > size:
                raise _Bad
            op = conn = stamp = b""
            while q < he:
                if he - q < 4:
                    raise _Bad
                (n,) = unpack("<I", body, q)
                q += 4
                if n > he - q:
                    raise _Bad
                item = body[q : q + n]
                if item[:3] == b"op=":
                    op = item[3:]
                elif item[:5] == b"conn=":
                    conn = item[5:]
                elif item[:5] == b"time=":
                    stamp = item[5:]
                elif b"=" not in item:
                    raise _Bad
                q += n
            (dlen,) = unpack("<I", body, he)
            ds = he + 4
            if dlen > size - ds:
                raise _Bad
            if op == b"\x02":
                msgs.append((_u32(conn), _time(stamp), body[ds : ds + dlen]))
            elif op == b"\x07":
                conns.append(_connection(body, _record(body, pos)))
            else:
                raise _Bad
            pos = ds + dlen
        return conns, msgs

    def _add_connection(self, rec: _Record) -> None:
        try:
            conn = _connection(self.data, rec)
        except _Bad:
            self.out.notes.append(f"connection record at byte {rec.start} unreadable")
            return
        self.out.connections.setdefault(conn.id, conn)

    def _index(self) -> None:
        """Connections and chunk infos of the index section; it is the summary."""
        data, pos = self.data, self.index_pos
        try:
            while pos < len(data):
                rec = _record(data, pos)
                if rec.op == OP_CONNECTION:
                    conn = _connection(data, rec)
                    self.out.connections.setdefault(conn.id, conn)
                elif rec.op == OP_CHUNK_INFO:
                    self.infos.append(self._chunk_info(rec))
                else:
                    raise _Bad
                pos = rec.end
        except _Bad:
            self.out.damaged = True
            self.out.notes.append(f"index section damaged at byte {pos}: ignored from there")
            return
        self.out.summary_intact = len(self.infos) == self.chunk_count

    def _chunk_info(self, rec: _Record) -> tuple[int, int, int, frozenset[int]]:
        h = rec.header
        start = _u64(h.get("chunk_pos", b""))
        t0, t1 = _time(h.get("start_time", b"")), _time(h.get("end_time", b""))
        count = _u32(h.get("count", b""))
        body = self.data[rec.data_start : rec.end]
        if len(body) != 8 * count:
            raise _Bad
        conns = frozenset(struct.unpack_from("<I", body, 8 * i)[0] for i in range(count))
        return start, t0, t1, conns

    def _resync(self, pos: int, end: int | None = None) -> int:
        """The next position at or after ``pos`` where a chunk record frames (else ``end``)."""
        data = self.data
        stop = len(data) if end is None else end
        needle = b"\x04\x00\x00\x00op=\x05"
        at = data.find(needle, pos, stop)
        while at >= 0:
            for start in range(max(pos, at - _RESYNC_BACK), at - 3):
                try:
                    rec = _record(data[:stop], start)
                except _Bad:
                    continue
                if rec.op == OP_CHUNK and start + 8 <= at < rec.data_start:
                    return start
            at = data.find(needle, at + 1, stop)
        return stop


def _record_cut(data: bytes, pos: int, end: int) -> bool:
    """The record at ``pos`` states lengths that run past ``end``: the file was cut there."""
    try:
        (hlen,) = struct.unpack_from("<I", data, pos)
        if pos + 4 + hlen > end:
            return bool(hlen <= _MAX_FIELD)
        _fields(data, pos + 4, pos + 4 + hlen)
        return True  # the header frames, so it is the data that runs past the end
    except (_Bad, struct.error):
        return False


def walk_bag(data: bytes) -> BagRead:
    """Recover what can be read of the ROS 1 bag ``data`` (which starts with the magic)."""
    return _Walker(data).run()
