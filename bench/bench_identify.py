"""Time ``confaudit identify --from-io`` (the real command line) at 10^4 to 10^6 samples, with
its peak RSS, and the realization inside ``robustness --identify``.

Measured in the same run, so that the load of the shared machine weighs on all alike:

* **identify** -- ``confaudit identify LOG --from-io -o OUT --json`` on a K_S log recorded
  with ``confaudit record`` (2 sensors, 2 actuators: 41 columns of Hankel data), as a child
  process (start-up included), median of ``--runs`` runs after a warm-up; its peak RSS is
  the child's own (``VmHWM``, bench/_child.py);
* **read** -- the same child reading the log only (``read_log``): the floor the
  identification stands on, so that ``identify - read`` is what the realization adds;
* **direct** (logs of at most ``DIRECT_MAX`` samples) -- the textbook MOESP of
  ``tests/realization_refs.py`` on the same arrays (the whole ``N x 41`` R and the full SVD
  of ``L22``): the quadratic memory the chunked factorisation removes;
* **listen** (``--listen`` sizes) -- one ``robustness --identify`` experiment
  (:func:`confaudit.maths.listening.listen`: simulate ``N`` samples in memory, realize,
  listen to 2000 fresh ones), its time and peak RSS.

Targets: 10^6 samples identified in <= 30 s and <= 500 MB peak RSS; memory flat in the
length: the peak grows by at most ``TARGET_PER_SAMPLE`` bytes per sample from the smallest
log to the largest (the log's arrays and a few copies of ``y`` and ``u``; the direct
method's R alone is 328 bytes per sample and its SVD quadratic).

    .venv/bin/python bench/bench_identify.py [--samples 10000 100000 1000000] [--runs 1]
        [--listen 100000 1000000] [--dir DIR] [--keep]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchlog import ks_log
from _child import mb, run_child

TARGET_SECONDS = 30.0
TARGET_RSS = 500 * 2**20
TARGET_PER_SAMPLE = 200
DIRECT_MAX = 20_000
TESTS = Path(__file__).resolve().parents[1] / "tests"

_READ = """
import sys
from confaudit.logs.read import read_log
read_log(sys.argv[1])
"""

_DIRECT = """
import sys
sys.path.insert(0, sys.argv[2])
from confaudit.logs.read import read_log
from realization_refs import quadratic_realization
log = read_log(sys.argv[1])
print(quadratic_realization(log.y, log.u).order)
"""

_LISTEN = """
import sys
from confaudit.maths.listening import listen
from confaudit.model.file import bundled_model_path, load_model
model = load_model(bundled_model_path("three-tank-KS.toml"))
print(listen(model, int(sys.argv[1]), 1, 0).order)
"""


def _env() -> dict[str, str]:
    # as the command line sets it for itself (cli/_threads.py), for the -c children too
    return {**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}


def identify(log: Path, runs: int) -> tuple[list[float], int, dict[str, object]]:
    out = log.with_suffix(".toml")
    exe = [sys.executable, "-m", "confaudit", "identify", str(log), "--from-io"]
    exe += ["-o", str(out), "--force", "--json"]
    run_child(exe)  # warm-up: numba caches, the page cache
    times, peak, doc = [], 0, {}
    for _ in range(runs):
        r = run_child(exe)
        times.append(r.seconds)
        peak = max(peak, r.peak_rss)
        doc = json.loads(r.stdout)
    return times, peak, doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[10**4, 10**5, 10**6])
    ap.add_argument("--listen", type=int, nargs="*", default=[10**5, 10**6])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=None, help="where the logs go")
    ap.add_argument("--keep", action="store_true", help="keep the logs")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(dir=args.dir)
    folder = Path(tmp.name)
    rows = {}
    try:
        for n in args.samples:
            log, _ = ks_log(n, folder)
            times, peak, doc = identify(log, args.runs)
            read = run_child([sys.executable, "-c", _READ, str(log)], env=_env())
            direct = None
            if n <= DIRECT_MAX:
                direct = run_child([sys.executable, "-c", _DIRECT, str(log), str(TESTS)], _env())
            rows[n] = (statistics.median(times), times, peak, read, direct, doc)
        listens = {
            n: run_child([sys.executable, "-c", _LISTEN, str(n)], env=_env()) for n in args.listen
        }
    finally:
        if args.keep:
            print(f"logs kept in {folder}")
            tmp._finalizer.detach()  # type: ignore[attr-defined]
        else:
            tmp.cleanup()
    load = os.getloadavg()
    print(
        f"confaudit identify LOG --from-io (K_S, 41 Hankel columns); load average "
        f"{load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f} on {os.cpu_count()} cores"
    )
    print(f"runs: {args.runs} (medians; all runs in brackets)")
    for n, (t, times, peak, read, direct, doc) in rows.items():
        extra = (
            f"; direct MOESP {direct.seconds:.2f} s, {mb(direct.peak_rss)}"
            if direct is not None
            else ""
        )
        print(
            f"  {n:>9,} samples: {t:6.2f} s  peak RSS {mb(peak)} (reading alone "
            f"{read.seconds:.2f} s, {mb(read.peak_rss)})  "
            f"order {doc.get('order')}  [{', '.join(f'{x:.2f}' for x in times)}]{extra}"
        )
    for n, r in listens.items():
        print(
            f"  robustness --identify, one experiment at N = {n:,}: {r.seconds:.2f} s, "
            f"peak RSS {mb(r.peak_rss)} (order {r.stdout.strip()})"
        )
    if 10**6 in rows:
        t6, _, peak6, *_ = rows[10**6]
        print(
            f"target <= {TARGET_SECONDS:.0f} s at 10^6: {'met' if t6 <= TARGET_SECONDS else 'NOT met'}"
        )
        print(f"target peak RSS <= 500 MB at 10^6: {'met' if peak6 <= TARGET_RSS else 'NOT met'}")
    if len(rows) > 1:
        small, large = min(rows), max(rows)
        per = (rows[large][2] - rows[small][2]) / (large - small)
        print(
            f"target peak RSS growth <= {TARGET_PER_SAMPLE} bytes/sample from {small:,} to "
            f"{large:,} samples ({per:.0f}): {'met' if per <= TARGET_PER_SAMPLE else 'NOT met'}"
        )


if __name__ == "__main__":
    main()
