"""Benchmark of ``confaudit record``: samples/s for 10^7 steps, all four topics.

Three figures, measured in the same run:

* **recorder** -- :func:`confaudit.workflows.record.record` exactly as ``confaudit record`` runs
  it (numba kernel, Message records laid out by numba, zstd chunks on two threads, CRCs,
  fsync and atomic rename), on ``--steps`` samples (default 10^7), median of ``--runs``
  runs after a warm-up, each in a child process whose peak RSS is reported;
* **naive** -- the obvious implementation: a per-sample Python simulation (numpy per
  step), one protobuf object per message and ``mcap_protobuf``'s writer
  (``write_message``). It is timed on ``--naive-steps`` samples (default 50 000) and its
  rate is extrapolated to the full run, as the cost per sample is constant;
* **ceiling** -- ``mcap.writer.Writer.add_message`` alone, fed pre-built payloads of the
  same sizes, four messages per sample, on ``--ceiling-steps`` samples: no recorder can
  beat it while writing through the ``mcap`` library.

The three are timed in turn within each run, so a change of load on the shared machine
affects all of them alike; the script prints medians, every run, and the ratios.

Targets: the recorder at >= 500 000 samples/s for 10^7 samples, and >= 5x the
ceiling of the library's own writer measured in the same run.

Run: ``.venv/bin/python bench/bench_record.py [--steps N] [--runs R] [--dir DIR]`` (a 10^7
log is 1.7 GB; ``--dir`` chooses where it is written and deleted).
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.writer import CompressionType, Writer
from mcap_protobuf.writer import Writer as ProtobufWriter

from confaudit.logs.schemas import (
    PROTO_MESSAGE,
    Encoding,
    channel_encoding,
    protobuf_file_descriptor_set,
)
from confaudit.logs.write import CHUNK_LIMIT, TOPICS, sample_times
from confaudit.maths.simulate import DEFAULT_BLOCK_SIZE, loop_matrices
from confaudit.model.file import bundled_model_path, load_model

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _child import mb, run_child

TARGET = 500_000
TARGET_VS_CEILING = 5.0
_RECORD = """
import sys, time
from pathlib import Path
from confaudit.model.file import bundled_model_path, load_model
from confaudit.logs.schemas import Encoding
from confaudit.workflows.record import record
model = load_model(bundled_model_path("three-tank-KS"))
target, steps, enc = Path(sys.argv[1]), int(sys.argv[2]), Encoding(sys.argv[3])
t = time.perf_counter()
result = record(model, target, steps=steps, seed=1, encoding=enc, force=True)
print(time.perf_counter() - t)
assert result.samples == steps
target.unlink()
"""


def vector_class() -> Any:
    fds = descriptor_pb2.FileDescriptorSet.FromString(protobuf_file_descriptor_set())
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fds.file[0])
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(PROTO_MESSAGE))


def time_recorder(steps: int, directory: Path, encoding: Encoding) -> tuple[float, int]:
    """Seconds of ``record()`` (timed inside a fresh child) and that child's peak RSS."""
    target = directory / "recorder.mcap"
    run = run_child([sys.executable, "-c", _RECORD, str(target), str(steps), encoding.value])
    return float(run.stdout.split()[-1]), run.peak_rss


def time_naive(model: Any, steps: int, directory: Path) -> float:
    """Per-sample simulation, one protobuf object per message, mcap_protobuf's writer."""
    Vector = vector_class()
    m = loop_matrices(model)
    target = directory / "naive.mcap"
    t = time.perf_counter()
    rng = np.random.default_rng(1)
    z0 = m.F_0 @ rng.standard_normal(m.n_x + m.n_c)
    x, xc = z0[: m.n_x], z0[m.n_x :]
    with open(target, "wb") as fh:
        writer = ProtobufWriter(fh)
        for k in range(steps):
            e = rng.standard_normal(m.n_noise)
            w = m.F_w @ e[: m.n_x]
            v = m.F_v @ e[m.n_x : m.n_x + m.n_y]
            y = m.C @ x + v
            u = m.Cc @ xc + m.Dc @ y
            t_ns = round(k * model.sample_time * 1e9)
            for topic, value in zip(
                (t for t, _ in TOPICS), (y + m.y_offset, u, x, xc), strict=True
            ):
                writer.write_message(topic, Vector(data=value.tolist()), t_ns, t_ns, k)
            x = m.A @ x + m.B @ u + w
            xc = m.Ac @ xc + m.Bc @ y
        writer.finish()
    dt = time.perf_counter() - t
    target.unlink()
    return dt


