"""The recorded K_S logs the audit, scale, identify and .rrd benchmarks start from."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from confaudit.model.file import bundled_model_path, load_model
from confaudit.workflows.record import record


def ks_log(samples: int, keep: Path | None) -> tuple[Path, tempfile.TemporaryDirectory[str]]:
    """A recorded K_S log of ``samples`` samples (seed 1), in ``keep`` (reused if there)
    or in a temporary folder that lives as long as the returned handle."""
    tmp = tempfile.TemporaryDirectory()
    folder = keep or Path(tmp.name)
    log = folder / f"ks-{samples}.mcap"
    if not log.exists():
        t = time.perf_counter()
        record(load_model(bundled_model_path("three-tank-KS.toml")), log, steps=samples, seed=1)
        print(f"recorded {log} ({samples:,} samples) in {time.perf_counter() - t:.1f} s")
    return log, tmp
