"""ROS bags as they are: ROS 2 sqlite3 bags (a bag directory or a ``.db3``) and ROS 1 ``.bag``.

An intact ROS 2 bag is read with the ``rosbags`` library's reader (pure Python, no ROS
install); one it refuses goes through the salvage reader (:mod:`.rosbag2_db3`). A ROS 1 bag
is walked record by record (:mod:`.rosbag1_walk`), which reads what can be read and reports
the rest. Message definitions, and the conversion of ROS 1 payloads, are ``rosbags``'. Either way the
result becomes the in-memory :class:`~confaudit.logs.salvage.Scan` of an MCAP file whose
channels are ROS 2 ``cdr`` with ``ros2msg`` schemas: ROS 2 payloads as they are, ROS 1
payloads converted byte for byte (``rosbags``' ``ros1_to_cdr``; the header's ``seq`` is
dropped, as ROS 2 has none). The decoding, the field selection, the grid and the damage
report are then the MCAP reader's. A ROS 2 bag directory in the MCAP storage with one file
is that MCAP file (:mod:`confaudit.logs.sources.mcap`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from confaudit.errors import LogError
from confaudit.limits import check_definition
from confaudit.logs import records as rec
from confaudit.logs.bagtypes import BagConnection, BagKind, BagRead, is_log_time
from confaudit.logs.fastpath import SCAN_OK, RecordTable
from confaudit.logs.rosbag1_walk import MAGIC as ROS1_MAGIC
from confaudit.logs.rosbag1_walk import walk_bag
from confaudit.logs.rosbag2_db3 import (
    BagInfo,
    Budget,
    bag_part,
    db3_tables,
    decompress_file,
    parse_metadata_yaml,
    read_db3,
)
from confaudit.logs.salvage import Block, LostSpan, Scan

METADATA_YAML = "metadata.yaml"


def is_bag_dir(path: Path) -> bool:
    """A ROS 2 bag directory: one with ``metadata.yaml``, or (a recording that never closed
    its bag, so never wrote it) whose ``.db3`` files are named after it, as rosbag2 names
    them (``NAME/NAME_0.db3``); a folder that merely holds ``.db3`` files is not one."""
    if not path.is_dir():
        return False
    if (path / METADATA_YAML).is_file():
        return True
    db3 = [p for p in path.glob("*.db3") if p.is_file()]
    return bool(db3) and all(p.stem.startswith(path.name) for p in db3)


def read_bag(kind: BagKind, path: Path) -> Scan:
    """The :class:`Scan` of the bag at ``path`` (damage reported in it, never raised).

    Raises
    ------
    LogError
        Nothing of the bag can be read (not a bag, empty, no topics table, no connection).
    """
    bag = _library(kind, path)
    if bag is None:
        bag = _salvage(kind, path)
    bag.note_bad_times()
    if not bag.connections:
        raise LogError(f"{path}: no connection recovered from the bag")
    return to_scan(bag)


# -- the rosbags readers (intact bags) -------------------------------------------------------


def _library(kind: BagKind, path: Path) -> BagRead | None:
    """The ROS 2 bag read by ``rosbags``, or ``None`` when it refuses it (then it is
    salvaged). A ROS 1 bag is always walked (:mod:`.rosbag1_walk`): in file order, as
    ``rosbags``' reader gives it message for message (a test holds them equal), three to
    four times faster, and the same code whether the bag is intact or not."""
    if kind == "rosbag1":
        return None
    try:
        from rosbags.rosbag2 import Reader as Reader2

        if not path.is_dir() or not _library_may_read(path):
            return None  # the library needs metadata.yaml; the salvage reader does not
        with Reader2(path) as r2:
            bag = _collect(kind, r2.connections, r2.messages())
        _check_message_count(path, bag)
        return bag
    except LogError:
        raise
    except Exception:  # any failure of the library sends the bag to salvage
        return None


def _check_message_count(path: Path, bag: BagRead) -> None:
    """Call ``bag`` damaged when its databases hold fewer messages than ``metadata.yaml``
    counts (the library reads what is there and says nothing): rows lost from a database
    whose file is otherwise sound, or a database cut and rebuilt."""
    info = parse_metadata_yaml((path / METADATA_YAML).read_text(encoding="utf-8", errors="replace"))
    count, read = info.message_count, len(bag.payloads)
    if count is not None and read < count:
        bag.damaged = True
        bag.notes.append(f"{read} of the {count} messages that metadata.yaml counts were read")
        if info.start_ns is not None and info.duration_ns is not None:
            bag.lost_spans.append((info.start_ns, info.start_ns + info.duration_ns, frozenset()))


def _library_may_read(path: Path) -> bool:
    """Whether the ``rosbags`` reader may be given the bag directory ``path``.

    Not when its ``metadata.yaml`` is missing or refused (the salvage reader reads the bag
    without it), names a file by more than its name (``rosbags`` would read another file
    than the one named) or when a database holds anything under the reader's table names
    that is not a plain table (the library would run its SQL), or when the bag is
    compressed (the library decompresses a file, or a payload, whatever its size): the
    salvage reader reads those, on its bounded connection and decompression budget.

    Raises
    ------
    LogError
        ``metadata.yaml`` names a file outside the bag, or a database's ``messages`` or
        ``topics`` is not a plain table.
    """
    meta = path / METADATA_YAML
    if not meta.is_file():
        return False
    try:
        info = parse_metadata_yaml(meta.read_text(encoding="utf-8", errors="replace"))
    except LogError:
        return False
    parts = [bag_part(path, f) for f in info.files]
    if not parts or any(Path(f).name != f for f in info.files):
        return False  # no file named: the salvage reader looks for the bag's .db3 files
    if info.compression_mode or info.compression_format:
        return False  # rosbags decompresses without bound (a file first to $TMPDIR)
    if info.storage != "sqlite3":
        return True
    for f in parts:
        if f.suffix == ".db3" and f.is_file():
            checked = db3_tables(f)
            if checked is None or checked[1]:
                return False
    return True


def _collect(kind: BagKind, connections: Any, messages: Any) -> BagRead:
    from rosbags.interfaces import MessageDefinitionFormat

    bag = BagRead(kind=kind)
    ids: dict[int, int] = {}
    for c in connections:
        ids[c.id] = len(ids) + 1
        fmt = c.msgdef.format
        text = c.msgdef.data if fmt != MessageDefinitionFormat.NONE else ""
        definition_format: Any = "ros2idl" if fmt == MessageDefinitionFormat.IDL else "ros2msg"
        serialization = getattr(c.ext, "serialization_format", "cdr")
        bag.connections[ids[c.id]] = BagConnection(
            id=ids[c.id],
            # a damaged database row reads as NULL: names are strings here, whatever it held
            topic=str(c.topic or ""),
            msgtype=str(c.msgtype or ""),
            definition=text if isinstance(text, str) and text else "",
            definition_format=definition_format if text else "",
            serialization=serialization,
        )
    for c, t, raw in messages:
        if is_log_time(t):
            bag.add(ids[c.id], t, bytes(raw))
        else:
            bag.bad_times += 1  # as the salvage reader does (rosbag2_db3.read_db3)
    return bag


# -- the salvage readers ---------------------------------------------------------------------


def _salvage(kind: BagKind, path: Path) -> BagRead:
    if kind == "rosbag1":
        data = _read_bytes(path)
        if not data:
            raise LogError(f"{path}: empty file: not a ROS bag")
        if not data.startswith(ROS1_MAGIC):
            if ROS1_MAGIC.startswith(data):
                raise LogError(f"{path}: ROS 1 bag cut after {len(data)} bytes: no records")
            raise LogError(f"{path}: not a ROS 1 bag (format 2.0 magic missing)")
        return walk_bag(data)
    return _salvage_rosbag2(path)


def _salvage_rosbag2(path: Path) -> BagRead:
    bag = BagRead(kind="rosbag2")
    info = BagInfo()
    folder = path if path.is_dir() else path.parent
    meta = folder / METADATA_YAML
    if meta.is_file():
        try:
            info = parse_metadata_yaml(meta.read_text(encoding="utf-8", errors="replace"))
        except LogError as exc:
            bag.damaged, bag.summary_intact = True, False
            bag.notes.append(f"{exc.detail}: ignored")
    else:
        bag.summary_intact = False
    if info.storage and info.storage != "sqlite3":
        raise LogError(f"{path}: storage {info.storage!r} is damaged or unreadable")
    files = _db3_files(path, info)
    ids: dict[str, int] = {}
    read = 0
    budget = Budget()
    for f in files:
        name = f.name
        data = _read_bytes(f)
        if info.compression_mode == "file" or name.endswith(".zstd"):
            data, complete = decompress_file(data, name, budget)
            if not complete:
                bag.truncated = bag.damaged = True
                bag.notes.append(f"{name}: its zstd stream is cut (truncated)")
        try:
            message_zstd = info.compression_mode == "message"
            got = read_db3(data, name, bag, ids, message_zstd=message_zstd, budget=budget)
        except LogError as exc:
            if len(files) == 1:
                raise
            bag.damaged = True
            bag.notes.append(f"{exc.detail}: lost")
            own = info.file_spans.get(_relative(f, folder))
            if own is not None:
                bag.lost_spans.append((own[0], own[1], frozenset()))
            continue
        read += got
        own = info.file_spans.get(_relative(f, folder))
        if own is not None and got < own[2] and bag.damaged:
            bag.lost_spans.append((own[0], own[1], frozenset()))
    count, span = info.message_count, None
    if info.start_ns is not None and info.duration_ns is not None:
        span = (info.start_ns, info.start_ns + info.duration_ns)
    if not path.is_dir():  # one file of the bag: metadata.yaml's numbers for that file
        own = info.file_spans.get(_relative(path, folder))
        count, span = (own[2], own[:2]) if own is not None else (None, None)
    if count is not None and read < count:
        bag.damaged = True
        bag.notes.append(f"{read} of the {count} messages that metadata.yaml counts were read")
        if span is not None and not bag.lost_spans:
            bag.lost_spans.append((span[0], span[1], frozenset()))
    if info.compression_mode and not bag.damaged:
        pass  # an intact compressed bag, read here for its bounded decompression
    elif meta.is_file() or not path.is_dir():
        bag.notes.insert(0, "the rosbags reader refused the bag: salvaged")
    else:
        bag.notes.insert(0, "no metadata.yaml (the recording did not close the bag): .db3 read")
    return bag


def _db3_files(path: Path, info: BagInfo) -> list[Path]:
    if not path.is_dir():
        return [path]
    if info.files:
        files = [bag_part(path, f) for f in info.files]
        missing = [f.name for f in files if not f.is_file()]
        if missing:
            raise LogError(
                f"{path}: files named in metadata.yaml are missing: {', '.join(missing)}"
            )
        return files
    found = sorted(path.glob("*.db3"), key=_split_order)
    if not found:
        raise LogError(f"{path}: no .db3 file in the bag directory")
    return [bag_part(path, f.name) for f in found]


def _split_order(p: Path) -> tuple[str, int]:
    """``name_10.db3`` after ``name_9.db3`` (rosbag2 numbers its splits)."""
    stem, _, n = p.stem.rpartition("_")
    # ASCII digits only: ``str.isdigit`` holds for ``²``, which ``int`` refuses
    return (stem, int(n)) if n.isascii() and n.isdigit() else (p.stem, -1)


def _relative(f: Path, folder: Path) -> str:
    try:
        return f.relative_to(folder).as_posix()
    except ValueError:
        return f.name


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise LogError(f"cannot read {path}: {exc.strerror or exc}") from None


# -- to the MCAP reader's Scan ----------------------------------------------------------------


def to_scan(bag: BagRead) -> Scan:
    """``bag`` as the :class:`Scan` of an MCAP file with ROS 2 ``cdr`` channels."""
    scan = Scan(
        profile="ros1" if bag.kind == "rosbag1" else "ros2",
        container=bag.kind,
        summary_intact=bag.summary_intact,
        chunks_total=bag.chunks_total,
        chunks_lost=bag.chunks_lost,
        truncated=bag.truncated,
        damaged=bag.damaged,
        notes=list(bag.notes),
    )
    types = _Types(bag.kind)
    converters: dict[int, Callable[[bytes], bytes] | None] = {}
    # MCAP ids: 1.. (a schema id 0 means "no schema"; ROS 1 numbers connections from 0)
    ids = {old: i for i, old in enumerate(sorted(bag.connections), start=1)}
    for old, cid in ids.items():
        c = bag.connections[old]
        try:  # before rosbags parses it (a huge definition takes minutes); ros2msg text
            # is parsed later, by the field resolution, which checks it there
            if c.definition_format != "ros2msg":
                check_definition(c.definition, f"topic {c.topic}")
        except LogError as exc:
            scan.notes.append(f"{exc}: the topic is undecodable")
            text, convert = "", None
        else:
            text, convert = types.schema(c)
        scan.schemas[cid] = rec.SchemaRecord(
            id=cid, name=_normal(c.msgtype), encoding="ros2msg", data=text.encode("utf-8")
        )
        scan.channels[cid] = rec.ChannelRecord(
            id=cid, schema_id=cid, topic=c.topic, message_encoding="cdr", metadata={}
        )
        converters[cid] = convert
    payloads: list[bytes] = []
    keep: list[int] = []
    channel: list[int] = []
    for i, (old, raw) in enumerate(zip(bag.conn, bag.payloads, strict=True)):
        if old not in ids:
            continue  # a message of a connection whose record was lost
        convert = converters[ids[old]]
        payloads.append(raw if convert is None else convert(raw))
        keep.append(i)
        channel.append(ids[old])
    lengths = np.array([len(p) for p in payloads], np.int64)
    offsets = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
    buf = np.frombuffer(b"".join(payloads), np.uint8)
    idx = np.array(keep, np.int64)
    table = RecordTable(
        status=SCAN_OK,
        channel=np.asarray(channel, np.int64),
        log_time=np.asarray(bag.times, np.int64)[idx] if idx.size else np.zeros(0, np.int64),
        offset=offsets[: idx.size],
        length=lengths,
        other=np.zeros((0, 3), np.int64),
    )
    scan.blocks.append(Block(offset=-1, buf=buf, table=table))
    for start, end, conns in bag.lost_spans:
        scan.lost_spans.append(LostSpan(start, end, frozenset(ids[c] for c in conns if c in ids)))
    return scan


def _normal(msgtype: str) -> str:
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else msgtype


class _Types:
    """Message definitions as ROS 2 ``.msg`` text, and the ROS 1 -> CDR converters."""

    def __init__(self, kind: BagKind) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.kind = kind
        self.default = get_typestore(Stores.LATEST)
        self.store: Any = None
        if kind == "rosbag1":
            self.store = get_typestore(Stores.EMPTY)
            # ros1_to_cdr drops the ROS 1 header's seq: the target is ROS 2's Header
            self.store.register(
                {"std_msgs/msg/Header": self.default.fielddefs["std_msgs/msg/Header"]}
            )

    def schema(self, c: BagConnection) -> tuple[str, Callable[[bytes], bytes] | None]:
        """The ``ros2msg`` text of ``c``'s type ("" when unknown) and its converter."""
        from rosbags.typesys import TypesysError, get_types_from_idl, get_types_from_msg

        name = _normal(c.msgtype)
        try:
            if c.serialization == "ros1" and self.kind != "rosbag1":
                return "", None  # ROS 1 payloads in a ROS 2 bag: no converter for them
            if c.serialization == "ros1":
                if c.definition:
                    found = get_types_from_msg(c.definition, name)
                    found.pop("std_msgs/msg/Header", None)
                    self.store.register(found)
                elif name in self.default.fielddefs:
                    self.store.register({name: self.default.fielddefs[name]})
                text, _ = self.store.generate_msgdef(name, ros_version=2)
                return text, self._ros1(name)
            if c.serialization != "cdr":
                return "", None
            if c.definition and c.definition_format == "ros2msg":
                return c.definition, None
            store = self.default
            if c.definition and c.definition_format == "ros2idl":
                from rosbags.typesys import Stores, get_typestore

                store = get_typestore(Stores.EMPTY)
                store.register(get_types_from_idl(c.definition))
            if name not in store.fielddefs:
                return "", None
            text, _ = store.generate_msgdef(name, ros_version=2)
            return text, None
        except (TypesysError, KeyError, ValueError, TypeError, RecursionError):
            # RecursionError: rosbags' parsers recurse per nesting level (an IDL
            # definition 3,000 modules deep)
            return "", None

    def _ros1(self, name: str) -> Callable[[bytes], bytes]:
        store = self.store
        if name == MULTIARRAY and _is_standard_multiarray(store):
            return _multiarray_ros1_to_cdr(store, name)

        def convert(raw: bytes) -> bytes:
            try:
                return bytes(store.ros1_to_cdr(raw, name))
            except Exception:  # a payload the converter refuses is undecodable
                return b""

        return convert


