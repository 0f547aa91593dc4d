"""Read an MCAP log onto its sample grid in one pass, in bounded memory: :class:`LogStream`.

The in-memory reader (:func:`confaudit.logs.read.read_log`) holds the whole file and
every decoded message; this one hands the rows of the grid on as it goes, so a log of
any length is read in the memory of a few chunks. It is the same reader, step for step:
the same salvaging walk (:func:`.salvage.scan_stream`, on a thread of its own, its chunks
decompressed on worker threads ahead of the consumer), the same decoders
(:class:`.streamdecode.BlockDecoder`), the same placement on the grid
(:class:`.streamgrid.RowAssembler`), the same choice of sample time, ``t0``, grid size and
window (:mod:`.assemble`), the same notes and damage report.

One pass needs the grid before the rows: the sample time, ``t0``, the number of grid
points and the window. :meth:`LogStream.header` settles them from what the file states
first (the summary's chunk index and metadata, the attachment, the first measurements;
for a file without a summary a walk over its record headers), and at the end
:meth:`LogStream.run` computes them again from the whole log, as the in-memory reader
does. When the two differ (a stated sample time that the spacing refutes, a lost first
chunk, a truncated file whose last chunk is cut) the pass is repeated with the grid now
known (:attr:`StreamEnd.retry`); a log that cannot be read in order at all (log times
that go back, a topic far behind the others) raises :class:`~.streamgrid.NotStreamable`,
and the caller reads it into memory.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import queue
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from confaudit._files import open_regular
from confaudit.errors import LogError
from confaudit.logs import _place_kernels as _pk
from confaudit.logs import grid
from confaudit.logs import records as rec
from confaudit.logs.assemble import (
    DEFAULT_ACTUATOR,
    DEFAULT_CONTROLLER_STATE,
    DEFAULT_MEASUREMENT,
    MODEL_ATTACHMENT,
    SAME_RATE,
    ReadOptions,
    check_align,
    choose_sample_time,
    choose_t0,
    grid_samples,
    one_line,
    placement_notes,
    states_a_sample_time,
    window,
)
from confaudit.logs.decode import component_names, topic_channels
from confaudit.logs.fastpath import F64Array, I64Array
from confaudit.logs.logdata import (
    DamageReport,
    LogData,
    LogInfo,
    Role,
    SampleTimeSource,
    SourceInfo,
    TimeJitter,
    TopicField,
)
from confaudit.logs.salvage import Block, LostSpan, Scan, Walker, scan_stream
from confaudit.logs.sources import require_mcap
from confaudit.logs.sources.scanned import ScanSource, channel_infos
from confaudit.logs.streamdecode import BlockDecoder
from confaudit.logs.streamgrid import ChannelPass, NotStreamable, RowAssembler, RowSink

__all__ = [
    "GridPlan",
    "LogStream",
    "NotStreamable",
    "StreamEnd",
    "StreamHeader",
    "read_streamed",
]

#: Batches of rows queued between the walk and the consumer.
_QUEUE = 4
#: Chunks held at most while the grid waits for its first measurements.
_PLAN_BLOCKS = 64


@dataclass(frozen=True)
class GridPlan:
    """The grid a pass places the rows on, and what it assumed of the log."""

    sample_time: float
    sample_time_source: SampleTimeSource
    t0: int
    samples: int
    lo: int
    hi: int
    has_xc: bool
    has_u: bool
    metadata: Mapping[str, Mapping[str, str]]
    model_toml: str | None
    #: Why a ``model.toml`` attachment could not be used (:attr:`.LogInfo.model_toml_problem`).
    model_toml_problem: str | None = None


@dataclass(frozen=True)
class StreamHeader:
    """What is known before the rows: the plan, and the log's own statements."""

    plan: GridPlan
    topics: tuple[str, ...]

    @property
    def window_samples(self) -> int:
        return self.plan.hi - self.plan.lo


@dataclass(frozen=True)
class StreamEnd:
    """The end of a pass: the log's description, or the plan a second pass must use."""

    info: LogInfo | None
    retry: GridPlan | None


@dataclass
class _RoleState:
    role: Role
    tf: TopicField
    decoder: BlockDecoder


