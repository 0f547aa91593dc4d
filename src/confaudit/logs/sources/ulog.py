"""PX4 ULog files (``.ulg``), read with ``pyulog``, behind the :class:`~.base.LogSource` seam.

A topic is ``NAME`` (multi-instance id 0) or ``NAME.N`` (instance ``N``; ``NAME.0`` is
``NAME``), a field is pyulog's own column name (``gyro_rad[0]``, ``control[2]``, ``roll``;
an array's base name, ``gyro_rad``, is its columns side by side). A message's time is its
``timestamp`` field (µs since boot, times 1000: ns). The logger's dropout messages become
lost spans of every topic (missing samples on the grid) and notes; a file cut inside a
message, or one pyulog found corrupt, is reported damaged, not refused. The log's info
messages (``sys_name``, ``ver_sw``, ``ver_hw``...) and its parameters (``MC_ROLLRATE_P``...)
are the metadata records ``ulog.info``, ``ulog.parameters`` and ``ulog.parameter_changes``.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from confaudit._files import open_regular
from confaudit.errors import LogError
from confaudit.logs.decode import Series
from confaudit.logs.logdata import ChannelInfo, Clock
from confaudit.logs.salvage import LostSpan
from confaudit.logs.sources.base import ULOG_MAGIC, LogFormat, NotThisFormat, SourceDamage
from confaudit.logs.suggest import did_you_mean

#: Bytes of the file header (magic, version, start time) before the first message.
HEADER_BYTES = 16
_ARRAY = re.compile(r"^(?P<base>.+)\[(?P<i>\d+)\]$")
_DATA, _ADD, _DROPOUT = ord("D"), ord("A"), ord("O")


def _text(value: Any) -> str:
    """An info or parameter value as text (a float32 parameter by its shortest form)."""
    if isinstance(value, float):
        return repr(float(np.float32(value))) if np.float32(value) == value else repr(value)
    return str(value)


@dataclass
class _Walk:
    """The framing of a ULog file's messages, walked without pyulog."""

    #: Where the messages stop: the file's length when the last one is whole.
    end: int
    #: Each dropout message: the timestamp (µs) of the data message logged just before
    #: it (``None`` before any) and its duration (ms).
    dropouts: list[tuple[int | None, int]]


def _walk(data: bytes, offsets: Mapping[tuple[str, int], int]) -> _Walk:
    """Walk the messages of ``data`` (``offsets``: where each topic's ``timestamp`` lies in
    its data message), so that a dropout is placed at the time the logger was at when it
    lost messages (pyulog places it at the largest timestamp seen so far, which one topic
    with a stale or future stamp can push anywhere)."""
    pos, n = HEADER_BYTES, len(data)
    where: dict[int, int] = {}  # msg_id -> timestamp offset
    last: int | None = None
    dropouts: list[tuple[int | None, int]] = []
    while pos + 3 <= n:
        size, kind = struct.unpack_from("<HB", data, pos)
        body = pos + 3
        if body + size > n:
            return _Walk(pos, dropouts)
        if kind == _DATA and size >= 2:
            off = where.get(struct.unpack_from("<H", data, body)[0])
            if off is not None and off + 10 <= size:
                last = struct.unpack_from("<Q", data, body + 2 + off)[0]
        elif kind == _ADD and size >= 3:
            multi_id, msg_id = struct.unpack_from("<BH", data, body)
            name = data[body + 3 : body + size].decode("utf-8", "replace")
            off = offsets.get((name, multi_id))
            if off is None:
                where.pop(msg_id, None)
            else:
                where[msg_id] = off
        elif kind == _DROPOUT and size >= 2:
            dropouts.append((last, struct.unpack_from("<H", data, body)[0]))
        pos = body + size
    return _Walk(pos, dropouts)


def _timestamp_offset(d: Any) -> int | None:
    """Where the ``timestamp`` field lies in a data message of pyulog's dataset ``d``."""
    from pyulog import ULog

    off = 0
    for f in d.field_data:
        if f.field_name == "timestamp":
            return off
        off += ULog._UNPACK_TYPES[f.type_str][1]
    return None


