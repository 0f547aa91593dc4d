"""The streaming audit holds no whole-log array: its memory does not grow with the log.

Two logs whose lengths differ by two million samples (both a whole number of the
decimator's buckets, so that every fixed-size buffer is the same) are audited in a child
process each, with :mod:`tracemalloc` tracking every allocation (numpy's array buffers
included). One float per sample more would be 16 MB more at the peak; the peaks must
agree within a few MB (the per-chunk index of the walk grows by a few hundred bytes per
chunk). The in-memory audit of the longer log, for scale, peaks beyond a gigabyte.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from confaudit.maths.decimate import BUCKETS
from confaudit.model.file import bundled_model_path, load_model
from confaudit.workflows.record import record

pytestmark = pytest.mark.slow

_CHILD = """
import json, sys, tracemalloc
from confaudit.workflows.audit_file import audit_file
audit_file(sys.argv[2])  # numba caches, imports: not part of the measure
tracemalloc.start()
result = audit_file(sys.argv[1])
_, peak = tracemalloc.get_traced_memory()
print(json.dumps({"peak": peak, "samples": result.log.samples}))
"""


def _peak(log: Path, small: Path) -> tuple[int, int]:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(log), str(small)],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    return int(doc["peak"]), int(doc["samples"])


def test_peak_memory_does_not_grow_with_the_log(tmp_path: Path) -> None:
    model = load_model(bundled_model_path("three-tank-KS"))
    short, long_ = 20 * BUCKETS, 84 * BUCKETS  # 655 360 and 2 752 512 samples
    paths = {}
    for n in (1000, short, long_):
        paths[n] = tmp_path / f"ks-{n}.mcap"
        record(model, paths[n], steps=n, seed=4)
    p_short, n1 = _peak(paths[short], paths[1000])
    p_long, n2 = _peak(paths[long_], paths[1000])
    assert (n1, n2) == (short, long_)
    extra = long_ - short  # samples
    # a single whole-log float64 column would add 8 * extra bytes (16 MB)
    assert p_long - p_short < 8 * extra / 4, (p_short, p_long)
    assert p_long < 300 * 2**20  # the old in-memory audit needed ~760 bytes a sample
