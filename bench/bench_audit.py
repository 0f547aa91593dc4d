"""Time ``confaudit audit`` on a 10^6-sample log beside what a user would otherwise write.

The baseline is the obvious script: ``mcap``'s decoded-message iterator (protobuf decoder
factory) feeding filterpy's ``KalmanFilter`` one sample at a time (the paper's one-step
predictor: read the prior, ``update(y)``, ``predict(u=y)``). It is timed on the first
``BASELINE_SAMPLES`` samples and extrapolated linearly (it is ~100x slower); the audit is
the real command line, as a subprocess, JSON output, median of ``RUNS`` runs.

    .venv/bin/python bench/bench_audit.py [--samples N] [--keep DIR]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from filterpy.kalman import KalmanFilter
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from _benchlog import ks_log
from confaudit.maths.closedloop import closed_loop
from confaudit.model.file import bundled_model_path, load_model

RUNS = 3
BASELINE_SAMPLES = 20_000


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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=10**6)
    ap.add_argument("--keep", type=Path, help="directory to keep the log in (reused if present)")
    args = ap.parse_args()
    log, _alive = ks_log(args.samples, args.keep)  # the temporary folder lives until main ends
    folder = log.parent
    exe = [
        sys.executable,
        "-m",
        "confaudit",
        "audit",
        str(log),
        "--json",
        str(folder / "audit.json"),
    ]
    subprocess.run(exe, check=True, capture_output=True)  # warm the numba cache
    runs = []
    for _ in range(RUNS):
        t = time.perf_counter()
        subprocess.run(exe, check=True, capture_output=True)
        runs.append(time.perf_counter() - t)
    t_audit = statistics.median(runs)
    n_base = min(BASELINE_SAMPLES, args.samples)
    t_base = baseline(log, n_base) * args.samples / n_base
    print(f"audit of {args.samples:,} samples (all estimators, JSON), whole command line:")
    print(
        f"  confaudit audit : {t_audit:.2f} s  (median of {RUNS}: {', '.join(f'{r:.2f}' for r in runs)})"
    )
    print(
        f"  baseline        : {t_base:.1f} s  (mcap decoded iterator + filterpy per sample; "
        f"{n_base:,} samples timed, extrapolated)"
    )
    print(f"  speed-up        : {t_base / t_audit:.0f}x")


if __name__ == "__main__":
    main()
