"""Samples/s of the attacker's estimators on the three-tank models, per engine.

For each bundled model, a closed loop is simulated (plain seeded numpy loop) and replayed:

* numba (this package's engine): 10^6 samples, every estimator alone and all three together,
  median of 5 runs after a warm-up call (compile or cache load, timed separately);
* numpy (the package's reference loop): fewer samples, median of 3, extrapolated to 10^6;
* filterpy ``KalmanFilter`` per sample (update, then ``predict(u=y)``; the kalman only, as
  filterpy has no fixed-gain observer or replica): fewer samples, median of 3, extrapolated.

The ratios are against numba's kalman, measured in the same run. K_I's Riccati recursion
never converges (a controller mode on the unit circle), so its kalman computes the full
covariance update at every sample: the worst case.

    .venv/bin/python bench/bench_estimators.py [--samples N] [--slow-samples M]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
from filterpy.kalman import KalmanFilter

from confaudit.maths.closedloop import ClosedLoop, closed_loop
from confaudit.maths.estimators import replay as estimators
from confaudit.model.file import bundled_model_path, load_model
from confaudit.model.records import Model


def simulate(model: Model, steps: int, seed: int) -> np.ndarray:
    """Measurements of the closed loop eq. (3) from ``z(0) ~ N(0, Sigma0)``."""
    rng = np.random.default_rng(seed)
    p = model.plant
    assert p is not None
    cl = closed_loop(model)
    assert cl.Sigma0 is not None
    z = rng.multivariate_normal(np.zeros(cl.n_z), cl.Sigma0)
    # eta' = G [w; v] with G = [[I, B Dc], [0, Bc]], and y = Cz z + v
    c = model.controller
    assert c.D is not None
    G = np.block([[np.eye(p.n_x), p.B @ c.D], [np.zeros((c.n_c, p.n_x)), c.B]])
    w = rng.standard_normal((steps, p.n_x)) @ np.linalg.cholesky(p.Sigma_w).T
    v = rng.standard_normal((steps, p.n_y)) @ np.linalg.cholesky(p.Sigma_v).T
    noise = np.hstack([w, v]) @ G.T
    Azp, Cz = np.array(cl.Az_prime), np.array(cl.Cz)
    y = np.empty((steps, p.n_y))
    for k in range(steps):
        y[k] = Cz @ z + v[k]
        z = Azp @ z + noise[k]
    return y


def filterpy_kalman(cl: ClosedLoop, y: np.ndarray) -> np.ndarray:
    assert cl.Sigma0 is not None
    kf = KalmanFilter(dim_x=cl.n_z, dim_z=cl.n_y, dim_u=cl.n_y)
    kf.F, kf.B, kf.H = np.array(cl.Az), np.array(cl.SRinv), np.array(cl.Cz)
    kf.Q, kf.R, kf.P = np.array(cl.Q), np.array(cl.R), np.array(cl.Sigma0)
    kf.x = np.zeros((cl.n_z, 1))
    out = np.empty((len(y), cl.n_c))
    for k in range(len(y)):
        out[k] = kf.x[cl.controller_block, 0]
        kf.update(y[k])
        kf.predict(u=y[k].reshape(-1, 1))
    return out


def median_time(fn: Callable[[], object], runs: int) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_model(name: str, seed: int, N: int, M: int) -> None:
    model = load_model(bundled_model_path(f"three-tank-{name}.toml"))
    cl = closed_loop(model)
    y = simulate(model, N, seed)
    ys = np.array(y[:M])

    def run(
        which: tuple[estimators.EstimatorName, ...] | None,
        backend: estimators.Backend,
        data: np.ndarray,
    ) -> dict[estimators.EstimatorName, estimators.EstimatorTrace]:
        return estimators.run_estimators(model, data, which, backend, closed=cl)

    t0 = time.perf_counter()
    run(None, "numba", y[:10])
    warm = time.perf_counter() - t0
    rows: list[tuple[str, float]] = []
    for which in (("kalman",), ("observer",), ("replica",), None):
        label = "all three" if which is None else which[0]
        rows.append((f"numba {label}", median_time(lambda w=which: run(w, "numba", y), 5)))
    for which in (("kalman",), ("observer",), ("replica",)):
        t = median_time(lambda w=which: run(w, "numpy", ys), 3) * N / M
        rows.append((f"numpy {which[0]} (extrapolated)", t))
    t = median_time(lambda: filterpy_kalman(cl, ys), 3) * N / M
    rows.append(("filterpy kalman (extrapolated)", t))
    conv = run(("kalman",), "numba", y[:5000])["kalman"]
    assert isinstance(conv, estimators.KalmanTrace)
    frozen_at = conv.converged_at
    print(f"\n{model.name}  (kalman gain frozen at k = {frozen_at}; first call {warm:.2f} s)")
    base = dict(rows)["numba kalman"]
    for label, t in rows:
        print(f"  {label:32s} {t:8.3f} s  {N / t:14,.0f} samples/s  {t / base:8.1f}x numba kalman")


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--samples", type=int, default=10**6)
    ap.add_argument("--slow-samples", type=int, default=10_000)
    args = ap.parse_args()
    N, M = args.samples, args.slow_samples
    print(f"estimators on {N:,} samples (numpy and filterpy on {M:,}, extrapolated)")
    for seed, name in enumerate(("KS", "KU", "KI")):
        bench_model(name, seed, N, M)


if __name__ == "__main__":
    main()
