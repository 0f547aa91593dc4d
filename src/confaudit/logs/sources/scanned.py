"""A :class:`~.base.LogSource` over a :class:`~confaudit.logs.salvage.Scan`: the records of
an MCAP file, or a ROS bag turned into them (:mod:`confaudit.logs.rosbag`).

The decoding of a topic at a field is :func:`confaudit.logs.decode.decode_topic` (fast
paths for the layouts confaudit writes, the library decoders otherwise).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from confaudit.logs.decode import Series, decode_topic, topic_channels
from confaudit.logs.logdata import ChannelInfo, Clock
from confaudit.logs.salvage import Scan
from confaudit.logs.sources.base import SourceDamage


class ScanSource:
    """The log held by ``scan``, opened by the format called ``format``."""

    def __init__(self, scan: Scan, format: str) -> None:
        self.scan = scan
        self.format = format
        self.profile = scan.profile
        self._topics = sorted({c.topic for c in scan.channels.values()})

    def topics(self) -> Sequence[str]:
        return self._topics

    def series(self, topic: str, field: str | None, *, clock: Clock, allow_fast: bool) -> Series:
        return decode_topic(self.scan, topic, field, allow_fast=allow_fast, clock=clock)

    def topic_ids(self, topic: str) -> set[int]:
        return {c.id for c in topic_channels(self.scan, topic)}

    def damage(self) -> SourceDamage:
        s = self.scan
        return SourceDamage(
            damaged=s.damaged,
            summary_intact=s.summary_intact,
            chunks_total=s.chunks_total,
            chunks_lost=s.chunks_lost,
            crc_failures=s.crc_failures,
            truncated=s.truncated,
            lost_spans=tuple(s.lost_spans),
            notes=tuple(s.notes),
        )

    def attachment(self, name: str) -> tuple[bytes | None, str | None]:
        for att in self.scan.attachments:
            if att.name == name:
                return att.data, None
        return None, self.scan.bad_attachments.get(name)

    def metadata(self) -> Sequence[tuple[str, Mapping[str, str]]]:
        return self.scan.metadata

    def channels(self) -> tuple[ChannelInfo, ...]:
        # MCAP's ids are 16-bit; a ROS 1 bag's connection ids (32-bit) may go beyond
        ids = [c.id for c in self.scan.channels.values()]
        ids += [int(b.table.channel.max()) for b in self.scan.blocks if b.table.channel.size]
        n = max([(1 << 16) - 1, *ids]) + 1
        counts = np.zeros(n, np.int64)
        for block in self.scan.blocks:
            counts += np.bincount(block.table.channel, minlength=n)
        return channel_infos(self.scan, counts)


def channel_infos(scan: Scan, counts: np.ndarray) -> tuple[ChannelInfo, ...]:
    """Every channel of ``scan``, by id, with its schema and ``counts[id]`` messages."""
    out = []
    for c in sorted(scan.channels.values(), key=lambda c: c.id):
        schema = scan.schemas.get(c.schema_id)
        out.append(
            ChannelInfo(
                id=c.id,
                topic=c.topic,
                message_encoding=c.message_encoding,
                schema_name=schema.name if schema else "",
                schema_encoding=schema.encoding if schema else "",
                messages=int(counts[c.id]),
            )
        )
    return tuple(out)
