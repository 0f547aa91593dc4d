"""How the cost of ``confaudit audit`` grows with the log: time and peak RSS at 10^5 .. 10^7.

Each size is recorded once (K_S, seed 1), then audited by the real command line as a
child process (``--json``; start-up included), median of ``--runs`` runs after a warm-up,
with the child's own peak RSS (``os.wait4``). ``--huge`` adds 10^8 samples (a 17 GB log:
check the free space of ``--dir`` first). The table shows time, samples/s, peak RSS, and
the growth factors from one size to the next.

    .venv/bin/python bench/bench_scale.py [--huge] [--sizes N ...] [--runs R] [--dir DIR] [--keep]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchlog import ks_log
from _child import mb, run_child


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--huge", action="store_true", help="also 10^8 samples (a 17 GB log)")
    ap.add_argument(
        "--sizes", type=int, nargs="+", default=[10**5, 10**6, 10**7], help="log lengths"
    )
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=None, help="where the logs go")
    ap.add_argument("--keep", action="store_true", help="keep the logs")
    args = ap.parse_args()
    sizes = list(args.sizes) + ([10**8] if args.huge else [])
    tmp = tempfile.TemporaryDirectory(dir=args.dir)
    folder = Path(tmp.name)
    rows = []
    try:
        for n in sizes:
            log, _ = ks_log(n, folder)
            exe = [
                sys.executable,
                "-m",
                "confaudit",
                "audit",
                str(log),
                "--json",
                f"{log}.json",
                "--force",
            ]
            run_child(exe)  # warm-up
            runs = [run_child(exe) for _ in range(args.runs)]
            t = statistics.median(r.seconds for r in runs)
            rows.append((n, t, max(r.peak_rss for r in runs), log.stat().st_size))
            if not args.keep:
                log.unlink()
    finally:
        if args.keep:
            print(f"logs kept in {folder}")
            tmp._finalizer.detach()  # type: ignore[attr-defined]
        else:
            tmp.cleanup()
    print(f"confaudit audit LOG --json OUT (K_S); load average {os.getloadavg()[0]:.1f}")
    print(f"{'samples':>12} {'log':>9} {'time':>8} {'M samples/s':>12} {'peak RSS':>9}  growth")
    prev = None
    for n, t, rss, size in rows:
        growth = ""
        if prev is not None:
            growth = (
                f"time x{t / prev[1]:.1f}, RSS x{rss / prev[2]:.2f} for x{n // prev[0]} samples"
            )
        print(f"{n:>12,} {mb(size):>9} {t:>7.2f}s {n / t / 1e6:>12.2f} {mb(rss):>9}  {growth}")
        prev = (n, t, rss)


if __name__ == "__main__":
    main()
