"""Time ``confaudit audit`` (the real command line) at 10^6 and 10^7 samples, with its peak RSS.

Measured in the same run, so that the load of the shared machine weighs on all alike:

* **audit** -- ``confaudit audit LOG --json OUT`` as a child process (start-up included),
  median of ``--runs`` runs after a warm-up; its peak RSS is the child's own
  (``os.wait4``);
* **read** -- merely reading the file and decompressing every chunk, in one thread, the
  floor any reader of the file stands on (median of ``--runs``);
* **baseline** (at 10^6 only) -- the obvious script: ``mcap``'s decoded-message iterator
  (protobuf decoder factory) feeding filterpy's ``KalmanFilter`` one sample at a time (the
  paper's predictor: read the prior, ``update(y)``, ``predict(u=y)``), timed on the first
  ``BASELINE_SAMPLES`` samples and extrapolated linearly.

Targets: at 10^7 samples >= 2 M samples/s end to end on an idle machine, and,
as a ratio that holds under load, within 3x of ``read``; peak RSS <= 400 MB and flat
within 20 % from 10^6 to 10^7; at 10^6 >= 50x the baseline.

    .venv/bin/python bench/bench_audit.py [--samples 1000000 10000000] [--runs 3] [--dir DIR]

The logs (a 10^7-sample log is 1.7 GB) are written in ``--dir`` (default a temporary
folder) and deleted at the end unless ``--keep``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zstandard
from filterpy.kalman import KalmanFilter
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchlog import ks_log
from _child import mb, run_child
from confaudit.logs import records as rec
from confaudit.maths.closedloop import closed_loop
from confaudit.model.file import bundled_model_path, load_model

BASELINE_SAMPLES = 20_000
TARGET_RATE = 2_000_000
TARGET_READ_RATIO = 3.0
TARGET_RSS = 400 * 2**20
TARGET_FLAT = 0.20
TARGET_SPEEDUP = 50.0


def read_decompress(path: Path) -> float:
    """Seconds to read the file and decompress every chunk, in this one thread."""
    t = time.perf_counter()
    with open(path, "rb") as fh:
        data = fh.read()
    d = zstandard.ZstdDecompressor()
    pos = len(rec.MAGIC)
    while pos + 9 <= len(data):
        op, length = rec.record_header(data, pos)
        if op == rec.OP_CHUNK:
            h = rec.read_chunk_header(data, pos, pos + 9 + length)
            view = memoryview(data)[h.records_start : h.records_end]
            d.decompress(view, max_output_size=h.uncompressed_size)
        elif op == rec.OP_DATA_END:
            break
        pos += 9 + length
    return time.perf_counter() - t


def baseline(path: Path, samples: int) -> float:
    """Decoded-message iterator + filterpy, per sample; returns seconds for ``samples``."""
    cl = closed_loop(load_model(bundled_model_path("three-tank-KS.toml")))
    t = time.perf_counter()
    kf = KalmanFilter(dim_x=6, dim_z=2, dim_u=2)
    kf.F, kf.B, kf.H = np.array(cl.Az), np.array(cl.SRinv), np.array(cl.Cz)
    kf.Q, kf.R, kf.P, kf.x = np.array(cl.Q), np.array(cl.R), np.array(cl.Sigma0), np.zeros((6, 1))
    estimates = []
    n = 0
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/plant/y"]):
            y = np.array(msg.data).reshape(2, 1)
            estimates.append(kf.x[3:, 0].copy())
            kf.update(y)
            kf.predict(u=y)
            n += 1
            if n >= samples:
                break
    return time.perf_counter() - t


def audit(log: Path, runs: int) -> tuple[list[float], int]:
    exe = [sys.executable, "-m", "confaudit", "audit", str(log), "--json", f"{log}.json", "--force"]
    run_child(exe)  # warm-up: numba caches, the page cache
    times, peak = [], 0
    for _ in range(runs):
        r = run_child(exe)
        times.append(r.seconds)
        peak = max(peak, r.peak_rss)
    return times, peak


def met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[10**6, 10**7])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--dir", type=Path, default=None, help="where the logs go")
    ap.add_argument("--keep", action="store_true", help="keep the logs")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(dir=args.dir)
    folder = Path(tmp.name)
    rows = {}
    try:
        for n in args.samples:
            log, _ = ks_log(n, folder)
            times, peak = audit(log, args.runs)
            reads = [read_decompress(log) for _ in range(args.runs)]
            rows[n] = (statistics.median(times), times, peak, statistics.median(reads))
        n_base = None
        if 10**6 in rows:
            log = folder / f"ks-{10**6}.mcap"
            n_base = min(BASELINE_SAMPLES, 10**6)
            t_base = baseline(log, n_base) * 10**6 / n_base
    finally:
        if args.keep:
            print(f"logs kept in {folder}")
            tmp._finalizer.detach()  # type: ignore[attr-defined]
        else:
            tmp.cleanup()
    load = os.getloadavg()
    print(f"confaudit audit LOG --json OUT (K_S, all estimators); load average {load[0]:.1f}")
    print(f"runs: {args.runs} (medians; all runs in brackets)")
    for n, (t, times, peak, read) in rows.items():
        print(
            f"  {n:>11,} samples: {t:6.2f} s  {n / t / 1e6:5.2f} M samples/s  "
            f"peak RSS {mb(peak)}  read+decompress {read:5.2f} s  "
            f"ratio {t / read:4.2f}x  [{', '.join(f'{x:.2f}' for x in times)}]"
        )
    if n_base is not None:
        t6 = rows[10**6][0]
        print(
            f"  baseline at 10^6 (mcap iterator + filterpy, {n_base:,} samples timed, "
            f"extrapolated): {t_base:.1f} s; speed-up {t_base / t6:.0f}x"
        )
        print(
            f"target >= {TARGET_SPEEDUP:.0f}x the baseline at 10^6: {met(t_base / t6 >= TARGET_SPEEDUP)}"
        )
    if 10**7 in rows:
        t7, _, peak7, read7 = rows[10**7]
        print(f"target >= 2 M samples/s at 10^7: {met(10**7 / t7 >= TARGET_RATE)}")
        print(
            f"target within {TARGET_READ_RATIO:g}x of read+decompress at 10^7: {met(t7 / read7 <= TARGET_READ_RATIO)}"
        )
        print(f"target peak RSS <= 400 MB at 10^7: {met(peak7 <= TARGET_RSS)}")
        if 10**6 in rows:
            peak6 = rows[10**6][2]
            growth = peak7 / peak6 - 1
            print(
                f"target peak RSS flat within 20 % from 10^6 to 10^7 ({growth:+.0%}): {met(abs(growth) <= TARGET_FLAT)}"
            )


if __name__ == "__main__":
    main()
