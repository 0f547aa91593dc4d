"""Read a ROS 1 bag (format 2.0) in file order and recover every intact chunk.

The salvage path for ``.bag`` files that the ``rosbags`` reader refuses (truncated,
unindexed, damaged), and the reader of intact ones: records are framed from the magic
(``header_len u32, header, data_len u32, data``; a header is ``field_len u32, name=value``
fields; ROS wiki, "Bag Format 2.0"). The whole file is walked, whatever the bag header's
``index_pos`` says, so a wrong ``index_pos`` loses nothing; the index section's
connection and chunk info records are read where the walk meets them. A chunk (op
``0x05``) is used only if it lies wholly in the file, decompresses (``none``, ``bz2``,
``lz4``) to exactly its stated size and its records frame exactly; any other chunk is
counted lost. When a top-level record cannot be framed, the walk re-synchronises on the
next record of the bag's own kinds (chunk, index data, chunk info, connection) whose
header frames, so one damaged record costs its own chunk and no other; only a record that
runs past the end of the file with nothing that frames after it is a cut. The bag
header's ``chunk_count`` gives the number of chunks the bag was closed with; the chunk
infos, when they were read, give the time span of each lost chunk.

Decompression is bounded before it starts: a chunk stating more than
:data:`~confaudit.limits.MAX_BAG_CHUNK_BYTES` uncompressed, or more than the bag's
inflation budget (:func:`~confaudit.limits.bag_inflation_budget`) leaves, is lost without
being decompressed, and a chunk is decompressed incrementally to at most one byte past
its stated size, so a chunk that inflates beyond what it states costs that much memory and
no more. ROS 1 bags carry no checksums, so damage inside a payload is found only when it
breaks the framing. Nothing is executed. The walk is linear in the size of the file: the
records are read in place (offsets into the file's bytes, no copies of the rest of the
file), and re-synchronisation looks at each candidate position once.
"""

from __future__ import annotations

import bz2
import struct
from dataclasses import dataclass

import lz4.frame
import numpy as np

from confaudit.limits import MAX_BAG_CHUNK_BYTES, bag_inflation_budget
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
#: How far before its ``op`` field a record may start when the walk re-synchronises. The
#: writers put ``op`` first (``rosbags``) or in alphabetical order (ROS's own ``rosbag``:
#: after ``chunk_pos``, ``compression``, ``conn``, ``count``, ``end_time``, all short).
_RESYNC_BACK = 512
#: Longest header of a record the walk re-synchronises on (those records' headers are a
#: few short fields: a topic name is the longest).
_RESYNC_HEADER = 1 << 12
#: A chunk record's ``op`` field, as a writer frames it.
_CHUNK_OP = b"\x04\x00\x00\x00op=\x05"
#: Most header fields before ``op`` in a record the walk re-synchronises on.
_RESYNC_FIELDS = 8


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