class LogStream:
    """One pass over the MCAP file at ``path`` (``options``: :class:`ReadOptions`).

    ``plan``: the grid from an earlier pass (nothing is assumed then). Use as a context
    manager, or call :meth:`close`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        options: ReadOptions,
        plan: GridPlan | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.options = options
        self.known = plan
        # a regular file only: a FIFO would block the walk forever (closed by close())
        self.fh = open_regular(self.path, "log", LogError)
        try:
            size = os.fstat(self.fh.fileno()).st_size
        except OSError as exc:
            self.fh.close()
            raise LogError(f"cannot read log {self.path}: {exc.strerror or exc}") from None
        if size == 0:
            self.fh.close()
            require_mcap(self.path, b"")
        self.mm = mmap.mmap(self.fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            require_mcap(self.path, self.mm)
        except LogError:
            self.mm.close()
            self.fh.close()
            raise
        self.items: queue.Queue[tuple[str, Any]] = queue.Queue(_QUEUE)
        self.stop = threading.Event()
        self.summary: dict[str, Any] | None = None
        self.thread = threading.Thread(target=self._walk, name="confaudit-walk", daemon=True)
        self.buffered: list[
            tuple[Block, dict[int, rec.SchemaRecord], dict[int, rec.ChannelRecord]]
        ] = []
        self.lost_before: list[LostSpan] = []
        self.scan: Scan | None = None
        self.roles: list[_RoleState] = []
        # per role, its rate and whether the placement is what its alignment gives
        self.passes: list[ChannelPass] = []
        self.decoded: list[list[tuple[I64Array, F64Array]]] = []
        self.counts = np.zeros(1 << 16, np.int64)
        self.last_offset = -1
        self.schemas: dict[int, rec.SchemaRecord] = {}
        self.channels: dict[int, rec.ChannelRecord] = {}
        self.unknown_channels: set[int] = set()
        self.header_: StreamHeader | None = None
        self.walker: Walker
        self.asm: RowAssembler | None = None
        self.go = threading.Event()
        self.header_got: StreamHeader | None = None
        self.helper: Any = None
        self._fast_key: tuple[Any, ...] | None = None
        self._fast: tuple[I64Array, I64Array, I64Array] | None = None
        self.thread.start()  # last: the walk reads the attributes above

    # -- the walk (its own thread) -------------------------------------------------------------

    def _walk(self) -> None:
        """The walk, and everything up to the rows of the grid (this thread)."""
        try:
            try:
                scan = scan_stream(self.mm, self._block, self._on_summary)
                self.scan = scan
                if self.header_ is None:
                    self._announce(done=True)
                asm = self.asm
                assert asm is not None
                self._check_widths(final=True)
                self.helper = self._check_end(asm)
                asm.finish()
            except _Stopped:
                raise
            except BaseException as exc:  # handed to the consumer, which raises it
                self._put(("error", exc))
                return
            self._put(("done", None))
        except _Stopped:
            return

    def _put(self, item: tuple[str, Any]) -> None:
        while not self.stop.is_set():
            try:
                self.items.put(item, timeout=0.1)
                return
            except queue.Full:
                continue
        raise _Stopped

    def _on_summary(self, walker: Walker) -> None:
        self.walker = walker
        self.summary = {
            "intact": walker.out.summary_intact,
            "truncated": walker.out.truncated,
            "index": list(walker.index or []),
            "attachments": list(walker.attachment_offsets),
            "metadata": list(walker.metadata_offsets),
        }
        self.schemas, self.channels = dict(walker.out.schemas), dict(walker.out.channels)

    def _block(
        self,
        block: Block,
        schemas: dict[int, rec.SchemaRecord],
        channels: dict[int, rec.ChannelRecord],
    ) -> None:
        """One recovered block: buffered until the grid is planned, then placed."""
        self._account(block, schemas, channels)
        asm = self.asm
        if asm is not None:
            fast = self._fast_roles(asm, channels)
            if fast is not None and asm.place(block, *fast, self.counts):
                of = fast[0][block.table.channel]
                for j, seen in enumerate(self.passes):
                    seen.add(block.table.log_time[of == j])
                asm.settle()
            else:
                self._count(block, channels)
                self._feed(asm, self._decode(block, schemas, channels))
            return
        self._count(block, channels)
        if self.walker.index is not None:
            # chunks before this one that the walk lost
            self.lost_before = [
                LostSpan(c.start_time, c.end_time, c.channels)
                for c in self.walker.index
                if c.offset < block.offset and c.offset not in self.walker.recovered
            ]
        self.buffered.append((block, schemas, channels))
        if self.roles:
            self.decoded.append(self._decode(block, schemas, channels))
        self._announce(done=False)

    def _announce(self, *, done: bool) -> None:
        """Plan the grid once that can be done, hand the plan over, and wait for the go."""
        meas = list(self.options.get("measurement") or [TopicField(DEFAULT_MEASUREMENT)])
        topics = self._topics()
        if not done and meas[0].topic in topics and not self.roles:
            self._choose_roles(topics)
        first_times = [d[0][0] for d in self.decoded if d] if self.roles else []
        # enough first measurements to set the grid's phase as the end will (grid.phase_t0),
        # or as many chunks held as the memory allows (a sparse measurement topic: the end
        # then checks the phase, and a second pass follows if it moved)
        enough = sum(t.size for t in first_times) >= grid.PHASE_MESSAGES
        if not done and not (self.roles and (enough or len(self.buffered) >= _PLAN_BLOCKS)):
            return
        if not self.roles:
            self._choose_roles(topics)
            first_times = [d[0][0] for d in self.decoded if d]
        self._check_rates()
        self.header_ = StreamHeader(self._plan(first_times), tuple(topics))
        self._put(("header", self.header_))
        while not self.go.wait(0.1):
            if self.stop.is_set():
                raise _Stopped
        asm = self.asm
        assert asm is not None
        self._check_widths()
        for decoded in self.decoded:
            self._feed(asm, decoded)
        self.buffered, self.decoded = [], []

    def _check_rates(self) -> None:
        """Refuse, before the rows, a log whose first messages show a channel at another
        rate than the grid topic: it is brought onto the grid in memory
        (:func:`.grid.align` needs the messages on both sides of a grid point)."""
        spacings = [
            grid.median_spacing_ns(
                np.concatenate([d[j][0] for d in self.decoded if d] or [np.zeros(0, np.int64)])
            )
            for j in range(len(self.roles))
        ]
        first = spacings[0]
        for r, sp in zip(self.roles[1:], spacings[1:], strict=True):
            if first is not None and sp is not None and abs(sp - first) > SAME_RATE * first:
                raise NotStreamable(f"{r.tf.topic} is at another rate than the grid topic")

    def _rows(self, y: F64Array, xc: F64Array | None, u: F64Array | None) -> None:
        self._put(("rows", (y, xc, u)))

    def close(self) -> None:
        self.stop.set()
        while self.thread.is_alive():
            with contextlib.suppress(queue.Empty):
                self.items.get(timeout=0.05)
        self.thread.join()
        self.fh.close()
        # the walk's arrays may still view the map: let them go first
        with contextlib.suppress(BufferError):
            self.mm.close()

    def __enter__(self) -> LogStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _next(self) -> tuple[str, Any]:
        kind, payload = self.items.get()
        if kind == "error":
            exc = payload
            if isinstance(exc, LogError):
                raise LogError(one_line(exc.detail), parameter=exc.parameter, fix=exc.fix) from None
            raise exc
        return kind, payload

    # -- before the rows ------------------------------------------------------------------------

    def header(self) -> StreamHeader:
        """Walk until the grid can be planned; what the log states and the plan."""
        if self.header_got is None:
            kind, payload = self._next()
            assert kind == "header"
            self.header_got = payload
        return self.header_got

    def _topics(self) -> list[str]:
        channels = self.scan.channels if self.scan is not None else self.channels
        return sorted({c.topic for c in channels.values()})

    def _choose_roles(self, topics: list[str]) -> None:
        o = self.options
        allow = o.get("allow_fast", True)
        meas = list(o.get("measurement") or [TopicField(DEFAULT_MEASUREMENT)])
        known = self.known
        xc = o.get("controller_state")
        u = o.get("actuator")
        if xc is None and (DEFAULT_CONTROLLER_STATE in topics if known is None else known.has_xc):
            xc = TopicField(DEFAULT_CONTROLLER_STATE)
        if u is None and (DEFAULT_ACTUATOR in topics if known is None else known.has_u):
            u = TopicField(DEFAULT_ACTUATOR)
        self.roles = [
            _RoleState("measurement", tf, BlockDecoder(tf.topic, tf.field, allow_fast=allow))
            for tf in meas
        ]
        if xc is not None:
            self.roles.append(
                _RoleState(
                    "controller_state", xc, BlockDecoder(xc.topic, xc.field, allow_fast=allow)
                )
            )
        if u is not None:
            self.roles.append(
                _RoleState("actuator", u, BlockDecoder(u.topic, u.field, allow_fast=allow))
            )
        # blocks already buffered are decoded now
        self.decoded = [self._decode(*b[:3]) for b in self.buffered]

    def _account(
        self,
        block: Block,
        schemas: dict[int, rec.SchemaRecord],
        channels: dict[int, rec.ChannelRecord],
    ) -> None:
        """The block's place in the file, and the records known when it came."""
        if block.offset < self.last_offset:
            raise NotStreamable("a chunk was recovered out of file order")
        self.last_offset = block.offset
        self.schemas, self.channels = schemas, channels

    def _count(self, block: Block, channels: dict[int, rec.ChannelRecord]) -> None:
        """The block's messages per channel, and the channels not defined before them
        (the placement kernel counts the blocks it places itself)."""
        ids = block.table.channel
        if ids.size:
            counts = np.bincount(ids)
            self.counts[: counts.size] += counts
            present = np.flatnonzero(counts).tolist()
            if not set(present) <= channels.keys():
                self.unknown_channels.update(set(present) - set(channels))

    def _decode(
        self,
        block: Block,
        schemas: dict[int, rec.SchemaRecord],
        channels: dict[int, rec.ChannelRecord],
    ) -> list[tuple[I64Array, F64Array]]:
        return [r.decoder.decode(block, channels, schemas) for r in self.roles]

    def _plan(self, first_times: list[I64Array]) -> GridPlan:
        if self.known is not None:
            return self.known
        o = self.options
        metadata = self._stated_metadata()
        model_toml, problem = self._stated_model()
        times = np.concatenate(first_times) if first_times else np.zeros(0, np.int64)
        steps = np.diff(times)
        steps = steps[steps > 0]
        spacing = float(np.median(steps)) / 1e9 if steps.size else None
        given = o.get("sample_time")
        model_ts = o.get("model_sample_time")
        topic = self.roles[0].tf.topic
        ts: float
        source: SampleTimeSource
        if given is not None or states_a_sample_time(metadata, model_toml, model_ts):
            # the first stated value; the end of the pass checks it against the spacing
            ts, source = choose_sample_time(given, None, topic, metadata, model_toml, model_ts, [])
        elif spacing is not None and spacing > 0:
            ts, source = spacing, "message spacing"
        else:
            ts, source = 1.0, "message spacing"  # a guess the end of the pass corrects
        ts_ns = ts * 1e9
        t_first = grid.phase_t0(times[: grid.PHASE_MESSAGES], ts_ns) if times.size else 0
        if times.size and times[0] < 0:
            raise NotStreamable("log times beyond 2^63 ns")  # the in-memory reader's
        ids = {c.id for c in self.channels.values() if c.topic == topic}
        t0 = choose_t0(t_first, ts_ns, metadata, self.lost_before, ids, [])
        samples = self._samples_guess(t0, ts_ns, times)
        lo, hi = window(o.get("start"), o.get("end"), ts, samples)
        has_xc = any(r.role == "controller_state" for r in self.roles)
        has_u = any(r.role == "actuator" for r in self.roles)
        return GridPlan(
            ts, source, t0, samples, lo, hi, has_xc, has_u, metadata, model_toml, problem
        )

    def _samples_guess(self, t0: int, ts_ns: float, times: I64Array) -> int:
        meas = {r.tf.topic for r in self.roles if r.role == "measurement"}
        ids = {c.id for c in self.channels.values() if c.topic in meas}
        assert self.summary is not None
        if self.summary["intact"]:
            ends = [c.end_time for c in self.summary["index"] if not c.channels or c.channels & ids]
        else:
            ends = _chunk_end_times(self.fh.fileno(), len(self.mm))
        last = max([*ends, int(times[-1])] if times.size else ends or [t0])
        return int(grid.grid_index(np.array([last]), t0, ts_ns)[0]) + 1

    def _stated_metadata(self) -> Mapping[str, Mapping[str, str]]:
        """The metadata records walked so far, then those the summary indexes."""
        assert self.summary is not None
        records = list(self.walker.out.metadata)
        for offset in self.summary["metadata"]:
            got = _indexed(self.mm, offset, rec.OP_METADATA)
            if got is not None:
                with contextlib.suppress(rec.BadRecord):
                    records.append(rec.read_metadata(self.mm, got[0], got[1]))  # type: ignore[arg-type]
        out: dict[str, Mapping[str, str]] = {}
        for name, record in records:
            out.setdefault(name, MappingProxyType(dict(record)))
        return MappingProxyType(out)

    def _stated_model(self) -> tuple[str | None, str | None]:
        """The ``model.toml`` attachment's text, or why it cannot be used."""
        assert self.summary is not None
        problem = self.walker.out.bad_attachments.get(MODEL_ATTACHMENT)
        atts = list(self.walker.out.attachments)
        for offset in self.summary["attachments"]:
            got = _indexed(self.mm, offset, rec.OP_ATTACHMENT)
            if got is None:
                continue
            try:
                att, ok = rec.read_attachment(self.mm, got[0], got[1])  # type: ignore[arg-type]
            except rec.BadRecord:
                continue
            if ok:
                atts.append(att)
            elif att.name == MODEL_ATTACHMENT:
                problem = problem or "its CRC does not match (corrupt)"
        for att in atts:
            if att.name == MODEL_ATTACHMENT:
                try:
                    return att.data.decode("utf-8"), None
                except UnicodeDecodeError as exc:
                    return None, f"it is not UTF-8 text (byte {exc.start})"
        return None, problem

    # -- the rows -------------------------------------------------------------------------------

    def run(self, sink: RowSink) -> StreamEnd:
        """Hand the rows of the window to ``sink`` in order; the log's description at the end
        (or, when the plan of :meth:`header` did not hold, the plan to read it again with)."""
        plan = self.header().plan
        o = self.options
        widths: list[int | None] = []
        for r in self.roles:
            expected = {
                "controller_state": o.get("expected_xc_dims"),
                "actuator": o.get("expected_u_dims"),
            }.get(r.role)
            widths.append(expected if expected is not None else r.decoder.width)
        self.passes = [
            ChannelPass(
                plan.t0,
                plan.sample_time * 1e9,
                plan.samples,
                plan.lo,
                plan.hi,
                check_align(self.options.get("align", "hold")),
            )
            for _ in self.roles
        ]
        self.asm = RowAssembler(
            plan.t0,
            plan.sample_time * 1e9,
            plan.samples,
            plan.lo,
            plan.hi,
            [r.role for r in self.roles],
            self._rows,
            widths,
            stated=plan.sample_time
            if plan.sample_time_source in ("metadata", "model.toml", "model")
            else None,
        )
        self.go.set()
        while True:
            kind, payload = self._next()
            if kind == "done":
                break
            sink(*payload)
        return self._end(self.asm, self.helper)

    def _fast_roles(
        self, asm: RowAssembler, channels: dict[int, rec.ChannelRecord]
    ) -> tuple[I64Array, I64Array, I64Array] | None:
        """``(role_of, kinds, tags)`` for :meth:`.streamgrid.RowAssembler.place`, or
        ``None`` when no topic can take the fixed-layout path yet."""
        key = (len(channels), sum(len(r.decoder.codecs) for r in self.roles), tuple(asm.widths))
        if key == self._fast_key:
            return self._fast
        self._fast_key = key
        self._fast = None
        if sys.byteorder != "little" or not self.options.get("allow_fast", True):
            return None
        # -3: a channel not defined (yet), which the general path accounts for
        role_of = np.full(1 << 16, -3, np.int64)
        role_of[list(channels)] = -1
        kinds = np.zeros(len(self.roles), np.int64)
        tags = np.zeros(len(self.roles), np.int64)
        any_fast = False
        for j, r in enumerate(self.roles):
            layout = None
            for c in channels.values():
                if c.topic != r.tf.topic:
                    continue
                codec = r.decoder.codecs.get(c.id)
                plan = None if codec is None else codec[2]
                ok = plan is not None and asm.widths[j] is not None
                if ok and plan is not None and plan.fast == "protobuf-packed":
                    ok = 1 <= plan.field_number <= 15
                    kind, tag = _pk.PROTOBUF, (plan.field_number << 3) | 2
                elif ok and plan is not None and plan.fast == "cdr-float64-multiarray":
                    kind, tag = _pk.CDR, 0
                else:
                    ok = False
                if ok and layout not in (None, (kind, tag)):
                    ok = False  # one kernel layout per topic
                if ok and role_of[c.id] == -1:
                    layout = (kind, tag)
                    role_of[c.id] = j
                    any_fast = True
                else:  # another layout, or a topic read in two roles: the general path
                    role_of[c.id] = -2
            if layout is not None:
                kinds[j], tags[j] = layout
        if any_fast:
            self._fast = (role_of, kinds, tags)
        return self._fast

    def _feed(self, asm: RowAssembler, decoded: list[tuple[I64Array, F64Array]]) -> None:
        for j, (times, values) in enumerate(decoded):
            asm.add(j, times, values)
            self.passes[j].add(times)
        if decoded:
            self._check_widths()
        asm.settle()

    def _check_widths(self, *, final: bool = False) -> None:
        """Widths against the model's, as soon as they are known (the reader's errors)."""
        o = self.options
        meas = [r for r in self.roles if r.role == "measurement"]
        n_y = o.get("expected_dims")
        known = [r.decoder.width for r in meas]
        if n_y is not None and all(w is not None for w in known):
            total = sum(w for w in known if w is not None)
            if total != n_y and all(w for w in known):
                parts = " + ".join(
                    f"{r.tf.topic}:{r.decoder.plan_name} ({r.decoder.width})" for r in meas
                )
                raise LogError(
                    f"measurement has {total} values per sample ({parts}) but the model "
                    f"expects n_y = {n_y}"
                )
        for r in self.roles:
            expected = {
                "controller_state": o.get("expected_xc_dims"),
                "actuator": o.get("expected_u_dims"),
            }.get(r.role)
            w = r.decoder.width
            if expected is not None and w is not None and w != expected:
                raise LogError(
                    f"{r.role.replace('_', ' ')} {r.tf.topic}:{r.decoder.plan_name} has {w} "
                    f"values per message but the model expects {expected}"
                )

    def _check_end(self, asm: RowAssembler) -> Any:
        """The reader's refusals once the walk is over (as :class:`.assemble.Assembler`)."""
        from confaudit.logs.assemble import Assembler

        scan = self.scan
        assert scan is not None
        helper = Assembler(ScanSource(scan, "mcap"), self.options.get("allow_fast", True))
        topics = helper.topics
        if self.unknown_channels & set(scan.channels):
            raise NotStreamable("a channel was defined after its messages")
        for r in self.roles:
            if r.tf.topic not in topics:
                raise helper._missing_topic(r.role.replace("_", " "), r.tf.topic)
            r.decoder.finish(scan.channels, scan.schemas)
        for r in self.roles:
            d = r.decoder
            if d.undecodable:
                helper.notes.append(
                    f"{d.undecodable} messages on {r.tf.topic} could not be decoded at "
                    f"{d.plan_name}: treated as missing"
                )
        for j, r in enumerate(self.roles):
            if r.role != "measurement":
                continue
            if asm.placed(j).messages == 0:
                raise LogError(f"no usable measurement: no message on {r.tf.topic} was recovered")
            if not r.decoder.width:
                raise LogError(
                    f"no usable measurement: {r.tf.topic}:{r.decoder.plan_name} holds empty vectors"
                )
        return helper

    def _end(self, asm: RowAssembler, helper: Any) -> StreamEnd:
        scan = self.scan
        assert scan is not None and self.header_ is not None
        o = self.options
        plan = self.header_.plan
        meas = [r for r in self.roles if r.role == "measurement"]
        rows = {id(r): asm.placed(j).messages for j, r in enumerate(self.roles)}
        self._check_widths(final=True)
        model_toml = helper._model_toml()
        metadata = helper._metadata()
        first = asm.placed(0)
        given = o.get("sample_time")
        if given is not None or asm.spacing.exact:
            spacing = None if given is not None else asm.spacing.median_seconds()
            ts, source = choose_sample_time(
                given,
                spacing,
                meas[0].tf.topic,
                metadata,
                model_toml,
                o.get("model_sample_time"),
                helper.notes,
                uncertainty=0.0 if given is not None else asm.spacing.uncertainty(),
            )
        else:
            # more distinct spacings than counted exactly (log times that jitter): the
            # stated sample time holds if the median spacing is within its bounds
            if plan.sample_time_source not in ("metadata", "model.toml", "model"):
                raise NotStreamable(
                    "the log times are too irregular to tell the spacing in one pass"
                )
            ts, source = choose_sample_time(
                None,
                None,
                meas[0].tf.topic,
                metadata,
                model_toml,
                o.get("model_sample_time"),
                helper.notes,
            )
            if (ts, source) != (plan.sample_time, plan.sample_time_source) or not (
                asm.spacing.agrees()
            ):
                raise NotStreamable(
                    "the log times are too irregular to tell the spacing in one pass"
                )
        ts_ns = ts * 1e9
        ids0 = {c.id for c in scan.channels.values() if c.topic == meas[0].tf.topic}
        assert first.first_time is not None and first.last_time is not None
        t_first = asm.spacing.timeline_t0(ts_ns)  # grid.timeline's
        if t_first < 0:
            raise NotStreamable("log times beyond 2^63 ns")
        t0 = choose_t0(t_first, ts_ns, metadata, scan.lost_spans, ids0, helper.notes)
        end = int(grid.grid_index(np.array([first.last_time]), t0, ts_ns)[0])
        others = []
        for j, r in enumerate(self.roles[1:], start=1):
            last_time = asm.placed(j).last_time
            if r.role == "measurement" and last_time is not None:
                k = int(grid.grid_index(np.array([last_time]), t0, ts_ns)[0])
                if k > end + grid.MAX_GAP_SAMPLES:
                    # the in-memory reader would end the grid at that topic's last message
                    # within reach, which one pass does not keep
                    raise NotStreamable(f"{r.tf.topic} goes on far beyond the first topic")
                others.append(k)
        samples = grid_samples(
            end,
            others,
            sum(rows[id(r)] for r in meas),
            t0,
            ts_ns,
            scan.lost_spans,
            ids0,
        )
        lo, hi = window(o.get("start"), o.get("end"), ts, samples)
        # the first measurement topic makes the grid (a --grid of another is not streamed)
        rule = check_align(o.get("align", "hold"))
        # the channels were followed on the planned grid: judged when it is the final one
        # (else the pass is repeated on that)
        planned = (plan.t0, plan.sample_time, plan.samples, plan.lo, plan.hi)
        on_plan = planned == (t0, ts, samples, lo, hi)
        sources: list[SourceInfo] = []
        extra_rows: dict[str, int] = {}
        for j, r in enumerate(self.roles):
            p = asm.placed(j)
            if r.role != "measurement" and p.messages == 0:
                key = "xc" if r.role == "controller_state" else "u"
                helper.notes.append(f"no message on {r.tf.topic} was recovered: {key} left out")
                continue
            extra_rows[r.role] = p.messages
            width = int(r.decoder.width or 0)
            labels, units = component_names(
                topic_channels(scan, r.tf.topic),
                r.tf.topic,
                r.decoder.plan_name,
                width,
                sorted(r.decoder.schemas),
            )
            seen = self.passes[j]
            t = seen.timing()
            period = ts_ns if t.period_ns is None else t.period_ns
            if j and on_plan and not seen.placement_holds(rule, p.duplicates, period, t.gap_ns):
                raise NotStreamable(f"{r.tf.topic} is brought onto the grid by its rule")
            same = t.period_ns is not None and abs(t.period_ns - ts_ns) <= SAME_RATE * ts_ns
            source_info = SourceInfo(
                role=r.role,
                topic=r.tf.topic,
                field=r.decoder.plan_name,
                width=width,
                messages=p.messages,
                fast=r.decoder.fast,
                undecodable=r.decoder.undecodable,
                duplicates=p.duplicates if j == 0 else 0,
                outside=p.outside,
                off_grid=p.off_grid if j == 0 or same else 0,
                field_inferred=r.tf.field is None,
                labels=labels,
                units=units,
                alignment="grid" if j == 0 else rule,
                unused=0,
                missing_samples=seen.missing(),
                period_s=None if t.period_ns is None else t.period_ns / 1e9,
                jitter_rms_s=t.jitter_rms_ns / 1e9,
                jitter_max_s=t.jitter_max_ns / 1e9,
                dropouts=t.dropouts,
                dropout_messages=t.dropout_messages,
            )
            helper.notes.extend(placement_notes(source_info))
            sources.append(source_info)
        has_xc = "controller_state" in extra_rows
        has_u = "actuator" in extra_rows
        final = GridPlan(
            ts,
            source,
            t0,
            samples,
            lo,
            hi,
            has_xc,
            has_u,
            metadata,
            model_toml,
            helper.model_toml_problem,
        )
        if _differs(final, plan):
            return StreamEnd(None, final)
        if asm.missing == hi - lo:
            raise LogError(
                "no usable measurement: every sample in the window is missing or not finite"
            )
        xc_w = next((r.decoder.width for r in self.roles if r.role == "controller_state"), None)
        u_w = next((r.decoder.width for r in self.roles if r.role == "actuator"), None)
        info = LogInfo(
            t0_ns=t0 + round(lo * ts_ns),
            sample_time=ts,
            sample_time_source=source,
            samples=hi - lo,
            model_toml=model_toml,
            model_toml_problem=helper.model_toml_problem,
            metadata=metadata,
            channels=channel_infos(scan, self.counts),
            sources=tuple(sources),
            damage=DamageReport(
                damaged=scan.damaged,
                chunks_total=scan.chunks_total,
                chunks_lost=scan.chunks_lost,
                crc_failures=scan.crc_failures,
                truncated=scan.truncated,
                summary_intact=scan.summary_intact,
                missing_ranges=tuple(asm.ranges),
                nonfinite_samples=asm.nonfinite,
                notes=tuple(one_line(n) for n in helper.notes),
                duplicate_messages=sum(x.duplicates for x in sources),
                outside_messages=sum(x.outside for x in sources),
                undecodable_messages=sum(x.undecodable for x in sources),
                off_grid_messages=sum(x.off_grid for x in sources),
            ),
            missing_samples=asm.missing,
            used_fast_path=all(r.decoder.fast for r in self.roles),
            profile=scan.profile,
            n_y=int(sum(r.decoder.width or 0 for r in meas)),
            n_xc=xc_w if has_xc else None,
            n_u=u_w if has_u else None,
            time_jitter=TimeJitter("log", *asm.jitter()),
        )
        return StreamEnd(info, None)


