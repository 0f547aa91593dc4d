"""What the documented bounds cost (docs/commands.md#limits).

* ``check`` of a model at the dimension bound (a plant and a controller of
  ``MAX_DIMENSION`` states each, two inputs and outputs; and a controller alone), median of
  three runs, against the three-tank model;
* how long a long ``check`` (K_I, horizon 10^8: minutes) takes to stop after SIGINT and
  after SIGTERM, measured from the signal to the process's exit (median of three).

    .venv/bin/python bench/bench_limits.py
"""

from __future__ import annotations

import signal
import statistics
import subprocess
import sys
import time

import numpy as np

from confaudit.limits import MAX_DIMENSION
from confaudit.maths.theory import analyse
from confaudit.model.file import bundled_model_path, load_model
from confaudit.model.records import Controller, Model, Plant


def _stable(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    a = rng.standard_normal((n, n))
    return a * (rho / max(abs(np.linalg.eigvals(a))))


def _models() -> dict[str, Model]:
    rng = np.random.default_rng(0)
    n = MAX_DIMENSION
    plant = Plant(
        _stable(rng, n, 0.5),
        rng.standard_normal((n, 2)),
        rng.standard_normal((2, n)),
        np.eye(n),
        np.eye(2),
    )
    ctrl = Controller(
        _stable(rng, n, 0.5), rng.standard_normal((n, 2)), np.zeros((2, n)), np.zeros((2, 2))
    )
    return {
        "three-tank K_S (3 + 3 states)": load_model(bundled_model_path("three-tank-KS.toml")),
        f"plant and controller at the bound ({n} + {n} states)": Model(0.1, ctrl, plant, "big"),
        f"controller alone at the bound ({n} states)": Model(
            0.1, Controller(_stable(rng, n, 0.9), rng.standard_normal((n, 2))), None, "ctrl"
        ),
    }


def _stop_latency(sig: signal.Signals) -> float:
    proc = subprocess.Popen(
        [sys.executable, "-m", "confaudit", "check", "three-tank-KI", "--horizon", "100000000"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    time.sleep(4.0)
    t = time.perf_counter()
    proc.send_signal(sig)
    proc.wait(timeout=60)
    took = time.perf_counter() - t
    assert proc.returncode == 128 + sig, proc.returncode
    return took


def main() -> None:
    analyse(load_model(bundled_model_path("three-tank-KS.toml")))  # compile or load the cache
    print("check (theory from the model alone), median of 3:")
    for name, model in _models().items():
        runs = []
        for _ in range(3):
            t = time.perf_counter()
            analyse(model)
            runs.append(time.perf_counter() - t)
        print(f"  {name:<54} {statistics.median(runs):7.2f} s")
    for sig in (signal.SIGINT, signal.SIGTERM):
        runs = [_stop_latency(sig) for _ in range(3)]
        print(
            f"stop after {sig.name} during check --horizon 1e8: {statistics.median(runs):.2f} s "
            f"(median of 3; exit {128 + sig})"
        )


if __name__ == "__main__":
    main()