def _fields(buf: bytes, start: int, end: int) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = start
    while pos < end:
        if end - pos < 4:
            raise _Bad
        (n,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if n > end - pos or n > _MAX_FIELD:
            raise _Bad
        item = buf[pos : pos + n]
        name, eq, value = item.partition(b"=")
        if not eq:
            raise _Bad
        try:
            out[name.decode("ascii")] = value
        except UnicodeDecodeError:
            raise _Bad from None
        pos += n
    return out


def _record(buf: bytes, pos: int, end: int | None = None, max_header: int = -1) -> _Record:
    """The record at ``pos`` that ends by ``end`` (default: the end of ``buf``); raises
    :class:`_Bad` if it runs past ``end``, its header is longer than ``max_header`` (when
    given) or it is malformed. Reads ``buf`` in place."""
    size = len(buf) if end is None else end
    if size - pos < 4:
        raise _Bad
    (hlen,) = struct.unpack_from("<I", buf, pos)
    hstart = pos + 4
    if hlen > size - hstart or 0 <= max_header < hlen:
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


def _connection(buf: bytes, rec: _Record) -> BagConnection:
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


def _decompress_chunk(compression: str, raw: bytes, size: int) -> bytes:
    """The ``size`` bytes that the chunk data ``raw`` decompresses to (ROS 1 ``none``,
    ``bz2``, ``lz4`` frame), decompressed incrementally to at most ``size + 1`` bytes.

    Raises
    ------
    _Bad
        The data decompresses to more or fewer than ``size`` bytes, is not one complete
        stream, or the compression is unknown.
    """
    if compression == "none":
        body = raw
    elif compression in ("bz2", "lz4"):
        dec = bz2.BZ2Decompressor() if compression == "bz2" else lz4.frame.LZ4FrameDecompressor()
        try:
            body = dec.decompress(raw, max_length=size + 1)
        except (OSError, ValueError, RuntimeError, EOFError):
            raise _Bad from None
        if not dec.eof or dec.unused_data:
            raise _Bad
    else:
        raise _Bad
    if len(body) != size:
        raise _Bad
    return body


class _Walker:
    def __init__(self, data: bytes, budget: int | None) -> None:
        self.data = data
        self.out = BagRead(kind="rosbag1", summary_intact=False)
        self.index_pos = 0
        self.index_found = False
        self.chunk_count: int | None = None
        self.recovered: set[int] = set()
        self.lost: set[int] = set()
        self.infos: list[tuple[int, int, int, frozenset[int]]] = []
        self.budget = bag_inflation_budget(len(data)) if budget is None else budget

    def run(self) -> BagRead:
        out, size = self.out, len(self.data)
        pos = self._bag_header(len(MAGIC))
        self._walk(pos, size)
        if self.index_pos > size and not self.infos:
            out.truncated = out.damaged = True
            out.notes.append(
                f"file ends at byte {size} before its index (at byte {self.index_pos}): truncated"
            )
        elif not self.index_pos and not self.infos:
            out.damaged = True
            out.notes.append("the bag is not indexed (its recording did not close it)")
        elif not self.index_found:
            out.damaged = True
            where = "found elsewhere" if self.infos else "not found"
            out.notes.append(
                f"the bag header puts the index at byte {self.index_pos}, where none starts: "
                f"the whole file was walked, the index {where}"
            )
        unread = {start for start, *_ in self.infos} - self.recovered
        out.chunks_lost = max(len(self.lost), len(unread))
        if self.chunk_count is not None:
            out.chunks_total = self.chunk_count
            out.chunks_lost = max(out.chunks_lost, self.chunk_count - len(self.recovered))
        elif self.infos:
            out.chunks_total = len(self.infos)
        out.summary_intact = bool(self.infos) and len(self.infos) == self.chunk_count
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
            count = _u32(rec.header.get("chunk_count", b"")) if self.index_pos else 0
            # an unclosed bag states index_pos 0 and chunk_count 0: the count is unknown
            if count or self.index_pos:
                self.chunk_count = count
            return rec.end
        except _Bad:
            self.out.damaged = True
            self.out.notes.append("bag header unreadable: total number of chunks unknown")
            return self._resync(pos, len(self.data))

    def _walk(self, pos: int, end: int) -> None:
        data = self.data
        while pos < end:
            try:
                rec = _record(data, pos, end)
            except _Bad:
                nxt = self._resync(pos + 1, end)
                if _CHUNK_OP in data[pos : min(nxt, pos + _RESYNC_BACK)]:
                    self.lost.add(pos)  # a chunk's header: that chunk is lost
                if nxt < end:
                    self.out.damaged = True
                    self.out.notes.append(
                        f"bytes {pos}..{nxt} do not frame as records: skipped to the next "
                        "record that frames"
                    )
                    pos = nxt
                    continue
                self.out.damaged = True
                if end - pos < 8 or _record_cut(data, pos, end):
                    self.out.truncated = True
                    self.out.notes.append(
                        f"file cut at byte {len(data)} inside the record at byte {pos}"
                    )
                else:
                    self.out.notes.append(
                        f"bytes {pos}..{end} do not frame as records: skipped (nothing after "
                        "them frames)"
                    )
                return
            pos = self._top_level(rec)

    def _top_level(self, rec: _Record) -> int:
        """Take the top-level record ``rec``; where the walk goes on."""
        op = rec.op
        if rec.start == self.index_pos and op in (OP_CONNECTION, OP_CHUNK_INFO):
            self.index_found = True
        if op == OP_CHUNK:
            if not self._chunk(rec):
                # the chunk's stated data length may be what is wrong: look for the next
                # record from the start of its data, not from where that length ends
                return self._resync(rec.data_start, len(self.data))
        elif op == OP_CONNECTION:
            self._add_connection(rec)
        elif op == OP_CHUNK_INFO:
            try:
                self.infos.append(self._chunk_info(rec))
            except _Bad:
                self.out.damaged = True
                self.out.notes.append(f"chunk info record at byte {rec.start} unreadable")
        return rec.end

    def _chunk(self, rec: _Record) -> bool:
        """Read the chunk ``rec``; whether it was intact."""
        data = self.data
        try:
            compression = _text(rec.header.get("compression", b""))
            size = _u32(rec.header.get("size", b""))
            if compression not in ("none", "bz2", "lz4"):
                self.out.notes.append(f"chunk at byte {rec.start}: compression {compression!r}")
                raise _Bad
            if compression != "none" and (size > MAX_BAG_CHUNK_BYTES or size > self.budget):
                bound = min(MAX_BAG_CHUNK_BYTES, self.budget)
                self.out.notes.append(
                    f"chunk at byte {rec.start} states {size} bytes uncompressed, beyond the "
                    f"{bound} left to decompress (docs/commands.md, Limits): not decompressed"
                )
                raise _Bad
            body = _decompress_chunk(compression, data[rec.data_start : rec.end], size)
            if compression != "none":
                self.budget -= size
            found = self._chunk_records(body)
        except _Bad:
            self.lost.add(rec.start)
            self.out.damaged = True
            self.out.notes.append(f"chunk at byte {rec.start} is damaged: lost")
            return False
        self.recovered.add(rec.start)
        for conn in found[0]:
            self.out.connections.setdefault(conn.id, conn)
        for c, t, payload in found[1]:
            self.out.add(c, t, payload)
        return True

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

    def _chunk_info(self, rec: _Record) -> tuple[int, int, int, frozenset[int]]:
        h = rec.header
        start = _u64(h.get("chunk_pos", b""))
        t0, t1 = _time(h.get("start_time", b"")), _time(h.get("end_time", b""))
        count = _u32(h.get("count", b""))
        if rec.end - rec.data_start != 8 * count:
            raise _Bad
        conns = frozenset(
            struct.unpack_from("<I", self.data, rec.data_start + 8 * i)[0] for i in range(count)
        )
        return start, t0, t1, conns

    def _resync(self, pos: int, end: int) -> int:
        """The first position at or after ``pos`` where a chunk, index data, chunk info or
        connection record frames (else ``end``).

        A start is a candidate when its header is short (as those records' headers are)
        and its fields, walked from the header's start, reach an ``op`` field of one of
        those kinds within :data:`_RESYNC_FIELDS` fields and :data:`_RESYNC_BACK` bytes
        (the writers put ``op`` first or after a few short fields). The candidates of a
        block of starts are found at once, with arrays, and only they are framed; blocks
        grow from ``pos`` until a record frames, so the walk stays linear in the bytes it
        skips."""
        arr = np.frombuffer(self.data, np.uint8)
        lo, block = pos, 1 << 12
        while lo < end:
            hi = min(end, lo + block)
            found = _resync_block(self.data, arr, lo, hi, end)
            if found is not None:
                return found
            lo, block = hi, min(block * 2, 1 << 20)
        return end


def _resync_block(data: bytes, arr: np.ndarray, lo: int, hi: int, end: int) -> int | None:
    """The first start in ``lo..hi`` of a record that frames by ``end`` and that the
    re-synchronisation accepts (:meth:`_Walker._resync`), else ``None``."""
    top = min(end, hi + _RESYNC_BACK + 8)  # every byte a candidate's fields may look at
    if top - lo < 16:
        return None
    win = arr[lo:top]
    w = win.astype(np.int64)
    m = w.size - 3
    u32 = w[:m] | w[1 : m + 1] << 8 | w[2 : m + 2] << 16 | w[3 : m + 3] << 24
    k = w.size - 7
    is_op = (u32[:k] == 4) & (win[4 : k + 4] == ord("o")) & (win[5 : k + 5] == ord("p"))
    is_op &= (win[6 : k + 6] == ord("=")) & (win[7 : k + 7] >= 4) & (win[7 : k + 7] <= 7)
    starts = np.arange(min(hi - lo, m))  # relative to lo
    hlen = u32[starts]
    stop = starts + 4 + hlen  # the header's end
    ok = (hlen >= 8) & (hlen <= _RESYNC_HEADER) & (lo + stop + 4 <= end)
    q = starts + 4
    hit = np.zeros(starts.size, bool)
    limit = np.minimum(stop - 8, starts + _RESYNC_BACK)  # an op field wholly in the header
    for _ in range(_RESYNC_FIELDS + 1):
        alive = ok & ~hit & (q <= limit) & (q < k)
        if not alive.any():
            break
        idx = np.flatnonzero(alive)
        now = is_op[q[idx]]
        hit[idx[now]] = True
        step = idx[~now]
        q[step] += 4 + u32[q[step]]
    for start in (np.flatnonzero(hit) + lo).tolist():
        try:
            rec = _record(data, start, end, _RESYNC_HEADER)
        except _Bad:
            continue
        if OP_INDEX_DATA <= rec.op <= OP_CONNECTION:
            return int(start)
    return None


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


def walk_bag(data: bytes, budget: int | None = None) -> BagRead:
    """Recover what can be read of the ROS 1 bag ``data`` (which starts with the magic);
    its compressed chunks may decompress to ``budget`` bytes in all (default:
    :func:`~confaudit.limits.bag_inflation_budget` of its size)."""
    return _Walker(data, budget).run()
