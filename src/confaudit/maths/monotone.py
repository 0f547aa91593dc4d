"""Learning a monotone boolean function: its minimal true and maximal false sets.

A function ``f`` on the subsets of ``{0, ..., n-1}`` (sets held as ``int`` bit masks) is
*monotone* when ``X ⊆ Y`` and ``f(X)`` imply ``f(Y)``. It is known completely by the
family ``T`` of its minimal true sets, or equally by the family ``F`` of its maximal
false sets, and the two are dual: ``T`` is the family of minimal transversals (hitting
sets) of the complements of ``F``,

    ``T = Tr({∁B : B ∈ F})``,

(Gunopulos, Khardon, Mannila, Toivonen, "Data mining, hypergraph transversals, and
machine learning", PODS 1997, Theorem 7; Fredman and Khachiyan, J. Algorithms 21, 1996,
for the duality test). :func:`learn_monotone` is their *Dualize and Advance*: keep the
minimal transversals ``Tr`` of the complements of the maximal false sets found so far
(Berge's incremental algorithm); a transversal containing no minimal true set found so
far is a set whose value nothing found decides. Evaluate it; if true, shrink it one
element at a time to a minimal true set; if false, grow it to a maximal false set (and
add its complement to the hypergraph). When every transversal contains a minimal true
set found, the two families are dual and the function is known. The cost is
``O(n (|T| + |F|))`` evaluations, output-sensitive rather than ``2^n``; the transversal
bookkeeping is Berge's, worst-case super-polynomial but cheap for families of hundreds.

An ``f`` that is monotone only up to rounding (a value marginal at a threshold) cannot
break the search: a candidate is decided without evaluating it when a set already found
decides it by monotonicity, a new minimal true set drops the found ones that contain
it, and each round adds a set no earlier one covers, so the search ends, on two dual
families (the answer of a monotone function agreeing with ``f`` on every evaluated set
but the :attr:`MonotoneResult.conflicts`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass


@dataclass(frozen=True)
class MonotoneResult:
    """The two dual families of a monotone function, and what it took to find them.

    Attributes
    ----------
    minimal_true
        The minimal true sets (bit masks), in the order found.
    maximal_false
        The maximal false sets (bit masks), in the order found.
    evaluated
        Every set evaluated, with its value.
    conflicts
        Evaluated sets whose value disagrees with the two families (0 for a monotone
        ``f``).
    """

    minimal_true: tuple[int, ...]
    maximal_false: tuple[int, ...]
    evaluated: dict[int, bool]
    conflicts: int


def bits(x: int) -> Iterator[int]:
    """The elements of the set ``x``, ascending."""
    i = 0
    while x:
        if x & 1:
            yield i
        x >>= 1
        i += 1


def _subset(a: int, b: int) -> bool:
    return a & ~b == 0


def add_edge(transversals: list[int], edge: int) -> list[int]:
    """Berge's step: the minimal transversals of a hypergraph with ``edge`` added.

    A minimal transversal that meets ``edge`` stays; one that misses it is extended by
    each element of ``edge``, kept when no staying transversal is inside it (another
    extension never is: it would have to contain that element and miss ``edge``).
    """
    meets = [t for t in transversals if t & edge]
    misses = [t for t in transversals if not t & edge]
    out = list(meets)
    for t in misses:
        for e in bits(edge):
            c = t | (1 << e)
            if not any(_subset(s, c) for s in meets):
                out.append(c)
    return out


def learn_monotone(n: int, f: Callable[[int], bool]) -> MonotoneResult:
    """The minimal true and maximal false sets of ``f`` on subsets of ``range(n)``.

    Dualize and Advance (module docstring). ``f`` is called at most once per set; the
    whole set and the empty set are evaluated first (the trivial answers cost two calls).
    """
    full = (1 << n) - 1
    seen: dict[int, bool] = {}

    def value(x: int) -> bool:
        if x not in seen:
            seen[x] = bool(f(x))
        return seen[x]

    minimal_true: list[int] = []
    maximal_false: list[int] = []
    if not value(full):
        return MonotoneResult((), (full,), seen, _conflicts(seen, []))
    if value(0):
        return MonotoneResult((0,), (), seen, _conflicts(seen, [0]))

    def known_false(x: int) -> bool:
        return any(_subset(x, b) for b in maximal_false)

    def known_true(x: int) -> bool:
        return any(_subset(a, x) for a in minimal_true)

    def shrink(x: int) -> int:
        for e in bits(x):
            y = x & ~(1 << e)
            if not known_false(y) and value(y):
                x = y
        return x

    def grow(x: int) -> int:
        for e in bits(full & ~x):
            y = x | (1 << e)
            if not known_true(y) and not value(y):
                x = y
        return x

    transversals = [0]  # of the empty hypergraph: the empty set
    while True:
        cand = next((t for t in transversals if not known_true(t)), None)
        if cand is None:
            break
        if value(cand):
            a = shrink(cand)
            minimal_true = [t for t in minimal_true if not _subset(a, t)] + [a]
        else:
            b = grow(cand)
            maximal_false = [t for t in maximal_false if not _subset(t, b)] + [b]
            transversals = add_edge(transversals, full & ~b)
    return MonotoneResult(
        tuple(minimal_true),
        tuple(maximal_false),
        seen,
        _conflicts(seen, minimal_true),
    )


def _conflicts(seen: dict[int, bool], true: list[int]) -> int:
    """Evaluated sets whose value is not 'contains a minimal true set'."""
    bad = 0
    for x, v in seen.items():
        if v != any(_subset(a, x) for a in true):
            bad += 1
    return bad
