"""numba kernel of the streaming reader: a block's fixed-layout messages decoded and placed.

For a block whose messages on the chosen topics all have the fixed layouts of
:mod:`.fastpath` (protobuf ``tag varint(8n) doubles``, little-endian CDR
``Float64MultiArray`` with no layout dims) and the widths already seen,
:func:`place_block` does in one pass what :class:`.streamdecode.BlockDecoder` and
:meth:`.streamgrid.RowAssembler.add` do in several: it copies each payload's doubles into
its topic's pending row ``k = rint((t - t0) / ts_ns) - base``, keeping the first message
per grid point and counting the others, the messages off the grid or outside it, and the
spacing of the first measurement topic's log times. It first checks the whole block and
changes nothing when the block needs the general path (:data:`SLOW`: another layout,
another width, a topic whose width is not known yet) or cannot be read in order
(:data:`BACK`, :data:`LATE`), or when rows must first be handed on (:data:`EMIT`).
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from confaudit import _exactsum as es
from confaudit.logs.fastpath import _u32

I64Array = npt.NDArray[np.int64]
U8Array = npt.NDArray[np.uint8]
F64Array = npt.NDArray[np.float64]
B8Array = npt.NDArray[np.bool_]

OK, SLOW, BACK, LATE, EMIT = range(5)
#: Columns of the per-topic state: messages decoded, duplicates, outside the grid, off
#: the grid, first and last log time, last grid point kept, furthest grid point filled,
#: whether a log time was seen.
MESSAGES, DUPLICATES, OUTSIDE, OFF_GRID, FIRST_TIME, LAST_TIME, LAST_K, FRONTIER, SEEN = range(9)
STATE_COLUMNS = 9
#: Layouts.
PROTOBUF, CDR = 0, 1
#: Distinct spacings of the first measurement topic counted exactly.
SPACINGS = 1 << 12


@numba.njit(cache=True, nogil=True)
def _layout(buf: U8Array, p: int, m: int, kind: int, tag: int) -> tuple[int, int]:
    """``(start of the doubles, n)`` of one payload, or ``(-1, -1)`` if it deviates."""
    if kind == PROTOBUF:
        if m == 0:
            return p, 0
        if buf[p] != tag:
            return -1, -1
        size = np.int64(0)
        shift = 0
        q = p + 1
        end = p + m
        done = False
        while q < end and shift < 35:
            b = np.int64(buf[q])
            size |= (b & 0x7F) << shift
            q += 1
            shift += 7
            if b < 0x80:
                done = True
                break
        if not done or size % 8 != 0 or q + size != end:
            return -1, -1
        return q, int(size // 8)
    if m < 16 or buf[p] != 0 or buf[p + 1] != 1:
        return -1, -1
    if _u32(buf, p + 4) != 0:
        return -1, -1
    n = _u32(buf, p + 12)
    if n == 0:
        return p + 16, 0
    if m < 20 + 8 * n:
        return -1, -1
    return p + 20, n


@numba.njit(cache=True, nogil=True, inline="always")
def _f64(buf: U8Array, p: int) -> float:  # pragma: no cover - compiled
    """The little-endian double at ``buf[p]`` (any alignment)."""
    acc = np.uint64(0)
    for b in range(8):
        acc |= np.uint64(buf[p + b]) << np.uint64(8 * b)
    return np.uint64(acc).view(np.float64)


#: Slots of the spacing state: distinct spacings kept, overflow, whether a time was seen,
#: the slot hit last; the bounds ``[lo, hi]`` (ns) of the spacings that agree with the
#: stated sample time (``lo < 0``: none stated), how many spacings fell below and above
#: them, and how many positive spacings there were; the largest spacing, and how many
#: times were seen (the first of them are kept in ``head``: :func:`.grid.phase_t0`).
SP_DISTINCT, SP_OVERFLOW, SP_SEEN, SP_HIT, SP_LO, SP_HI, SP_BELOW, SP_ABOVE, SP_TOTAL = range(9)
SP_MAX, SP_N = 9, 10
SP_STATE = 11


@numba.njit(cache=True, nogil=True)
def spacing_add(
    t: int, prev: I64Array, values: I64Array, counts: I64Array, state: I64Array, head: I64Array
) -> None:  # pragma: no cover - compiled
    """Count the spacing ``t - prev[0]`` (if positive), exactly while few are distinct,
    and against the stated sample time's bounds, and keep ``t`` in ``head`` while it is
    among the first (the slots above)."""
    if state[SP_N] < head.shape[0]:
        head[state[SP_N]] = t
    state[SP_N] += 1
    if state[SP_SEEN]:
        d = t - prev[0]
        if d > 0:
            state[SP_TOTAL] += 1
            if d > state[SP_MAX]:
                state[SP_MAX] = d
            if state[SP_LO] >= 0:
                if d < state[SP_LO]:
                    state[SP_BELOW] += 1
                elif d > state[SP_HI]:
                    state[SP_ABOVE] += 1
            if state[SP_OVERFLOW] == 0:
                found = False
                h = state[SP_HIT]
                if h < state[SP_DISTINCT] and values[h] == d:
                    counts[h] += 1
                    found = True
                else:
                    for i in range(state[SP_DISTINCT]):
                        if values[i] == d:
                            counts[i] += 1
                            state[SP_HIT] = i
                            found = True
                            break
                if not found:
                    if state[SP_DISTINCT] >= values.shape[0]:
                        state[SP_OVERFLOW] = 1
                    else:
                        values[state[SP_DISTINCT]] = d
                        counts[state[SP_DISTINCT]] = 1
                        state[SP_HIT] = state[SP_DISTINCT]
                        state[SP_DISTINCT] += 1
    prev[0] = t
    state[SP_SEEN] = 1


@numba.njit(cache=True, nogil=True)
def place_block(
    buf: U8Array,
    chan: I64Array,
    logt: I64Array,
    off: I64Array,
    length: I64Array,
    role_of: I64Array,
    kinds: I64Array,
    tags: I64Array,
    widths: I64Array,
    cols: I64Array,
    t0: int,
    ts_ns: float,
    samples: int,
    base: int,
    cap: int,
    values: F64Array,
    raw: U8Array,
    filled: B8Array,
    bad: B8Array,
    state: I64Array,
    sp_prev: I64Array,
    sp_values: I64Array,
    sp_counts: I64Array,
    sp_state: I64Array,
    sp_head: I64Array,
    n_meas: int,
    jitter_sum: I64Array,
    jitter_max: F64Array,
) -> tuple[int, int]:  # pragma: no cover - compiled; tested against the general path
    """Decode and place the block's messages (module docstring); ``(status, detail)``:
    for :data:`EMIT` the first row that must stay pending. ``role_of[channel]``: the
    topic of a channel (``-1``: not read, ``-2``: read by the general path only); topic
    ``j`` holds columns ``cols[j] .. cols[j] + widths[j] - 1`` of ``values`` (whose bytes
    ``raw`` views) and column ``j`` of ``filled`` and ``bad``; the first ``n_meas`` topics
    are the measurement's, whose placed messages' squared deviations from their grid
    points (seconds) are added to ``jitter_sum`` exactly, the largest to ``jitter_max``."""
    n = chan.shape[0]
    n_roles = widths.shape[0]
    last = np.empty(n_roles, np.int64)
    seen = np.empty(n_roles, np.int64)
    starts = np.empty(n, np.int64)
    ks = np.empty(n, np.int64)
    for j in range(n_roles):
        last[j] = state[j, LAST_TIME]
        seen[j] = state[j, SEEN]
    top = np.int64(-1)
    for i in range(n):
        j = role_of[chan[i]]
        if j == -1:
            continue
        if j < 0:
            return SLOW, 0
        start, w = _layout(buf, off[i], length[i], kinds[j], tags[j])
        if start < 0 or w != widths[j]:
            return SLOW, 0
        starts[i] = start
        t = logt[i]
        if seen[j] and t < last[j]:
            return BACK, j
        last[j] = t
        seen[j] = 1
        k = np.int64(np.rint((t - t0) / ts_ns))
        ks[i] = k
        if 0 <= k < samples and k > state[j, LAST_K]:
            if k < base:
                return LATE, j
            if k > top:
                top = k
    if top - base >= cap:
        return EMIT, int(top - cap + 1)
    for i in range(n):
        j = role_of[chan[i]]
        if j < 0:
            continue
        t = logt[i]
        state[j, MESSAGES] += 1
        if state[j, SEEN] == 0:
            state[j, FIRST_TIME] = t
            state[j, SEEN] = 1
        state[j, LAST_TIME] = t
        k = ks[i]
        residual = (t - t0) - k * ts_ns
        if abs(residual) > ts_ns / 4:
            state[j, OFF_GRID] += 1
        if k < 0 or k >= samples:
            state[j, OUTSIDE] += 1
            continue
        if k == state[j, LAST_K]:
            state[j, DUPLICATES] += 1
            continue
        state[j, LAST_K] = k
        if j < n_meas:
            # the time jitter: a measurement message's deviation from its grid point
            d = residual / 1e9
            es.add(jitter_sum, d * d)
            if abs(d) > jitter_max[0]:
                jitter_max[0] = abs(d)
        row = k - base
        c0 = cols[j]
        p = starts[i]
        nonfinite = False
        for c in range(widths[j]):
            v = _f64(buf, p)
            p += 8
            values[row, c0 + c] = v
            if v - v != 0.0:
                nonfinite = True
        filled[row, j] = True
        bad[row, j] = nonfinite
        if k > state[j, FRONTIER]:
            state[j, FRONTIER] = k
    for i in range(n):
        if role_of[chan[i]] == 0:
            spacing_add(logt[i], sp_prev, sp_values, sp_counts, sp_state, sp_head)
    return OK, 0


@numba.njit(cache=True, nogil=True)
def spacing_times(
    times: I64Array,
    prev: I64Array,
    values: I64Array,
    counts: I64Array,
    state: I64Array,
    head: I64Array,
) -> None:  # pragma: no cover - compiled
    """:func:`spacing_add` for every time of ``times``, in order."""
    for t in times:
        spacing_add(t, prev, values, counts, state, head)