class _Runaway(Exception):
    """pyulog went back to the same place in the file again and again."""


class _GuardedBytes(io.BytesIO):
    """The file's bytes for pyulog, refusing a parse that does not advance.

    On some damaged files pyulog steps back further than it read (a message cut at the
    end of the file, with a size it takes for corruption) and loops forever. A parse that
    advances never seeks to one offset many times, so the many-th visit stops it.
    """

    VISITS = 64

    def __init__(self, data: bytes) -> None:
        super().__init__(data)
        self._visits: dict[int, int] = {}

    def seek(self, offset: int, whence: int = 0, /) -> int:
        target = super().seek(offset, whence)
        seen = self._visits.get(target, 0) + 1
        if seen > self.VISITS:
            raise _Runaway(f"the parse returns to byte {target} without end")
        self._visits[target] = seen
        return target


class ULogSource:
    """One ULog file, parsed by pyulog into memory."""

    format = "ulog"
    profile = "ulog"

    def __init__(self, path: Path) -> None:
        with open_regular(path, "log", LogError) as fh:
            try:
                data = fh.read()
            except OSError as exc:
                raise LogError(
                    f"cannot read log {os.fspath(path)}: {exc.strerror or exc}"
                ) from None
        if not data:
            raise NotThisFormat("")
        if not data.startswith(ULOG_MAGIC[:4]):
            raise NotThisFormat("not a ULog file (the ULog magic bytes are missing)")
        if len(data) < HEADER_BYTES:
            raise LogError(f"{os.fspath(path)}: a ULog file cut inside its 16-byte header")
        from pyulog import ULog

        said = io.StringIO()  # pyulog prints its warnings: they become notes
        try:
            with contextlib.redirect_stdout(said):
                self.ulog = ULog(_GuardedBytes(data))
        except Exception as exc:  # pyulog raises what its parsing meets on garbage
            raise LogError(
                f"{os.fspath(path)}: an unreadable ULog file ({type(exc).__name__}: {exc})"
            ) from None
        self._data = {(d.name, d.multi_id): d for d in self.ulog.data_list}
        self._topics = {self._name(d.name, d.multi_id): key for key, d in self._data.items()}
        notes = [ln.strip() for ln in said.getvalue().splitlines() if ln.strip()]
        offsets = {
            k: off for k, d in self._data.items() if (off := _timestamp_offset(d)) is not None
        }
        walk = _walk(data, offsets)
        # data appended after a crash starts at an offset inside the first section: the
        # walk does not follow it, and pyulog's own placement stands
        trust = not self.ulog.has_data_appended and not self.ulog.file_corruption
        cut = trust and walk.end < len(data)
        if cut:
            notes.append(f"the file is cut: its last message, at byte {walk.end}, is incomplete")
        spans = []
        for i, d in enumerate(self.ulog.dropouts):
            at = int(d.timestamp)
            if trust and len(walk.dropouts) == len(self.ulog.dropouts):
                at = walk.dropouts[i][0] or self.ulog.start_timestamp
            spans.append(LostSpan(at * 1000, (at + int(d.duration) * 1000) * 1000, frozenset()))
        if spans:
            total = sum(int(d.duration) for d in self.ulog.dropouts)
            notes.append(
                f"{len(spans)} logging dropouts ({total} ms in all): their messages are lost"
            )
        if self.ulog.file_corruption:
            notes.append("pyulog found corrupt data in the file (skipped to the next sync)")
        self._damage = SourceDamage(
            damaged=bool(cut or spans or self.ulog.file_corruption),
            truncated=cut,
            lost_spans=tuple(spans),
            notes=tuple(notes),
        )

    @staticmethod
    def _name(name: str, multi_id: int) -> str:
        return name if multi_id == 0 else f"{name}.{multi_id}"

    def _dataset(self, topic: str) -> Any:
        key = self._topics.get(topic)
        if key is None and topic.endswith(".0"):
            key = self._topics.get(topic[:-2])
        if key is None:
            hint = did_you_mean(topic, self.topics())
            raise LogError(
                f"topic {topic} is not in the log{hint} (topics: {', '.join(self.topics())})"
            )
        return self._data[key]

    def topics(self) -> Sequence[str]:
        return sorted(self._topics)

    def series(self, topic: str, field: str | None, *, clock: Clock, allow_fast: bool) -> Series:
        if clock != "log":
            raise LogError(
                f"topic {topic}: a ULog file has no {clock} time (its messages carry one "
                "timestamp, the log time)"
            )
        d = self._dataset(topic)
        columns = [c for c in d.data if c != "timestamp"]
        if field is None:
            raise LogError(
                f"topic {topic}: name a field, TOPIC:FIELD (fields there: {', '.join(columns)})"
            )
        if field in d.data and field != "timestamp":
            names = [field]
        else:
            names = [c for c in columns if (m := _ARRAY.match(c)) and m["base"] == field]
            if not names:
                hint = did_you_mean(field, columns)
                raise LogError(
                    f"topic {topic}: no field {field!r}{hint} (fields there: {', '.join(columns)})"
                )
        times = np.asarray(d.data["timestamp"], np.uint64).astype(np.int64) * 1000
        values = np.column_stack([np.asarray(d.data[c], np.float64) for c in names])
        return Series(
            topic,
            field,
            times,
            np.ascontiguousarray(values),
            0,
            False,
            d.name,
            labels=tuple(names),
            units=("",) * len(names),
        )

    def topic_ids(self, topic: str) -> set[int]:
        name = topic if topic in self._topics else topic.removesuffix(".0")
        return {self.topics().index(name)} if name in self._topics else set()

    def damage(self) -> SourceDamage:
        return self._damage

    def attachment(self, name: str) -> tuple[bytes | None, str | None]:
        return None, None

    def metadata(self) -> Sequence[tuple[str, Mapping[str, str]]]:
        u = self.ulog
        info = {k: _text(v) for k, v in u.msg_info_dict.items()}
        params = {k: _text(v) for k, v in sorted(u.initial_parameters.items())}
        changes: dict[str, list[str]] = {}
        for t, name, value in u.changed_parameters:
            changes.setdefault(name, []).append(f"{int(t) / 1e6:.6f} s: {_text(value)}")
        out: list[tuple[str, Mapping[str, str]]] = [
            ("ulog.info", info),
            ("ulog.parameters", params),
        ]
        if changes:
            out.append(("ulog.parameter_changes", {k: "; ".join(v) for k, v in changes.items()}))
        return out

    def channels(self) -> tuple[ChannelInfo, ...]:
        return tuple(
            ChannelInfo(
                id=i,
                topic=topic,
                message_encoding="ulog",
                schema_name=self._data[self._topics[topic]].name,
                schema_encoding="ulog",
                messages=len(self._data[self._topics[topic]].data["timestamp"]),
            )
            for i, topic in enumerate(self.topics())
        )


def describe(metadata: Mapping[str, Mapping[str, str]]) -> str | None:
    """One line on the recorder of a ULog file from its metadata records (``None`` for a
    log of another format): system, software branch or version, hardware, parameters."""
    info = metadata.get("ulog.info")
    if info is None:
        return None
    parts = [info.get("sys_name", "PX4")]
    version = info.get("ver_sw_branch") or info.get("ver_sw", "")[:12]
    if version:
        parts.append(version)
    if "ver_hw" in info:
        parts.append(f"on {info['ver_hw']}")
    if "sys_os_name" in info:
        parts.append(f"({info['sys_os_name']})")
    n = len(metadata.get("ulog.parameters", {}))
    changed = len(metadata.get("ulog.parameter_changes", {}))
    tail = f"; {n} parameters" + (f", {changed} changed in flight" if changed else "")
    return " ".join(parts) + tail


def open_ulog(path: Path) -> ULogSource:
    """The source of the ULog file at ``path``."""
    return ULogSource(path)


FORMAT = LogFormat(
    name="ulog",
    description="PX4 ULog (.ulg)",
    magic=(ULOG_MAGIC,),
    suffixes=(".ulg",),
    open=open_ulog,
    describe=describe,
)
