"""The block-wise scan of ``u`` finds the segments :func:`find_segments` finds in the arrays.

Logs of several kinds of run (held at a detected extreme, held at a value, pinned at a
model limit, NaN gaps, runs across block edges, a scale that grows late in the log) are
scanned in blocks of random sizes; the segmentation must equal that of the whole arrays,
or the scan must say it cannot tell (``None``), never differ.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from confaudit.maths.segments import SegmentScan, find_segments


def _blocks(rng: np.random.Generator, n: int) -> list[tuple[int, int]]:
    cuts = np.sort(rng.choice(np.arange(1, n), size=rng.integers(0, 12), replace=False))
    edges = [0, *cuts.tolist(), n]
    return list(pairwise(edges))


def _log(rng: np.random.Generator, n: int, n_u: int) -> np.ndarray:
    u = rng.normal(size=(n, n_u))
    for _ in range(rng.integers(0, 6)):
        j = int(rng.integers(n_u))
        a = int(rng.integers(n - 10))
        b = min(n, a + int(rng.integers(5, 80)))
        what = rng.integers(4)
        if what == 0:
            u[a:b, j] = u[:, j].max() + 1.0  # a detected limit
        elif what == 1:
            u[a:b, j] = rng.normal()  # held, not an extreme
        elif what == 2:
            u[a:b, j] = 2.5  # at the model's upper limit below
        else:
            u[a : a + 2, j] = np.nan
    return u


def _scan(u: np.ndarray, blocks: list[tuple[int, int]], **limits: object) -> SegmentScan:
    scan = SegmentScan(u.shape[1], **limits)  # type: ignore[arg-type]
    for a, b in blocks:
        scan.add(u[a:b])
    return scan


@pytest.mark.parametrize("seed", range(40))
def test_the_scan_in_blocks_equals_the_arrays(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 700))
    u = _log(rng, n, int(rng.integers(1, 4)))
    blocks = _blocks(rng, n)
    active = np.ones(n, dtype=bool)
    if seed % 3 == 0:
        a = int(rng.integers(n - 5))
        active[a : a + int(rng.integers(1, 60))] = False
    inactive = [(int(k), int(k) + 1) for k in np.flatnonzero(~active)]  # runs of one
    for limits in ({}, {"upper": np.full(u.shape[1], 2.5), "lower": np.full(u.shape[1], -4.0)}):
        ref = find_segments(n, u, active, min_active=0.3, **limits)  # type: ignore[arg-type]
        got = _scan(u, blocks, **limits).result(inactive, min_active=0.3)
        assert got == ref, (seed, limits)


def test_a_scale_that_grows_late_is_not_misjudged() -> None:
    # a ramp of steps 2e-9: not held at the early tolerance (1e-9), held at the whole
    # log's (1e-8, once |u| reaches 10); the scan must not answer otherwise
    n = 400
    u = 0.5 + np.linspace(0.0, 2e-9 * (n - 1), n).reshape(-1, 1)
    u[-2:, 0] = -10.0, 10.0
    ref = find_segments(n, u)
    assert [(e.kind, e.start, e.stop) for e in ref.excluded] == [("constant", 0, n - 2)]
    assert _scan(u, [(0, 100), (100, n)]).result() is None
    assert _scan(u, [(0, n)]).result() == ref  # one block: the whole log's tolerance
    # near a model limit that the early tolerance does not reach
    v = np.random.default_rng(1).uniform(-1.0, 1.0, size=(n, 1))
    v[50, 0] = 2.0 - 5e-9
    v[-1, 0] = -10.0
    ref = find_segments(n, v, upper=[2.0])
    assert [e.kind for e in ref.excluded] == ["saturated"]
    assert _scan(v, [(0, 200), (200, n)], upper=[2.0]).result() is None
    assert _scan(v, [(0, n)], upper=[2.0]).result() == ref


def test_nothing_held_nothing_excluded() -> None:
    rng = np.random.default_rng(5)
    u = rng.normal(size=(5000, 2))
    got = _scan(u, [(0, 1234), (1234, 5000)]).result()
    assert got is not None and got.whole_log and got.audited == (0, 5000)
    assert got == find_segments(5000, u)
