"""Write simulated closed-loop samples as an MCAP log (the pinned layout of LOG_LAYOUT.md).

Topics ``/plant/y``, ``/plant/u``, ``/plant/x``, ``/controller/xc``, one message per sample
per topic, the four topics of sample ``k`` before those of ``k + 1``;
``log_time = publish_time = t0_ns + round(k * Ts * 1e9)`` and ``sequence = k``. Chunks are
zstd-compressed and at most 256 KiB uncompressed, so damage loses little; data, chunk and
summary CRCs are on. The exact model is attached as ``model.toml`` and a ``confaudit``
metadata record says how the log was made, how many samples it holds and whether the
recording was interrupted.

:func:`write_arrays` writes the same layout from arrays that were not simulated (an
importer's): only the topics it is given, the model attachment only when a model is
known, and no ``seed``.

The Message records of a block are laid out in bulk by numba and written by
:class:`confaudit.logs.mcapwriter.ChunkedWriter`, which gives the bytes of
``mcap.writer.Writer`` (the library's chunks, indexes, summary and CRCs) without its
per-message Python cost. The library installs no signal handlers: a caller that wants to
stop early passes ``should_stop``, which is polled between blocks.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import IO, Protocol

import numpy as np
import numpy.typing as npt

from confaudit._validate import FloatArray
from confaudit._version import __version__
from confaudit.errors import ModelError, RecordError
from confaudit.limits import check_log_times, check_sample_time, check_steps
from confaudit.logs._write_kernels import (
    MESSAGE_HEAD,
    SLACK,
    fixed_records,
    fixed_template,
    payload_records,
)
from confaudit.logs.importmeta import check_import_metadata
from confaudit.logs.mcapwriter import ChunkedWriter, MessageBlock
from confaudit.logs.schemas import ChannelEncoding, Encoding, channel_encoding
from confaudit.model.file import dumps_model
from confaudit.model.records import Model, split_unit

#: Topic of each logged signal, in the order the messages of one sample are written.
TOPICS: tuple[tuple[str, str], ...] = (
    ("/plant/y", "y"),
    ("/plant/u", "u"),
    ("/plant/x", "x"),
    ("/controller/xc", "xc"),
)
#: Largest uncompressed chunk: a damaged chunk loses at most this much of the log.
CHUNK_LIMIT = 256 * 1024
METADATA_NAME = "confaudit"
ATTACHMENT_NAME = "model.toml"
ATTACHMENT_MEDIA_TYPE = "application/toml"
CREATED_BY = "confaudit record"
CREATED_BY_IMPORT = "confaudit import"
#: Keys of the ``confaudit`` metadata record, as LOG_LAYOUT.md pins them.
METADATA_KEYS = (
    "tool_version",
    "seed",
    "steps",
    "samples",
    "encoding",
    "sample_time",
    "t0_ns",
    "interrupted",
    "model_sha256",
    "created_by",
)
#: Rows per block when writing arrays (bounds the payload lists held at once).
ARRAY_BLOCK = 1 << 14
#: zstd level of the chunks: level 1 compresses these float records as well as the
#: library's level 3 (within 1 %) at twice the speed.
ZSTD_LEVEL = 1
#: The Header record's ``library`` field.
LIBRARY = f"confaudit/{__version__}"
#: Log times are uint64 nanoseconds.


class SampleBlock(Protocol):
    """Consecutive samples ``start .. start + samples - 1``, one row each, of every topic
    of :data:`TOPICS` (as :class:`confaudit.maths.simulate.Block` holds them)."""

    @property
    def start(self) -> int: ...
    @property
    def samples(self) -> int: ...
    @property
    def y(self) -> FloatArray: ...
    @property
    def u(self) -> FloatArray: ...
    @property
    def x(self) -> FloatArray: ...
    @property
    def xc(self) -> FloatArray: ...


@dataclass(frozen=True)
class WriteResult:
    """What a recording wrote: ``samples`` of the ``steps`` asked for."""

    samples: int
    steps: int
    interrupted: bool
    encoding: Encoding
    topics: int = len(TOPICS)

    @property
    def messages(self) -> int:
        return self.samples * self.topics


def sample_times(start: int, count: int, sample_time: float, t0_ns: int) -> npt.NDArray[np.uint64]:
    """``t0_ns + round(k * Ts * 1e9)`` for ``k = start .. start + count - 1`` (ties to even)."""
    k = np.arange(start, start + count, dtype=np.float64)
    offsets = np.rint(k * sample_time * 1e9).astype(np.uint64)
    return offsets + np.uint64(t0_ns)


def bytes_bound(samples: int, widths: Iterable[int], encoding: Encoding) -> int:
    """About the most bytes a log of ``samples`` samples of topics ``widths`` wide takes:
    per message its record (31 bytes), its index entry (16) and its largest payload, plus a
    megabyte for the header, schemas, attachment and summary (compression only helps)."""
    enc = channel_encoding(Encoding(encoding))
    per_sample = sum(31 + 16 + enc.max_payload(w) for w in widths)
    return samples * per_sample + (1 << 20)


def check_t0(t0_ns: int, steps: int, sample_time: float) -> None:
    """Raise :class:`RecordError` unless every log time fits a uint64."""
    check_log_times(t0_ns, steps, sample_time, RecordError)


def write_log(
    stream: IO[bytes],
    model: Model,
    blocks: Iterable[SampleBlock],
    *,
    steps: int,
    seed: int,
    encoding: Encoding = Encoding.PROTOBUF,
    t0_ns: int = 0,
    should_stop: Callable[[], bool] | None = None,
    on_block: Callable[[int], None] | None = None,
    extra_metadata: Mapping[str, str] | None = None,
) -> WriteResult:
    """Write the samples of ``blocks`` (e.g. from :func:`confaudit.maths.simulate.simulate_blocks`).

    Parameters
    ----------
    stream
        Binary output; left open (the caller closes and syncs it).
    model
        The simulated model: attached as ``model.toml``, and its sample time sets the clock.
    blocks
        Consecutive blocks of samples, starting at ``k = 0``, ``steps`` samples in all.
    steps, seed
        Recorded in the metadata (``steps`` is what was asked for).
    encoding
        Channel encoding.
    t0_ns
        Log time of sample 0.
    should_stop
        Polled before each block; when it returns true the log is closed properly
        (summary, footer) with the samples written so far and ``interrupted=true``.
    on_block
        Called with the number of samples written after each block (progress).
    extra_metadata
        Further ``confaudit`` metadata keys (e.g. an importer's ``source_file``); the
        keys the recorder itself writes cannot be overridden.
    """
    check_steps(steps)
    check_t0(t0_ns, steps, model.sample_time)
    enc = channel_encoding(Encoding(encoding))
    model_toml = dumps_model(model).encode("utf-8")

    widths = _widths(model)
    metadata_extra = _checked_extra(extra_metadata, widths[0])
    names = [channel_metadata(attr, w, model) for (_, attr), w in zip(TOPICS, widths, strict=True)]
    out = _Messages(stream, enc, [topic for topic, _ in TOPICS], widths, model_toml, t0_ns, names)

    try:
        samples, interrupted = _write_samples(
            out, blocks, steps, widths, model.sample_time, should_stop, on_block
        )
        metadata = {
            "tool_version": __version__,
            "seed": str(int(seed)),
            "steps": str(int(steps)),
            "samples": str(samples),
            "encoding": enc.encoding.value,
            "sample_time": repr(float(model.sample_time)),
            "t0_ns": str(int(t0_ns)),
            "interrupted": "true" if interrupted else "false",
            "model_sha256": hashlib.sha256(model_toml).hexdigest(),
            "created_by": CREATED_BY,
        }
        out.finish({**metadata, **metadata_extra})
    finally:
        out.close()
    return WriteResult(samples, int(steps), interrupted, enc.encoding)


def _write_samples(
    out: _Messages,
    blocks: Iterable[SampleBlock],
    steps: int,
    widths: tuple[int, ...],
    sample_time: float,
    should_stop: Callable[[], bool] | None,
    on_block: Callable[[int], None] | None,
) -> tuple[int, bool]:
    """Write the blocks until ``steps`` samples or a stop request; ``(samples, interrupted)``."""
    samples = 0
    blocks_it = iter(blocks)
    while samples < steps:
        if should_stop is not None and should_stop():
            return samples, True
        block = next(blocks_it, None)
        if block is None:
            raise RecordError(f"the simulation ended after {samples} of {steps} samples")
        if block.start != samples:
            raise RecordError(f"block starts at sample {block.start}, expected {samples}")
        if tuple(getattr(block, attr).shape[1] for _, attr in TOPICS) != widths:
            raise RecordError("block vector sizes do not match the model")
        out.add(samples, sample_time, [getattr(block, attr) for _, attr in TOPICS])
        samples += block.samples
        if on_block is not None:
            on_block(samples)
    return samples, False


def write_arrays(
    stream: IO[bytes],
    signals: Mapping[str, FloatArray],
    *,
    sample_time: float,
    t0_ns: int = 0,
    encoding: Encoding = Encoding.PROTOBUF,
    model: Model | None = None,
    created_by: str = CREATED_BY_IMPORT,
    extra_metadata: Mapping[str, str] | None = None,
    labels: Mapping[str, Sequence[str]] | None = None,
) -> WriteResult:
    """Write given samples (not simulated ones) in the pinned layout.

    Parameters
    ----------
    signals
        ``(N, n)`` float64 arrays keyed by ``y``, ``u``, ``x``, ``xc`` (the attribute
        names of :data:`TOPICS`); ``y`` is required, the others are written when present.
        NaN entries are written as they are (a gap the reader reports); the ``json``
        encoding cannot carry them and is refused for such data.
    sample_time, t0_ns
        The clock: sample ``k`` is logged at ``t0_ns + round(k * Ts * 1e9)``.
    model
        Attached as ``model.toml`` when given (its sizes and sample time must agree with
        the data); without it the log has no attachment and no ``model_sha256``.
    created_by
        The ``created_by`` metadata value.
    extra_metadata
        Further ``confaudit`` keys, e.g. :data:`IMPORT_METADATA_KEYS`; the keys this
        function writes cannot be overridden.
    labels
        Component names per signal (``y``, ...), e.g. the imported arrays' names; they
        take the place of the model's names in the channel metadata.

    Raises
    ------
    RecordError
        No ``y``, an unknown signal, arrays of different lengths or not 2-D, a sample time
        that is not a positive number, log times beyond uint64, NaN with ``json``, a model
        that disagrees with the data, or malformed import metadata.
    """
    known = [attr for _, attr in TOPICS]
    unknown = sorted(set(signals) - set(known))
    if unknown:
        raise RecordError(f"unknown signal {', '.join(unknown)} (have {', '.join(known)})")
    if "y" not in signals:
        raise RecordError("a log needs the measurement y")
    present = [(topic, attr) for topic, attr in TOPICS if attr in signals]
    arrays = [np.ascontiguousarray(signals[attr], dtype=np.float64) for _, attr in present]
    if any(a.ndim != 2 for a in arrays):
        raise RecordError("every signal must be a (samples, n) array")
    samples = int(arrays[0].shape[0])
    if any(a.shape[0] != samples for a in arrays):
        raise RecordError("the signals have different numbers of samples")
    check_steps(samples)
    ts = check_sample_time(sample_time, error=RecordError)
    check_t0(t0_ns, samples, ts)
    enc = channel_encoding(Encoding(encoding))
    if enc.encoding is Encoding.JSON and not all(np.isfinite(a).all() for a in arrays):
        raise RecordError(
            "the json encoding cannot carry NaN or infinity (the data have gaps): "
            "use protobuf or ros2"
        )
    widths = tuple(int(a.shape[1]) for a in arrays)
    model_toml = None
    if model is not None:
        _check_model_fits(model, dict(zip([a for _, a in present], widths, strict=True)), ts)
        model_toml = dumps_model(model).encode("utf-8")
    metadata_extra = _checked_extra(extra_metadata, widths[0])

    names = [
        channel_metadata(a, w, model, (labels or {}).get(a))
        for (_, a), w in zip(present, widths, strict=True)
    ]
    out = _Messages(stream, enc, [topic for topic, _ in present], widths, model_toml, t0_ns, names)
    try:
        for start in range(0, samples, ARRAY_BLOCK):
            out.add(start, ts, [a[start : start + ARRAY_BLOCK] for a in arrays])
        metadata = {
            "tool_version": __version__,
            "steps": str(samples),
            "samples": str(samples),
            "encoding": enc.encoding.value,
            "sample_time": repr(ts),
            "t0_ns": str(int(t0_ns)),
            "interrupted": "false",
            "created_by": created_by,
        }
        if model_toml is not None:
            metadata["model_sha256"] = hashlib.sha256(model_toml).hexdigest()
        out.finish({**metadata, **metadata_extra})
    finally:
        out.close()
    return WriteResult(samples, samples, False, enc.encoding, len(present))


def channel_metadata(
    attr: str, width: int, model: Model | None, names: Sequence[str] | None = None
) -> dict[str, str]:
    """A channel's ``labels`` and ``units`` (JSON lists, docs/log-layout.md): ``names``,
    else the model's ``[plant] outputs``/``inputs`` for ``y``/``u``, else ``y[0]``,
    ``y[1]``, ...; a unit is a name's trailing ``[unit]``, else ``""``."""
    plant = model.plant if model is not None else None
    given = {"y": plant.outputs, "u": plant.inputs}.get(attr) if plant is not None else None
    if names is not None and len(names) == width:
        given = tuple(names)
    if given is not None and len(given) == width:
        names = list(given)
        units = [split_unit(n)[1] for n in names]
    else:
        names = [f"{attr}[{i}]" for i in range(width)]
        units = [""] * width
    return {"labels": json.dumps(names), "units": json.dumps(units)}


class _Messages:
    """One log being written: the writer started (chunking, compression, CRCs as pinned),
    the channels registered, the model attached; then blocks of samples, then the metadata.

    The shared loop of :func:`write_log` and :func:`write_arrays`. The Message records of
    a block are laid out by numba (:mod:`._write_kernels`) straight from the float rows
    (``json``: from the encoded payloads) and handed to :class:`ChunkedWriter` at once.
    """

    def __init__(
        self,
        stream: IO[bytes],
        enc: ChannelEncoding,
        topics: list[str],
        widths: tuple[int, ...],
        model_toml: bytes | None,
        t0_ns: int,
        channel_meta: list[dict[str, str]],
    ) -> None:
        payload_bound = 9 + 22 + enc.max_payload(max(widths))
        schema_bound = 9 + 64 + len(enc.schema_name) + len(enc.schema_data)
        self.writer = ChunkedWriter(
            stream,
            # a chunk closes once it exceeds chunk_size: leave room for one record
            chunk_size=CHUNK_LIMIT - max(payload_bound, schema_bound),
            profile=enc.profile,
            library=LIBRARY,
            level=ZSTD_LEVEL,
        )
        schema_id = self.writer.register_schema(
            enc.schema_name, enc.schema_encoding, enc.schema_data
        )
        self.channels = np.array(
            [
                self.writer.register_channel(t, enc.message_encoding, schema_id, meta)
                for t, meta in zip(topics, channel_meta, strict=True)
            ],
            dtype=np.int64,
        )
        self.enc = enc
        self.t0_ns = t0_ns
        self.widths = np.array(widths, dtype=np.int64)
        self.columns = np.concatenate([[0], np.cumsum(self.widths)[:-1]]).astype(np.int64)
        if enc.prefix is not None:
            prefixes = [enc.prefix(w) for w in widths]
            self.template = np.frombuffer(
                fixed_template(prefixes, list(widths), self.channels.tolist()), np.uint8
            )
            self.sizes = np.array(
                [MESSAGE_HEAD + len(p) + 8 * w for p, w in zip(prefixes, widths, strict=True)],
                dtype=np.int64,
            )
            starts = np.concatenate([[0], np.cumsum(self.sizes)[:-1]])
            self.heads = np.concatenate(
                [starts, starts + MESSAGE_HEAD + [len(p) for p in prefixes]]
            ).astype(np.int64)
        if model_toml is not None:
            self.writer.add_attachment(
                t0_ns, t0_ns, ATTACHMENT_NAME, ATTACHMENT_MEDIA_TYPE, model_toml
            )

    def add(self, start: int, sample_time: float, arrays: list[FloatArray]) -> None:
        """Samples ``start ..`` of every topic (one array per topic, same row count)."""
        n, k = int(arrays[0].shape[0]), len(self.channels)
        if n == 0:
            return
        times = sample_times(start, n, sample_time, self.t0_ns)
        if self.enc.prefix is not None:
            values = np.empty((n, int(self.widths.sum())), dtype="<f8")
            for a, c, w in zip(arrays, self.columns.tolist(), self.widths.tolist(), strict=True):
                values[:, c : c + w] = a
            sizes = np.tile(self.sizes, n)
            total = int(self.sizes.sum()) * n
            buf = np.empty(total + SLACK, dtype=np.uint8)
            fixed_records(
                values.view(np.uint64),
                self.columns,
                self.widths,
                self.template,
                self.heads,
                start,
                times,
                buf,
            )
            out = buf[:total]
        else:
            payloads = self.enc.encode_interleaved(arrays)
            lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=n * k)
            flat = np.frombuffer(b"".join(payloads) or b"\0", dtype=np.uint8)
            sizes = lengths + MESSAGE_HEAD
            out = np.empty(int(sizes.sum()), dtype=np.uint8)
            payload_records(flat, np.cumsum(lengths), k, self.channels, start, times, out)
        self.writer.add_messages(
            MessageBlock(out, sizes, np.tile(self.channels, n), np.repeat(times, k))
        )

    def finish(self, metadata: dict[str, str]) -> None:
        self.writer.add_metadata(METADATA_NAME, metadata)
        self.writer.finish()

    def close(self) -> None:
        self.writer.close()