def time_ceiling(model: Any, steps: int, directory: Path) -> float:
    """``Writer.add_message`` alone, same writer settings, fed pre-built payloads.

    Payloads (random values, as compressible as the recorder's), times and sequences of
    each block of :data:`DEFAULT_BLOCK_SIZE` samples are built before the clock starts;
    only the four ``add_message`` calls per sample and the writer's own work are timed.
    """
    enc = channel_encoding(Encoding.PROTOBUF)
    p = model.plant
    widths = (p.n_y, model.controller.n_u, p.n_x, model.controller.n_c)
    rng = np.random.default_rng(0)
    b = DEFAULT_BLOCK_SIZE
    payloads = enc.encode_interleaved([rng.standard_normal((b, n)) for n in widths])
    blocks = []
    for start in range(0, steps, b):
        n = min(b, steps - start)
        times = np.repeat(sample_times(start, n, model.sample_time, 0), 4).tolist()
        blocks.append((n, times, np.repeat(np.arange(start, start + n), 4).tolist()))
    target = directory / "ceiling.mcap"
    with open(target, "wb") as fh:
        t = time.perf_counter()
        writer = Writer(
            fh,
            chunk_size=CHUNK_LIMIT - 4096,
            compression=CompressionType.ZSTD,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        writer.start()
        sid = writer.register_schema(enc.schema_name, enc.schema_encoding, enc.schema_data)
        channels = [writer.register_channel(topic, "protobuf", sid) for topic, _ in TOPICS]
        for n, times, seqs in blocks:
            collections.deque(
                map(writer.add_message, channels * n, times, payloads, times, seqs), maxlen=0
            )
        writer.finish()
        dt = time.perf_counter() - t
    target.unlink()
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000_000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--naive-steps", type=int, default=50_000)
    ap.add_argument("--ceiling-steps", type=int, default=500_000)
    ap.add_argument("--encoding", choices=[e.value for e in Encoding], default="protobuf")
    ap.add_argument("--dir", type=Path, default=None, help="scratch directory (default: tmp)")
    args = ap.parse_args()
    model = load_model(bundled_model_path("three-tank-KS"))
    encoding = Encoding(args.encoding)

    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        d = Path(tmp)
        time_recorder(20_000, d, encoding)  # warm-up: numba cache
        rec, rss = [], []
        for _ in range(args.runs):
            dt, peak = time_recorder(args.steps, d, encoding)
            rec.append(args.steps / dt)
            rss.append(peak)
        naive = [
            args.naive_steps / time_naive(model, args.naive_steps, d) for _ in range(args.runs)
        ]
        ceil = [
            args.ceiling_steps / time_ceiling(model, args.ceiling_steps, d)
            for _ in range(args.runs)
        ]

    r, n, c = statistics.median(rec), statistics.median(naive), statistics.median(ceil)
    print(f"three-tank K_S, {args.steps:,} steps, 4 topics, encoding {encoding.value}")
    print(f"runs: {args.runs} (medians; all runs in brackets)")
    print(
        f"recorder : {r:10,.0f} samples/s  {4 * r:11,.0f} messages/s"
        f"  [{', '.join(f'{v:,.0f}' for v in rec)}]  peak RSS {mb(max(rss))}"
    )
    print(
        f"naive    : {n:10,.0f} samples/s  {4 * n:11,.0f} messages/s"
        f"  [{', '.join(f'{v:,.0f}' for v in naive)}]"
        f"  (timed on {args.naive_steps} steps, extrapolated)"
    )
    print(
        f"ceiling  : {c:10,.0f} samples/s  {4 * c:11,.0f} messages/s"
        f"  [{', '.join(f'{v:,.0f}' for v in ceil)}]"
        f"  (Writer.add_message alone, {args.ceiling_steps} steps)"
    )
    print(f"recorder / naive   = {r / n:5.1f}x")
    print(f"recorder / ceiling = {r / c:5.2f}x")
    print(f"target {TARGET:,} samples/s: {'met' if r >= TARGET else 'NOT met'}")
    print(
        f"target >= {TARGET_VS_CEILING:g}x the library ceiling: "
        f"{'met' if r / c >= TARGET_VS_CEILING else 'NOT met'}"
    )


if __name__ == "__main__":
    main()
