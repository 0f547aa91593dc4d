"""The fuzz suite's long mode: tests/test_fuzz_*.py with a larger budget and fresh seeds.

The default run (part of ``make test``) is about a minute on two cores with fixed seeds;
this runs ``BUDGET`` times as many cases (default 20, about 15-20 minutes) with seeds
drawn from the clock (printed, so that a failure can be replayed with
``CONFAUDIT_FUZZ_SEED``), and prints what it found: the pytest summary, and nothing else
when every case held the contract.

    .venv/bin/python bench/bench_fuzz.py [BUDGET] [SEED]
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    budget = sys.argv[1] if len(sys.argv) > 1 else "20"
    seed = sys.argv[2] if len(sys.argv) > 2 else str(time.time_ns() % 2**32)
    env = {**os.environ, "CONFAUDIT_FUZZ_BUDGET": budget, "CONFAUDIT_FUZZ_SEED": seed}
    files = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "tests").glob("test_fuzz_*.py"))
    print(f"fuzz: budget {budget}x the default, seed {seed}, {len(files)} files", flush=True)
    start = time.perf_counter()
    # pytest-timeout's per-test limit grows with the budget; each case has its own deadline
    timeout = str(int(300 * float(budget)))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "--timeout",
            timeout,
            *files,
        ],
        cwd=ROOT,
        env=env,
        check=False,
    )
    took = time.perf_counter() - start
    verdict = (
        "found nothing" if proc.returncode == 0 else f"FOUND FAILURES (exit {proc.returncode})"
    )
    print(
        f"fuzz: {verdict} in {took:.0f} s (replay: CONFAUDIT_FUZZ_BUDGET={budget} "
        f"CONFAUDIT_FUZZ_SEED={seed} .venv/bin/python -m pytest tests/test_fuzz_*.py)"
    )
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
