"""Time ``confaudit exposure``'s lattice search at p + m = 12, 16, 20, 24 channels.

Random wide loops (:func:`attacker_refs.wide_model` of tests/: a stable 4-state plant
with ``p`` sensors and ``m`` actuators under a random sparse 3-state controller, seeds
0, 1, 2, ``p = m``), the predictor (the paper's attacker): for each size the time of the
lattice search, the tap sets judged out of ``2^(p+m)`` and the minimal sets found; at 12
the enumeration of the same loops too (its minimal sets must be the same). The load
average is printed before and after: the machine is shared.

    PYTHONPATH=src .venv/bin/python bench/bench_exposure_lattice.py [--seeds N]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from attacker_refs import wide_model
from confaudit.maths.access import Estimate
from confaudit.maths.exposure import exposure


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    print(f"load average (1, 5, 15 min) before: {_load()}; {os.cpu_count()} cores")
    exposure(wide_model(0, 3, 3), search="lattice")  # compile (or load the cache)
    for n in (12, 16, 20, 24):
        p = m = n // 2
        for seed in range(args.seeds):
            model = wide_model(seed, p, m)
            t = time.perf_counter()
            lat = exposure(model, Estimate.PREDICTOR, search="lattice")
            dt = time.perf_counter() - t
            line = (
                f"p + m = {n} (seed {seed}): lattice {dt:6.2f} s, judged "
                f"{lat.sets_judged:,} of {lat.tap_sets:,} tap sets; "
                f"{len(lat.minimal_leaking)} minimal leaking, "
                f"{len(lat.minimal_protect)} minimal protect"
            )
            if n == 12:
                t = time.perf_counter()
                enum = exposure(model, Estimate.PREDICTOR, search="enumeration")
                de = time.perf_counter() - t
                same = set(enum.minimal_leaking) == set(lat.minimal_leaking) and set(
                    enum.minimal_protect
                ) == set(lat.minimal_protect)
                line += f"; enumeration {de:.2f} s ({'same' if same else 'DIFFERENT'} sets)"
            print(line, flush=True)
    print(f"load average after: {_load()}")


if __name__ == "__main__":
    main()
