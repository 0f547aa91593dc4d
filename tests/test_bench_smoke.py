"""The benchmarks run: ``bench/`` scripts of docs/performance.md, at a toy size.

The figures themselves are the benchmarks' business (never timed here); this only holds
the scripts to the command line they drive, so that a change of the contract (a new
refusal, a renamed flag) cannot leave them broken until the next time someone measures.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"

pytestmark = pytest.mark.slow

CASES = {
    "bench_audit.py": ["--samples", "3000", "--runs", "1"],
    "bench_scale.py": ["--sizes", "2000", "4000"],
    "bench_read.py": ["--samples", "3000", "--runs", "1"],
    "bench_read_bags.py": ["--messages", "2000,4000", "--runs", "1"],
    "bench_read_ulog.py": ["--minutes", "0.5"],
    "bench_record.py": [
        "--steps", "20000", "--runs", "1", "--naive-steps", "500", "--ceiling-steps", "2000"
    ],
    "bench_rrd.py": ["--samples", "3000"],
    "bench_identify.py": ["--samples", "3000", "4000", "--listen", "3000"],
}  # fmt: skip


@pytest.mark.parametrize("script", sorted(CASES))
def test_benchmark_runs(tmp_path: Path, script: str) -> None:
    env = {
        **os.environ,
        "HOME": str(tmp_path),
        "XDG_CONFIG_HOME": str(tmp_path / "config"),
        "XDG_DATA_HOME": str(tmp_path / "data"),
        "TMPDIR": str(tmp_path),
    }
    proc = subprocess.run(
        [sys.executable, str(BENCH / script), *CASES[script]],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip(), "printed no figures"
