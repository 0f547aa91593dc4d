"""Decimated traces against plain loops over the whole series, for any cut into blocks."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit.maths.decimate import HEAD, Decimator, linear_edges, log_edges, row_norm

_values = st.sampled_from([0.0, -0.0, 1.0, 2.5, -3.0, np.nan, np.inf, -np.inf])


def _decimate(a: np.ndarray, edges: np.ndarray, cuts: list[int], changes: int) -> object:
    d = Decimator(a.shape[1], edges, changes=changes)
    bounds = sorted({0, a.shape[0], *(c for c in cuts if 0 < c < a.shape[0])})
    for lo, hi in itertools.pairwise(bounds):
        d.add(a[lo:hi], lo)
    return d.result()


def _runs_kept(a: np.ndarray) -> np.ndarray:
    """First and last row of every run of identical rows (bitwise; non-finite rows alike)."""
    n = a.shape[0]
    finite = np.isfinite(a).all(axis=1)
    bits = a.view(np.int64)

    def same(i: int, j: int) -> bool:
        if finite[i] != finite[j]:
            return False
        return (not finite[i]) or bool(np.array_equal(bits[i], bits[j]))

    return np.array(
        [i for i in range(n) if i in (0, n - 1) or not (same(i, i - 1) and same(i, i + 1))]
    )


@settings(max_examples=120, deadline=None)
@given(
    m=st.integers(1, 3),
    n=st.integers(1, 300),
    buckets=st.integers(1, 40),
    cuts=st.lists(st.integers(1, 299), max_size=6),
    data=st.data(),
)
def test_buckets_are_plain_loops(m: int, n: int, buckets: int, cuts: list[int], data) -> None:
    rows = data.draw(st.lists(st.lists(_values, min_size=m, max_size=m), min_size=n, max_size=n))
    a = np.array(rows, dtype=np.float64)
    edges = linear_edges(n, buckets)
    d = _decimate(a, edges, cuts, changes=4 * n + 4)
    assert edges[0] == 0 and edges[-1] == n and np.all(np.diff(edges) > 0)
    assert edges.size - 1 <= buckets
    for b in range(edges.size - 1):
        seg = a[edges[b] : edges[b + 1]]
        np.testing.assert_array_equal(d.first[b], seg[0])
        np.testing.assert_array_equal(d.last[b], seg[-1])
        assert d.nonfinite[b] == int((~np.isfinite(seg).all(axis=1)).sum())
        for j in range(m):
            col = seg[:, j]
            known = col[~np.isnan(col)]
            if known.size:
                assert d.lo[b, j] == known.min() and d.hi[b, j] == known.max()
            else:
                assert np.isnan(d.lo[b, j]) and np.isnan(d.hi[b, j])
            fin = col[np.isfinite(col)]
            if fin.size:
                total = 0.0
                for v in fin:  # the kernel's order: left to right
                    total += v
                assert d.mean[b, j] == total / fin.size
            else:
                assert np.isnan(d.mean[b, j])
    np.testing.assert_array_equal(d.head, a[: min(n, HEAD)])
    kept = _runs_kept(a)
    np.testing.assert_array_equal(d.change_k, kept)
    np.testing.assert_array_equal(d.change_rows, a[kept])


def test_too_many_changes_are_dropped_and_blocks_do_not_matter() -> None:
    rng = np.random.default_rng(5)
    a = rng.standard_normal((5000, 2))
    a[1000:3000] = 1.0
    edges = linear_edges(a.shape[0], 64)
    whole = _decimate(a, edges, [], changes=100)
    assert whole.change_k is None
    parts = _decimate(a, edges, [1, 17, 999, 1000, 1001, 2999, 4000], changes=100)
    for field in ("lo", "hi", "mean", "first", "last", "nonfinite", "head"):
        np.testing.assert_array_equal(getattr(whole, field), getattr(parts, field), field)
    sparse = np.zeros((5000, 1))
    sparse[2500:] = 3.0
    d = _decimate(sparse, edges, [2500], changes=100)
    np.testing.assert_array_equal(d.change_k, [0, 2499, 2500, 4999])


def test_edges() -> None:
    e = linear_edges(10**6, 1 << 15)
    assert e.size - 1 <= 1 << 15 and e[-1] == 10**6 and np.diff(e).max() == 31
    np.testing.assert_array_equal(linear_edges(5, 10), np.arange(6))
    e = log_edges(10**6, 1000)
    assert e[0] == 0 and e[-1] == 10**6 and np.all(np.diff(e[:21]) == 1)
    assert e.size <= 1000 + 22 and np.all(np.diff(e) > 0)


def test_row_norm_against_numpy_and_hypot() -> None:
    rng = np.random.default_rng(3)
    a = rng.standard_normal((50, 3))
    np.testing.assert_allclose(row_norm(a), np.linalg.norm(a, axis=1), rtol=1e-15)
    big = np.array([[3e200, 4e200, 0.0], [np.inf, np.nan, 1.0], [1.0, np.nan, 2.0]])
    out = row_norm(big)
    assert abs(out[0] - 5e200) <= 1e-15 * 5e200
    assert np.isnan(out[1]) and np.isnan(out[2])  # unknown entries: unknown norm
