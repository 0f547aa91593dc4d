"""Time ``confaudit robustness`` on the three bundled models at the default levels and draws,
and ``check --attacker-model`` on K_I (the attacker's Riccati never converges: every one of
the 10^6 steps of the augmented recursion is computed).

Runs the commands as a user does (a fresh process each, so the single-threaded BLAS the
command asks for is in effect); prints the median wall time of 3 runs.

    .venv/bin/python bench/bench_robustness.py
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from confaudit.model.file import open_model, save_model

MODELS = ["three-tank-KS.toml", "three-tank-KU.toml", "three-tank-KI.toml"]


def _wall(args: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "confaudit", *args], check=True, capture_output=True)
    return time.perf_counter() - t


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        _wall(["robustness", MODELS[0], "--draws", "1", "--levels", "0.1"])  # numba caches
        runs = [
            _wall(["robustness", *MODELS, "--json", str(Path(tmp) / "r.json")]) for _ in range(3)
        ]
        print(
            f"robustness, 3 bundled models, default levels and draws: {statistics.median(runs):.1f} s (median of 3)"
        )
        other = Path(tmp) / "ki-off.toml"
        # the attacker's plant off by 1 %, its controller exact: its own Riccati converges
        # only polynomially (rho(Ac) = 1), so every step is computed
        ki, _ = open_model(MODELS[2])
        assert ki.plant is not None
        save_model(replace(ki, plant=replace(ki.plant, A=ki.plant.A * 1.01)), other)
        runs = [_wall(["check", MODELS[2], "--attacker-model", str(other)]) for _ in range(3)]
        print(
            f"check K_I --attacker-model (10^6 steps): {statistics.median(runs):.1f} s (median of 3)"
        )


if __name__ == "__main__":
    main()
