"""Time 10^6 steps of the attacker's Riccati recursion for the marginal K_I model.

Prints steps/s of the numba kernel (median of several runs, after a warm-up compile) beside
the plain numpy loop (timed on fewer steps and extrapolated, since it is ~50x slower).

    .venv/bin/python bench/bench_riccati.py
"""

from __future__ import annotations

import statistics
import time

from confaudit.maths import riccati
from confaudit.maths.closedloop import closed_loop
from confaudit.model.file import bundled_model_path, load_model

STEPS = 10**6
NUMPY_STEPS = 50_000


def _time(cl, steps: int, backend: riccati.Backend) -> float:
    t = time.perf_counter()
    riccati.recursion(
        cl.Az, cl.Cz, cl.Q, cl.R, cl.Sigma0, steps, cl.controller_block, backend=backend
    )
    return time.perf_counter() - t


def main() -> None:
    cl = closed_loop(load_model(bundled_model_path("three-tank-KI.toml")))
    _time(cl, 10, "numba")  # compile (or load the cache)
    numba_runs = [_time(cl, STEPS, "numba") for _ in range(5)]
    numpy_runs = [_time(cl, NUMPY_STEPS, "numpy") for _ in range(3)]
    t_numba = statistics.median(numba_runs)
    t_numpy = statistics.median(numpy_runs) * STEPS / NUMPY_STEPS
    print(f"K_I Riccati recursion, {STEPS:,} steps (never converges: every step is computed)")
    print(f"  numba : {t_numba:.3f} s  ({STEPS / t_numba:,.0f} steps/s, median of 5)")
    print(
        f"  numpy : {t_numpy:.3f} s  ({STEPS / t_numpy:,.0f} steps/s, median of 3 runs of "
        f"{NUMPY_STEPS:,} steps, extrapolated)"
    )
    print(f"  speed-up numba / numpy: {t_numpy / t_numba:.1f}x")


if __name__ == "__main__":
    main()