def _checked_extra(extra: Mapping[str, str] | None, n_y: int) -> dict[str, str]:
    """The extra metadata, refusing pinned keys and malformed importer keys.

    ``source_sha256`` must be 64 lower-case hex digits and ``y_offset`` a JSON list of
    ``n_y`` finite numbers, so that a reader can trust what it finds under these names.
    """
    out = dict(extra or {})
    clash = sorted(set(out) & set(METADATA_KEYS))
    if clash:
        raise RecordError(f"extra metadata may not override {', '.join(clash)}")
    for key, value in out.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise RecordError(f"extra metadata {key!r}: keys and values must be strings")
    check_import_metadata(out, n_y, RecordError)
    return out


def _check_model_fits(model: Model, widths: Mapping[str, int], sample_time: float) -> None:
    c, p = model.controller, model.plant
    need = {"y": c.n_y, "xc": c.n_c, "u": c.n_u, "x": None if p is None else p.n_x}
    for attr, width in widths.items():
        want = need[attr]
        if want is not None and want != width:
            raise RecordError(f"{attr} has {width} channels but the model expects {want}")
    if abs(model.sample_time - sample_time) > 1e-9 * model.sample_time:
        raise RecordError(
            f"sample_time {sample_time!r} differs from the model's {model.sample_time!r}"
        )


def _widths(model: Model) -> tuple[int, int, int, int]:
    """Vector sizes of the four topics, in :data:`TOPICS` order."""
    plant, ctrl = model.plant, model.controller
    if plant is None or ctrl.n_u is None:
        raise ModelError("plant: a log needs the plant and the actuator map of the model")
    return plant.n_y, ctrl.n_u, plant.n_x, ctrl.n_c