def _differs(a: GridPlan, b: GridPlan) -> bool:
    """Whether a pass planned with ``b`` placed the rows where ``a`` puts them."""
    return (
        a.sample_time != b.sample_time
        or a.sample_time_source != b.sample_time_source
        or a.t0 != b.t0
        or a.samples != b.samples
        or (a.lo, a.hi) != (b.lo, b.hi)
        or (a.has_xc, a.has_u) != (b.has_xc, b.has_u)
        or a.model_toml != b.model_toml
        or {k: dict(v) for k, v in a.metadata.items()}
        != {k: dict(v) for k, v in b.metadata.items()}
    )


class _Stopped(Exception):
    """The consumer stopped the walk."""


def _indexed(mm: mmap.mmap, offset: int, op: int) -> tuple[int, int] | None:
    """Body bounds of the record of opcode ``op`` a summary index points at."""
    if not 8 <= offset <= len(mm) - 9:
        return None
    got, length = rec.record_header(mm, offset)  # type: ignore[arg-type]
    if got != op or length > len(mm) - offset - 9:
        return None
    return offset + 9, offset + 9 + length


def _chunk_end_times(fd: int, size: int) -> list[int]:
    """``message_end_time`` of every chunk that frames within the file, read record header
    by record header from the start (no chunk is decompressed, no page kept)."""
    out: list[int] = []
    pos = len(rec.MAGIC)
    while pos + 9 <= size:
        head = os.pread(fd, 9 + 16, pos)
        if len(head) < 9:
            break
        op, length = head[0], int.from_bytes(head[1:9], "little")
        stop = pos + 9 + length
        if stop > size or not (op <= rec.OP_DATA_END or op >= 0x80):
            break
        if op == rec.OP_CHUNK and len(head) == 25:
            out.append(int.from_bytes(head[17:25], "little"))
        if op == rec.OP_DATA_END:
            break
        pos = stop
    return out


