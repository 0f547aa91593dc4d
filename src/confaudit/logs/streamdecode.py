"""One topic's messages decoded block by block, as :func:`.decode.decode_topic` decodes them.

The streaming reader meets a log one recovered chunk at a time. :class:`BlockDecoder`
resolves each channel's field once (the first block holding its messages; a JSON channel
without a field on its first decodable payload, as :func:`.decode.decode_topic` does) and
decodes every block with the same primitives: the numba fast path, and for a block in
which one payload deviates from the fixed layout the library decoders. Per message that
gives the numbers the whole-topic decoding gives (the fast path never changes a result,
:mod:`.fastpath`); ``fast`` is false once any block needed the library, as for the whole
topic. Messages of several channels of the topic come out in record order.
"""

from __future__ import annotations

import numpy as np

from confaudit.logs import decode as dec
from confaudit.logs import fields
from confaudit.logs.fastpath import F64Array, I64Array
from confaudit.logs.records import ChannelRecord, SchemaRecord
from confaudit.logs.salvage import Block, Scan
from confaudit.logs.streamgrid import NotStreamable


class BlockDecoder:
    """Decodes ``topic`` at ``field`` (``None``: the default field) block by block."""

    def __init__(self, topic: str, field: str | None, *, allow_fast: bool = True) -> None:
        self.topic, self.field, self.allow_fast = topic, field, allow_fast
        self.codecs: dict[int, tuple[fields.Kind, dec.Decoder, fields.FieldPlan, str]] = {}
        self.width: int | None = None
        self.fast = True
        self.undecodable = 0
        self.messages = 0
        self.schemas: set[str] = set()
        self.plan_name = field or ""

    def decode(
        self,
        block: Block,
        channels: dict[int, ChannelRecord],
        schemas: dict[int, SchemaRecord],
    ) -> tuple[I64Array, F64Array]:
        """``(log_time, values)`` of the topic's decodable messages in ``block``, in record order."""
        mine = sorted(c.id for c in channels.values() if c.topic == self.topic)
        if not mine:
            return np.zeros(0, np.int64), np.zeros((0, self.width or 0))
        scan = Scan(schemas=schemas, channels=channels, blocks=[block])
        rows: list[I64Array] = []
        values: list[F64Array] = []
        for cid in mine:
            pieces = dec._pieces(scan, cid)
            if not pieces:
                continue
            got = self._channel(scan, channels[cid], pieces)
            if got is None:
                continue
            index, vals = got
            rows.append(index)
            values.append(vals)
        if not rows:
            return np.zeros(0, np.int64), np.zeros((0, self.width or 0))
        index = np.concatenate(rows)
        vals = np.concatenate([v.reshape(v.shape[0], self.width or 0) for v in values])
        if len(rows) > 1:
            order = np.argsort(index, kind="stable")
            index, vals = index[order], vals[order]
        times = block.table.log_time[index]
        return times, np.ascontiguousarray(vals, dtype=np.float64)

    def _channel(
        self, scan: Scan, channel: ChannelRecord, pieces: list[dec._Piece]
    ) -> tuple[I64Array, F64Array] | None:
        index = pieces[0].index
        self.messages += int(index.size)
        codec = self.codecs.get(channel.id)
        if codec is None:
            enc = channel.message_encoding
            schema = scan.schemas.get(channel.schema_id) if channel.schema_id else None
            json_default = enc == "json" and self.field is None
            if json_default and dec._first_json(scan, pieces) is None:
                # no payload of this block parses: undecodable under any plan (the
                # library path would say so); the field is resolved on a later block
                if not (schema is None or schema.encoding in ("jsonschema", "")):
                    dec._codec(scan, channel, self.field, pieces)  # raises as decode_topic does
                self.undecodable += int(index.size)
                self.fast = False
                return None
            codec = dec._codec(scan, channel, self.field, pieces)
            self.codecs[channel.id] = codec
            self.schemas.add(codec[3])
        kind, decoder, plan, _ = codec
        self.plan_name = plan.name
        got: F64Array | None = None
        if self.allow_fast and plan.fast is not None:
            got = dec._fast(scan, pieces, plan)
        if got is None:
            seen: set[int] = set()
            got, bad = dec._library(scan, pieces, plan, kind, decoder, self.topic, seen)
            if len(seen) > 1:
                # which width is the log's (the majority) is known only at its end
                raise NotStreamable(f"messages on {self.topic} hold vectors of different widths")
            self.fast = False
            if bad.any():
                self.undecodable += int(bad.sum())
                index = index[~bad]
        if got.shape[0]:
            w = int(got.shape[1])
            if self.width is None:
                self.width = w
            elif w != self.width:
                raise NotStreamable(f"messages on {self.topic} hold vectors of different widths")
        return index, got

    def finish(self, channels: dict[int, ChannelRecord], schemas: dict[int, SchemaRecord]) -> None:
        """Resolve the channels that had no decodable message, so that a schema that
        :func:`.decode.decode_topic` would refuse is refused here too."""
        scan = Scan(schemas=schemas, channels=channels)
        for c in dec.topic_channels(scan, self.topic):
            if c.id not in self.codecs:
                codec = dec._codec(scan, c, self.field, [])
                self.schemas.add(codec[3])
                if not self.codecs:
                    self.plan_name = codec[2].name

    @property
    def schema(self) -> str:
        return ", ".join(sorted(self.schemas))
