"""Exact sums against :func:`math.fsum` (Shewchuk's correctly rounded sum), in pieces."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit import _exactsum as es

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=300, deadline=None)
@given(st.lists(finite, max_size=60))
def test_equals_fsum(values: list[float]) -> None:
    try:
        want = math.fsum(values)
    except OverflowError:  # fsum's intermediate overflow: the exact sum is then huge
        return
    assert es.exact_sum(values) == want or (math.isinf(want) and want == es.exact_sum(values))


@settings(max_examples=100, deadline=None)
@given(st.lists(finite, min_size=1, max_size=80), st.lists(st.integers(0, 80), max_size=5))
def test_any_split_and_order_gives_the_same_sum(values: list[float], cuts: list[int]) -> None:
    whole = es.exact_sum(values)
    edges = sorted({0, len(values), *(c for c in cuts if c < len(values))})
    parts = [es.new_sum() for _ in edges[:-1]]
    for acc, a, b in zip(parts, edges[:-1], edges[1:], strict=True):
        es.add_array(acc, np.array(values[a:b]))
    total = es.new_sum()
    for acc in reversed(parts):
        es.merge(total, acc)
    got = es.value(total)
    assert got == whole or (math.isnan(got) and math.isnan(whole))


def test_many_additions_carry_correctly() -> None:
    """The largest doubles added and taken away again leave the small ones exact."""
    acc = es.new_sum()
    big = np.full(3000, np.finfo(np.float64).max)
    for _ in range(4):
        es.add_array(acc, big)
        es.add_array(acc, -big)
    es.add_array(acc, np.array([1.5, 5e-324]))
    assert es.value(acc) == 1.5


def test_special_values() -> None:
    assert es.exact_sum([]) == 0.0
    assert es.exact_sum([np.inf, 1.0]) == np.inf
    assert es.exact_sum([-np.inf, 1.0]) == -np.inf
    assert math.isnan(es.exact_sum([np.inf, -np.inf]))
    assert math.isnan(es.exact_sum([1.0, np.nan]))
    assert es.exact_sum([1e308, 1e308, -1e308]) == 1e308  # no intermediate overflow
    assert es.exact_sum([1e308, 1e308]) == np.inf
    tiny = np.array([5e-324, 5e-324, -1e-320])
    assert es.exact_sum(tiny) == math.fsum(tiny)


def test_a_long_random_sum() -> None:
    rng = np.random.default_rng(3)
    x = rng.standard_normal(200_000) * 10.0 ** rng.integers(-200, 200, 200_000)
    assert es.exact_sum(x) == math.fsum(x)
