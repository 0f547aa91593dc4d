"""Exact sums of doubles, in pieces and in any order: the audit's statistics, block by block.

A floating-point sum depends on the order of its additions, so a mean taken over a whole
log and the same mean taken block by block differ in the last bits, and numpy's
pairwise summation (or BLAS's blocked dot product) depends on the array length, the
machine and the thread count as well. The audit's numbers are sums instead taken
*exactly*: every double is a multiple of ``2**-1074``, so a sum of doubles is an integer
times ``2**-1074``, accumulated here without rounding in a fixed-point register of
:data:`LIMBS` signed 64-bit limbs of 32 bits each (a "long accumulator", Kulisch; the
carries are propagated every :data:`_NORMALISE` additions so that no limb overflows).
The result is rounded once, correctly (Python's integer division rounds to nearest), so
it is the same for any split of the data into blocks and any order of the blocks, and
it equals :func:`math.fsum` (tested). A NaN, or infinities of both signs, give NaN; an
infinity gives that infinity.

:class:`ExactSum` is the accumulator (a small ``int64`` array the numba kernels add into
with :func:`add`); :func:`exact_sum` sums an array at once.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from confaudit._jit import kernel

I64Array = npt.NDArray[np.int64]
F64Array = npt.NDArray[np.float64]

#: Limbs of the register: 2046 binary exponents / 32 bits, and 3 for the carries out.
LIMBS = 68
#: Slots after the limbs: additions since the carries were propagated, +inf, -inf, NaN.
_COUNT, _PINF, _NINF, _NAN = LIMBS, LIMBS + 1, LIMBS + 2, LIMBS + 3
SIZE = LIMBS + 4
#: Each addition changes a limb by less than 2**32: propagate before 2**31 of them.
_NORMALISE = 1 << 30
_MASK = (1 << 32) - 1


def new_sum() -> I64Array:
    """A zero accumulator."""
    return np.zeros(SIZE, np.int64)


@kernel()
def normalise(acc: I64Array) -> None:  # pragma: no cover - compiled; tested against fsum
    """Propagate the carries: every limb but the last back into ``[0, 2**32)``."""
    carry = np.int64(0)
    for i in range(LIMBS - 1):
        v = acc[i] + carry
        carry = v >> 32  # arithmetic shift: floor division, also for negative v
        acc[i] = v & _MASK
    acc[LIMBS - 1] += carry
    acc[_COUNT] = 0


@kernel()
def add(acc: I64Array, x: float) -> None:  # pragma: no cover - compiled; tested against fsum
    """``acc += x`` exactly."""
    bits = np.float64(x).view(np.uint64)
    e = np.int64((bits >> np.uint64(52)) & np.uint64(0x7FF))
    if e == 0x7FF:
        if (bits & np.uint64(0xFFFFFFFFFFFFF)) != 0:
            acc[_NAN] += 1
        elif bits >> np.uint64(63):
            acc[_NINF] += 1
        else:
            acc[_PINF] += 1
        return
    mant = np.int64(bits & np.uint64(0xFFFFFFFFFFFFF))
    if e == 0:
        e = np.int64(1)  # subnormal: no implicit bit, the exponent of the smallest normal
    else:
        mant |= np.int64(1) << 52
    if mant == 0:
        return
    s = e - 1  # x = mant * 2**(s - 1074)
    i = s >> 5
    o = s & 31
    lo = (mant & _MASK) << o  # < 2**63
    hi = (mant >> 32) << o  # < 2**52
    if bits >> np.uint64(63):
        acc[i] -= lo & _MASK
        acc[i + 1] -= (lo >> 32) + (hi & _MASK)
        acc[i + 2] -= hi >> 32
    else:
        acc[i] += lo & _MASK
        acc[i + 1] += (lo >> 32) + (hi & _MASK)
        acc[i + 2] += hi >> 32
    acc[_COUNT] += 1
    if acc[_COUNT] >= _NORMALISE:
        normalise(acc)


@kernel()
def add_array(acc: I64Array, values: F64Array) -> None:  # pragma: no cover - compiled
    """``acc += sum(values)`` exactly (any shape)."""
    for x in values.ravel():
        add(acc, x)


@add_array.twin
def _add_array_twin(acc: I64Array, values: F64Array) -> None:
    """:func:`add_array` on whole arrays: each double's three limb parts as :func:`add`
    forms them, added into the limbs with ``np.add.at`` (integers: exact in any order), the
    carries propagated where the one-by-one additions would have propagated them, so
    that ``acc`` ends with the same bits."""
    bits = np.ascontiguousarray(values, dtype=np.float64).ravel().view(np.uint64)
    e = ((bits >> np.uint64(52)) & np.uint64(0x7FF)).astype(np.int64)
    frac = (bits & np.uint64(0xFFFFFFFFFFFFF)).astype(np.int64)
    neg = (bits >> np.uint64(63)) != 0
    special = e == 0x7FF
    if special.any():
        acc[_NAN] += int(np.count_nonzero(special & (frac != 0)))
        acc[_NINF] += int(np.count_nonzero(special & (frac == 0) & neg))
        acc[_PINF] += int(np.count_nonzero(special & (frac == 0) & ~neg))
    mant = np.where(e == 0, frac, frac | (np.int64(1) << 52))
    keep = ~special & (mant != 0)
    mant, e, neg = mant[keep], np.maximum(e[keep], 1), neg[keep]
    s = e - 1
    i = s >> 5
    o = s & 31
    lo = (mant & _MASK) << o
    hi = (mant >> 32) << o
    sign = np.where(neg, np.int64(-1), np.int64(1))
    parts = (
        (i, (lo & _MASK) * sign),
        (i + 1, ((lo >> 32) + (hi & _MASK)) * sign),
        (i + 2, (hi >> 32) * sign),
    )
    done = 0
    while done < mant.shape[0]:
        # as many as :func:`add` makes before its next propagation of the carries
        take = min(mant.shape[0] - done, _NORMALISE - int(acc[_COUNT]))
        for limb, part in parts:
            np.add.at(acc, limb[done : done + take], part[done : done + take])
        acc[_COUNT] += take
        done += take
        if acc[_COUNT] >= _NORMALISE:
            normalise(acc)


@kernel()
def merge(acc: I64Array, other: I64Array) -> None:  # pragma: no cover - compiled
    """``acc += other`` (both accumulators)."""
    normalise(acc)
    normalise(other)
    for i in range(LIMBS):
        acc[i] += other[i]
    acc[_PINF] += other[_PINF]
    acc[_NINF] += other[_NINF]
    acc[_NAN] += other[_NAN]
    normalise(acc)


def value(acc: I64Array) -> float:
    """The sum, rounded once to the nearest double (see module docstring)."""
    if acc[_NAN] or (acc[_PINF] and acc[_NINF]):
        return float("nan")
    if acc[_PINF]:
        return float("inf")
    if acc[_NINF]:
        return float("-inf")
    total = 0
    for i in range(LIMBS - 1, -1, -1):
        total = (total << 32) + int(acc[i])
    try:
        return total / (1 << 1074)  # correctly rounded int / int
    except OverflowError:
        return float("inf") if total > 0 else float("-inf")


def exact_sum(values: npt.ArrayLike) -> float:
    """The correctly rounded sum of ``values`` (any order gives this)."""
    acc = new_sum()
    add_array(acc, np.ascontiguousarray(values, dtype=np.float64))
    return value(acc)
