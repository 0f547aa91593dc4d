"""Time :func:`confaudit.outputs.rrd.write.write_rrd` on a 10^6-sample audit beside per-sample ``rr.log``.

The audit is of a recorded K_S log (every estimator: the most entities). ``write_rrd``
is timed whole (blueprint, every entity, flush, footer, fsync, rename), median of
``RUNS``. The baseline logs the same entities the obvious way, one ``rr.log`` call per
sample and entity after ``set_time`` on both timelines, into a file stream; it is timed
on the first ``BASELINE_SAMPLES`` samples and extrapolated linearly (in full it takes
minutes), also a median of ``RUNS``.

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
        for entity in rrd_entities.entity_names(f):
            out[f"{rrd_entities.ROOT_ESTIMATORS}/{name}/{entity}"] = rrd_entities.entity_values(
                f, entity
            )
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
    result = audit_file(log)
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


if __name__ == "__main__":
    main()