MULTIARRAY = "std_msgs/msg/Float64MultiArray"


def _is_standard_multiarray(store: Any) -> bool:
    """The bag's ``Float64MultiArray`` is the standard one (layout, then float64[] data)."""
    try:
        fields = store.fielddefs[MULTIARRAY][1]
        layout = store.fielddefs["std_msgs/msg/MultiArrayLayout"][1]
    except KeyError:
        return False
    return [f[0] for f in fields] == ["layout", "data"] and [f[0] for f in layout] == [
        "dim",
        "data_offset",
    ]


def _multiarray_ros1_to_cdr(store: Any, name: str) -> Callable[[bytes], bytes]:
    """``ros1_to_cdr`` of a ``Float64MultiArray`` whose ``layout.dim`` is empty, by bytes:
    ROS 1 ``dim_count 0, data_offset, n, n doubles`` is CDR ``00 01 00 00`` + the same 12
    bytes + 4 bytes of alignment + the doubles; any other payload goes to rosbags."""

    def convert(raw: bytes) -> bytes:
        if len(raw) >= 12 and raw[:4] == b"\0\0\0\0":
            n = int.from_bytes(raw[8:12], "little")
            if len(raw) == 12 + 8 * n:  # no padding when there are no doubles to align
                return b"\x00\x01\x00\x00" + raw[:12] + (b"\0\0\0\0" + raw[12:] if n else b"")
        try:
            return bytes(store.ros1_to_cdr(raw, name))
        except Exception:  # a payload the converter refuses is undecodable
            return b""

    return convert