def read_streamed(path: str | os.PathLike[str], **options: Any) -> LogData:
    """:func:`~confaudit.logs.read.read_log` by streaming passes, the rows collected: the
    same :class:`~confaudit.logs.logdata.LogData` (for tests, and to hold the two readers
    to each other). Raises :class:`~.streamgrid.NotStreamable` where the stream cannot go."""
    plan: GridPlan | None = None
    for _ in range(2):
        rows = _Rows()
        with LogStream(path, ReadOptions(**options), plan) as stream:  # type: ignore[typeddict-item]
            end = stream.run(rows.add)
        if end.info is not None:
            return rows.log(end.info)
        plan = end.retry
    raise NotStreamable("the grid planned twice did not hold")


class _Rows:
    def __init__(self) -> None:
        self.parts: list[tuple[F64Array, F64Array | None, F64Array | None]] = []

    def add(self, y: F64Array, xc: F64Array | None, u: F64Array | None) -> None:
        self.parts.append((y, xc, u))

    def _stack(self, i: int, width: int | None) -> F64Array | None:
        if width is None:
            return None
        parts = [p[i] for p in self.parts]
        a = np.concatenate(parts) if parts else np.zeros((0, width))  # type: ignore[arg-type]
        a = np.ascontiguousarray(a, dtype=np.float64)
        a.setflags(write=False)
        return a

    def log(self, info: LogInfo) -> LogData:
        y = self._stack(0, info.n_y)
        assert y is not None
        fields_ = {f: getattr(info, f) for f in info.__dataclass_fields__}
        return LogData(**fields_, y=y, xc=self._stack(1, info.n_xc), u=self._stack(2, info.n_u))
