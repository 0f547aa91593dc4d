"""Time ``batch`` over 100 logs of 10^4 samples with 1 and 2 worker processes.

The logs are the three bundled controllers (K_S, K_U, K_I, recorded once each with their
own seed) copied round-robin to ``--logs`` files, so every run audits the same bytes; each
run starts a fresh process pool (spawn start-up included, as a user pays it) and audits
everything again (``force``). Printed: the median of ``--runs`` runs for a pool of 1, a
pool of 2 and the in-process engine (``--jobs 1``), the speed-up of 2 workers over 1, and
beside it the speed-up a pure-Python loop gets from 2 processes in the same runs (on a
machine shared with other work this ceiling is well below 2).

    .venv/bin/python bench/bench_batch.py [--logs 100] [--samples 10000] [--runs 3]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from confaudit.model.file import bundled_model_path, load_model
from confaudit.workflows.batch.run import BatchOptions, Engine, discover, local_engine, run_batch
from confaudit.workflows.record import record


def make_logs(directory: Path, count: int, samples: int) -> None:
    sources = []
    for seed, which in enumerate(("KS", "KU", "KI"), start=1):
        src = directory / f"source-{which}.mcap"
        record(
            load_model(bundled_model_path(f"three-tank-{which}.toml")),
            src,
            steps=samples,
            seed=seed,
        )
        sources.append(src)
    logs = directory / "logs"
    logs.mkdir()
    for i in range(count):
        shutil.copy(sources[i % 3], logs / f"log-{i:03d}.mcap")


def _burn(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i
    return s


def cpu_parallelism(workers: int = 2, tasks: int = 8, n: int = 2_000_000) -> float:
    """Speed-up of ``workers`` processes over one on a pure-Python loop: what the machine
    gives right now (other users' load included), the ceiling for the batch's speed-up."""
    import concurrent.futures as cf
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    times = []
    for w in (1, workers):
        with cf.ProcessPoolExecutor(w, mp_context=ctx) as ex:
            list(ex.map(_burn, [1] * w))  # started
            t = time.perf_counter()
            list(ex.map(_burn, [n] * tasks))
            times.append(time.perf_counter() - t)
    return times[0] / times[1]


def timed(make_engine: Callable[[], Engine], logs: Path, out: Path) -> float:
    inputs = discover([logs])
    t = time.perf_counter()
    with make_engine() as engine:
        result = run_batch(inputs, out, BatchOptions(force=True), engine)
    elapsed = time.perf_counter() - t
    assert result.count("audited") == len(inputs), "every log audited"
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--logs", type=int, default=100)
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        make_logs(d, args.logs, args.samples)
        engines: dict[str, Callable[[], Engine]] = {
            "pool of 1": lambda: local_engine(1, pool=True),
            "pool of 2": lambda: local_engine(2),
            "in-process (--jobs 1)": lambda: local_engine(1),
        }
        times: dict[str, list[float]] = {name: [] for name in engines}
        ceiling = []
        for _ in range(args.runs):  # interleaved, so drifting load hits every engine alike
            for name, make in engines.items():
                times[name].append(timed(make, d / "logs", d / "out"))
            ceiling.append(cpu_parallelism())
        print(f"batch over {args.logs} logs of {args.samples} samples, median of {args.runs} runs:")
        med = {name: statistics.median(ts) for name, ts in times.items()}
        for name, m in med.items():
            per_log = 1e3 * m / args.logs
            spread = ", ".join(f"{t:.2f}" for t in times[name])
            print(f"  {name:<22} {m:7.2f} s  ({per_log:.1f} ms per log; runs: {spread})")
        print(f"speed-up, 2 workers over 1: {med['pool of 1'] / med['pool of 2']:.2f}x")
        print(
            f"  (the machine's own ceiling in the same runs: a pure-Python loop on 2 processes "
            f"runs {statistics.median(ceiling):.2f}x as fast as on 1)"
        )
        print(
            f"speed-up, 2 workers over in-process: {med['in-process (--jobs 1)'] / med['pool of 2']:.2f}x"
        )


if __name__ == "__main__":
    main()
