"""Time :func:`confaudit.outputs.rrd.write.write_rrd` on a 10^6-sample audit beside per-sample ``rr.log``.

The audit is of a recorded K_S log (every estimator: the most entities). ``write_rrd``
(the lean recording, from the audit's decimated traces) is timed whole (blueprint, every
entity, flush, footer, fsync, rename), median of ``RUNS``, and its size printed (target:
<= 60 MB at 10^6 samples). The baseline logs every sample of the same entities the
obvious way, one ``rr.log`` call per sample and entity after ``set_time`` on both
timelines, into a file stream; it is timed on the first ``BASELINE_SAMPLES`` samples and
extrapolated linearly (in full it takes minutes), also a median of ``RUNS``.

    .venv/bin/python bench/bench_rrd.py [--samples N] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import uuid
from pathlib import Path

import numpy as np
import rerun as rr

from _benchlog import ks_log
from confaudit.audit.core import AuditResult
from confaudit.outputs.rrd import entities as rrd_entities
from confaudit.outputs.rrd import write as rrd
from confaudit.workflows.audit_file import audit_file

RUNS = 3
BASELINE_SAMPLES = 5_000


def entities(result: AuditResult) -> dict[str, np.ndarray]:
    """Every time series the recording holds, by entity path."""
    out = {"/log/y": np.asarray(result.log.y)}
    if result.log.xc is not None:
        out["/log/xc"] = np.asarray(result.log.xc)
    for name, f in result.estimators.items():
        assert f.trace is not None  # an in-memory audit keeps its traces
        root = f"{rrd_entities.ROOT_ESTIMATORS}/{name}"
        if f.error is not None:
            out[f"{root}/error"] = np.asarray(f.error)
        if f.band is not None:
            out[f"{root}/band"] = np.hstack([f.band, -f.band])
        out[f"{root}/estimate"] = np.asarray(f.trace.xc_hat)
        for attr in ("innovation", "nis"):
            if hasattr(f.trace, attr):
                v = np.asarray(getattr(f.trace, attr))
                out[f"{root}/{attr}"] = v if v.ndim == 2 else v[:, None]
    return out


def per_sample(result: AuditResult, path: Path, samples: int) -> float:
    """The naive recording: ``set_time`` + ``rr.log`` per sample and entity."""
    series = entities(result)
    ts = result.log.sample_time
    t = time.perf_counter()
    rec = rr.RecordingStream("confaudit-bench", recording_id=uuid.uuid4())
    rec.save(path)
    for k in range(samples):
        rec.set_time("k", sequence=k)
        rec.set_time("t", duration=k * ts)
        for entity, values in series.items():
            row = values[k]
            if np.all(np.isfinite(row)):
                rec.log(entity, rr.Scalars(row))
    rec.flush()
    rec.disconnect()
    return time.perf_counter() - t


def bulk(result: AuditResult, path: Path) -> float:
    t = time.perf_counter()
    rrd.write_rrd(result, path)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=10**6)
    ap.add_argument("--keep", type=Path, help="directory to keep the log in (reused if present)")
    args = ap.parse_args()
    log, _alive = ks_log(args.samples, args.keep)  # the temporary folder lives until main ends
    folder = log.parent
    result = audit_file(log, keep_traces=True)
    n_series = len(entities(result))
    out = folder / "bench.rrd"
    runs = [bulk(result, out) for _ in range(RUNS)]
    size = os.path.getsize(out) / 1e6
    n_base = min(BASELINE_SAMPLES, args.samples)
    base = [per_sample(result, folder / "naive.rrd", n_base) for _ in range(RUNS)]
    t_bulk = statistics.median(runs)
    t_base = statistics.median(base) * args.samples / n_base
    print(f".rrd of an audit of {args.samples:,} samples ({n_series} entities, K_S, 3 estimators):")
    print(
        f"  write_rrd (send_columns) : {t_bulk:.2f} s  (median of {RUNS}: "
        f"{', '.join(f'{r:.2f}' for r in runs)}; {size:.0f} MB)"
    )
    print(
        f"  per-sample rr.log        : {t_base:.0f} s  ({n_base:,} samples timed, median of "
        f"{RUNS}: {', '.join(f'{b:.2f}' for b in base)} s; extrapolated)"
    )
    print(f"  ratio                    : {t_base / t_bulk:.0f}x")
    print(f"  under 3 s                : {'yes' if t_bulk < 3.0 else 'NO'}")
    print(f"  target <= 60 MB          : {'met' if size <= 60 * 2**20 / 1e6 else 'NOT met'}")


if __name__ == "__main__":
    main()
