"""Time reading a 10^6-sample protobuf log (4 topics) onto its sample grid.

Writes the log once (LOG_LAYOUT.md: zstd chunks <= 256 KiB, CRCs on) with the ``mcap``
writer, then prints the median time of ``read_log`` (fast path) beside the library-decoder
path of the same function and the plain ``make_reader(...).iter_decoded_messages()`` loop
that collects the same three topics, and the ratios.

    .venv/bin/python bench/bench_read.py [--samples N] [--log PATH] [--runs R]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from confaudit.logs.read import read_log
from readlog_fixtures import signals, write_log

TOPICS = {"/plant/y": 2, "/plant/u": 2, "/plant/x": 3, "/controller/xc": 3}
READ = ("/plant/y", "/plant/u", "/controller/xc")


def _plain_loop(path: Path) -> dict[str, np.ndarray]:
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        rows: dict[str, list[list[float]]] = {t: [] for t in READ}
        for _, channel, _, decoded in reader.iter_decoded_messages(log_time_order=False):
            if channel.topic in rows:
                rows[channel.topic].append(list(decoded.data))
    return {t: np.array(v) for t, v in rows.items()}


def _median(fn: object, runs: int) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10**6)
    ap.add_argument("--log", type=Path, help="reuse/keep the log at this path")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--baseline-runs", type=int, default=1)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    path = args.log or Path(tmp.name) / "bench.mcap"
    sig = signals(args.samples, seed=1, topics=TOPICS)
    if not path.exists():
        t = time.perf_counter()
        write_log(path, sig)
        size = path.stat().st_size / 2**20
        print(f"wrote {path} ({size:.1f} MiB) in {time.perf_counter() - t:.1f} s")
    read_log(path)  # numba compile or cache load, page cache warm
    d = read_log(path)
    assert d.used_fast_path
    assert d.samples == args.samples
    assert np.array_equal(d.y, sig["/plant/y"])
    assert d.xc is not None
    assert np.array_equal(d.xc, sig["/controller/xc"])

    t_fast = _median(lambda: read_log(path), args.runs)
    t_lib = _median(lambda: read_log(path, allow_fast=False), args.baseline_runs)
    t_plain = _median(lambda: _plain_loop(path), args.baseline_runs)
    n_msg = 4 * args.samples
    print(f"{args.samples:,} samples x 4 topics ({n_msg:,} protobuf messages), 3 topics decoded")
    print(f"  read_log, fast path       : {t_fast:7.3f} s  (median of {args.runs})")
    print(f"  read_log, library decoders: {t_lib:7.3f} s  (median of {args.baseline_runs})")
    print(f"  plain iter_decoded_messages loop: {t_plain:7.3f} s  (median of {args.baseline_runs})")
    print(
        f"  speed-up vs plain loop: {t_plain / t_fast:.1f}x; vs library path: {t_lib / t_fast:.1f}x"
    )
    tmp.cleanup()


if __name__ == "__main__":
    main()
