"""The streaming audit holds no whole-log array: its memory does not grow with the log.

Two logs whose lengths differ by two million samples (both a whole number of the
decimator's buckets, so that every fixed-size buffer is the same) are audited in a child
process each, as ``confaudit audit`` audits them (the segments where ``u`` holds still
looked for in the same pass, :func:`confaudit.workflows.segments.audit_segments`), with :mod:`tracemalloc` tracking every allocation (numpy's array buffers
included). One float per sample more would be 16 MB more at the peak; the peaks must
agree within a few MB (the per-chunk index of the walk grows by a few hundred bytes per
chunk). The in-memory audit of the longer log, for scale, peaks beyond a gigabyte.

The pipeline between the walk and the estimators holds a fixed number of chunks and
blocks, but how many of them are alive at the moment of the peak depends on how the
threads happen to run (up to 5 MB more or less from run to run, and a longer log has
more chances of a full pipeline). The growth is therefore measured with the pipeline at
its shallowest (two chunks ahead, one block queued), where the peaks of the two logs
differ by 1.1 MB in most runs and by about one batch of rows (3.4 MB) more in a few
(3 of some 50 runs measured): each peak is the lower of two runs, and the bound is a
third of a whole-log column. The peak at the shipped depths is bounded separately.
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
import confaudit.logs.salvage, confaudit.logs.stream
if sys.argv[3] == "shallow":
    assert confaudit.logs.salvage.AHEAD > 2 and confaudit.logs.stream._QUEUE > 1
    confaudit.logs.salvage.AHEAD = 2
    confaudit.logs.stream._QUEUE = 1
from confaudit.workflows.segments import audit_segments
audit_segments(sys.argv[2])  # numba caches, imports: not part of the measure
tracemalloc.start()
result = audit_segments(sys.argv[1])
assert result.segments is None  # nothing excluded: the one streaming pass
_, peak = tracemalloc.get_traced_memory()
print(json.dumps({"peak": peak, "samples": result.log.samples}))
"""


def _peak(log: Path, small: Path, pipeline: str = "shallow") -> tuple[int, int]:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(log), str(small), pipeline],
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
    p_short, n1 = min(_peak(paths[short], paths[1000]) for _ in range(2))
    p_long, n2 = min(_peak(paths[long_], paths[1000]) for _ in range(2))
    assert (n1, n2) == (short, long_)
    extra = long_ - short  # samples
    # a single whole-log float64 column would add 8 * extra bytes (16.8 MB)
    assert p_long - p_short < 8 * extra / 3, (p_short, p_long)
    p_shipped, _ = _peak(paths[long_], paths[1000], "shipped")
    assert p_shipped < 300 * 2**20  # the old in-memory audit needed ~760 bytes a sample
