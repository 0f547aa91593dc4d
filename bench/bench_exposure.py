"""Time ``confaudit exposure`` on a loop with p + m = 12 channels (4,096 tap sets).

An LQG loop (6 states, 6 outputs, 6 inputs, observer-based controller of order 6, seed
3) written to a model file, then :func:`confaudit.workflows.exposure.run_exposure` as the
command runs it: the predictor (the default) timed as the median of 3 runs after a
warm-up, the filter and the fixed-lag smoother (lag 50) once each.

    .venv/bin/python bench/bench_exposure.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.linalg

from confaudit.maths.access import Estimate
from confaudit.model.file import save_model
from confaudit.model.records import Controller, Model, Plant, observer_based_controller
from confaudit.workflows.exposure import run_exposure


def lqg_model(n_x: int, n_y: int, n_u: int, seed: int) -> Model:
    """A random plant (spectral radius 1.1) with its LQG controller."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n_x, n_x))
    A *= 1.1 / float(np.max(np.abs(np.linalg.eigvals(A))))
    B, C = rng.standard_normal((n_x, n_u)), rng.standard_normal((n_y, n_x))
    Sw, Sv = np.eye(n_x), 0.1 * np.eye(n_y)
    X = scipy.linalg.solve_discrete_are(A, B, np.eye(n_x), np.eye(n_u))
    K = np.linalg.solve(B.T @ X @ B + np.eye(n_u), B.T @ X @ A)
    P = scipy.linalg.solve_discrete_are(A.T, C.T, Sw, Sv)
    L = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + Sv)
    plant = Plant(A, B, C, Sw, Sv)
    return Model(1.0, Controller(*observer_based_controller(plant, K, L)), plant, "LQG 6/6/6")


def _time(path: Path, est: Estimate) -> tuple[float, int, int]:
    t = time.perf_counter()
    run = run_exposure(path, (est,))
    e = run.exposures[0]
    return time.perf_counter() - t, len(e.rows), len(e.minimal_leaking)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lqg-6-6-6.toml"
        save_model(lqg_model(6, 6, 6, 3), path)
        _time(path, Estimate.PREDICTOR)  # compile (or load the cache)
        runs = [_time(path, Estimate.PREDICTOR) for _ in range(3)]
        t = statistics.median(r[0] for r in runs)
        print(f"exposure, p + m = 12 ({runs[0][1]:,} tap sets)")
        print(f"  predictor: {t:.2f} s (median of 3), {runs[0][2]} minimal leaking sets")
        for est in (Estimate.FILTER, Estimate.SMOOTHER):
            dt, _, n = _time(path, est)
            print(f"  {est}: {dt:.2f} s (once), {n} minimal leaking sets")


if __name__ == "__main__":
    main()
