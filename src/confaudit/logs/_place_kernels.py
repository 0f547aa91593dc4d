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

import numpy as np
import numpy.typing as npt

from confaudit import _exactsum as es
from confaudit._jit import kernel
from confaudit.logs.fastpath import _u32, protobuf_doubles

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


@kernel()
def _layout(buf: U8Array, p: int, m: int, kind: int, tag: int) -> tuple[int, int]:
    """``(start of the doubles, n)`` of one payload, or ``(-1, -1)`` if it deviates."""
    if kind == PROTOBUF:
        if m == 0:
            return p, 0
        return protobuf_doubles(buf, p, m, tag)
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


@kernel(inline="always")
def _f64(buf: U8Array, p: int) -> float:  # pragma: no cover - compiled
    """The little-endian double at ``buf[p]`` (any alignment; ``p >= 0``)."""
    q = np.uint64(p)  # unsigned: no wrap-around branch per byte, so one 8-byte load
    acc = np.uint64(0)
    for b in range(8):
        acc |= np.uint64(buf[q + np.uint64(b)]) << np.uint64(8 * b)
    return np.uint64(acc).view(np.float64)


#: Slots of the spacing state: distinct spacings kept, overflow, whether a time was seen,
#: the slot hit last; the bounds ``[lo, hi]`` (ns) of the spacings that agree with the
#: stated sample time (``lo < 0``: none stated), how many spacings fell below and above
#: them, and how many positive spacings there were; the largest spacing, and how many
#: times were seen (the first of them are kept in ``head``: :func:`.grid.phase_t0`).
SP_DISTINCT, SP_OVERFLOW, SP_SEEN, SP_HIT, SP_LO, SP_HI, SP_BELOW, SP_ABOVE, SP_TOTAL = range(9)
SP_MAX, SP_N = 9, 10
SP_STATE = 11


@kernel()
def spacing_block(
    chan: I64Array,
    logt: I64Array,
    role_of: I64Array,
    prev: I64Array,
    values: I64Array,
    counts: I64Array,
    state: I64Array,
    head: I64Array,
) -> None:  # pragma: no cover - compiled
    """Count the spacings of the log times ``logt[i]`` of topic 0's messages
    (``role_of[chan[i]] == 0``), in order (the slots above): each positive spacing
    ``t - prev[0]`` exactly while few are distinct, against the stated sample time's
    bounds, and the largest; the first times kept in ``head``. The state is held in
    locals over the loop (through the arrays it would be a chain of stores and loads that
    makes the count cost as much as the placement itself)."""
    nn = state[SP_N]
    seen = state[SP_SEEN]
    p = prev[0]
    total = state[SP_TOTAL]
    lo = state[SP_LO]
    hi = state[SP_HI]
    below = state[SP_BELOW]
    above = state[SP_ABOVE]
    mx = state[SP_MAX]
    overflow = state[SP_OVERFLOW]
    hit = state[SP_HIT]
    distinct = state[SP_DISTINCT]
    cap = head.shape[0]
    vcap = values.shape[0]
    for i in range(chan.shape[0]):
        if role_of[chan[i]] != 0:
            continue
        t = logt[i]
        if nn < cap:
            head[nn] = t
        nn += 1
        if seen:
            d = t - p
            if d > 0:
                total += 1
                if lo >= 0:
                    if d < lo:
                        below += 1
                    elif d > hi:
                        above += 1
                if d > mx:
                    mx = d
                if overflow == 0:
                    if hit < distinct and values[hit] == d:
                        counts[hit] += 1
                    else:
                        found = False
                        for k in range(distinct):
                            if values[k] == d:
                                counts[k] += 1
                                hit = k
                                found = True
                                break
                        if not found:
                            if distinct >= vcap:
                                overflow = 1
                            else:
                                values[distinct] = d
                                counts[distinct] = 1
                                hit = distinct
                                distinct += 1
        p = t
        seen = 1
    state[SP_N] = nn
    state[SP_SEEN] = seen
    prev[0] = p
    state[SP_TOTAL] = total
    state[SP_BELOW] = below
    state[SP_ABOVE] = above
    state[SP_MAX] = mx
    state[SP_OVERFLOW] = overflow
    state[SP_HIT] = hit
    state[SP_DISTINCT] = distinct


@kernel()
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
    chan_counts: I64Array,
    n_meas: int,
    jitter_sum: I64Array,
    jitter_max: F64Array,
) -> tuple[int, int]:  # pragma: no cover - compiled; tested against the general path
    """Decode and place the block's messages (module docstring); ``(status, detail)``:
    for :data:`EMIT` the first row that must stay pending. ``role_of[channel]``: the
    topic of a channel (``-1``: not read, ``-2``: read by the general path only, ``-3``: not
    defined, which only the general path accounts for); every message placed is counted
    per channel into ``chan_counts``; topic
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
    # the payload length byte of a protobuf topic's ``tag varint(8 w) doubles`` when
    # 8 w < 128, for the check that decides most payloads without _layout (whose answer
    # it is: start p + 2, width w)
    quick = np.full(n_roles, -1, np.int64)
    for j in range(n_roles):
        last[j] = state[j, LAST_TIME]
        seen[j] = state[j, SEEN]
        if kinds[j] == PROTOBUF and 0 < widths[j] <= 15 and 0 <= tags[j] < 0x80:
            quick[j] = 8 * widths[j]
    top = np.int64(-1)
    for i in range(n):
        j = role_of[chan[i]]
        if j == -1:
            continue
        if j < 0:
            return SLOW, 0
        p = off[i]
        b1 = quick[j]
        if b1 >= 0 and length[i] == b1 + 2 and buf[p] == tags[j] and buf[p + 1] == b1:
            start = p + 2
        else:
            start, w = _layout(buf, p, length[i], kinds[j], tags[j])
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
        chan_counts[chan[i]] += 1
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
    spacing_block(chan, logt, role_of, sp_prev, sp_values, sp_counts, sp_state, sp_head)
    return OK, 0


@kernel()
def spacing_times(
    times: I64Array,
    prev: I64Array,
    values: I64Array,
    counts: I64Array,
    state: I64Array,
    head: I64Array,
) -> None:  # pragma: no cover - compiled
    """:func:`spacing_block` for every time of ``times``, in order (the general path)."""
    every = np.zeros(times.shape[0], np.int64)
    spacing_block(every, times, np.zeros(1, np.int64), prev, values, counts, state, head)


@spacing_block.twin
def _spacing_block_twin(
    chan: I64Array,
    logt: I64Array,
    role_of: I64Array,
    prev: I64Array,
    values: I64Array,
    counts: I64Array,
    state: I64Array,
    head: I64Array,
) -> None:
    """:func:`spacing_block` on Python ints (the spacings are exact integers)."""
    times = logt[role_of[chan] == 0]
    nn = int(state[SP_N])
    cap = head.shape[0]
    if nn < cap:
        first = times[: cap - nn]
        head[nn : nn + first.shape[0]] = first
    state[SP_N] = nn + times.shape[0]
    if not times.shape[0]:
        return
    seen = int(state[SP_SEEN])
    p = int(prev[0])
    total, lo, hi = int(state[SP_TOTAL]), int(state[SP_LO]), int(state[SP_HI])
    below, above, mx = int(state[SP_BELOW]), int(state[SP_ABOVE]), int(state[SP_MAX])
    overflow, hit, distinct = int(state[SP_OVERFLOW]), int(state[SP_HIT]), int(state[SP_DISTINCT])
    vals, cnts = values.tolist(), counts.tolist()
    vcap = len(vals)
    for t in times.tolist():
        if seen:
            d = t - p
            if d > 0:
                total += 1
                if lo >= 0:
                    if d < lo:
                        below += 1
                    elif d > hi:
                        above += 1
                if d > mx:
                    mx = d
                if overflow == 0:
                    if hit < distinct and vals[hit] == d:
                        cnts[hit] += 1
                    else:
                        try:
                            hit = vals.index(d, 0, distinct)
                            cnts[hit] += 1
                        except ValueError:
                            if distinct >= vcap:
                                overflow = 1
                            else:
                                vals[distinct] = d
                                cnts[distinct] = 1
                                hit = distinct
                                distinct += 1
        p = t
        seen = 1
    values[:] = vals
    counts[:] = cnts
    state[SP_SEEN] = seen
    prev[0] = p
    state[SP_TOTAL], state[SP_BELOW], state[SP_ABOVE], state[SP_MAX] = total, below, above, mx
    state[SP_OVERFLOW], state[SP_HIT], state[SP_DISTINCT] = overflow, hit, distinct


@place_block.twin
def _place_block_twin(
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
    chan_counts: I64Array,
    n_meas: int,
    jitter_sum: I64Array,
    jitter_max: F64Array,
) -> tuple[int, int]:
    """:func:`place_block` without numba: the grid points and their residuals by whole-array
    operations (int64 differences, the float64 quotient rounded by ``rint``: the kernel's),
    the checks and the counts on Python ints in message order, the doubles copied by
    gathers, the squared jitters added exactly in order (:func:`.add_array`)."""
    n = chan.shape[0]
    roles = role_of[chan]
    dt = logt - np.int64(t0)
    ks = np.rint(dt / ts_ns).astype(np.int64)
    data = buf.tobytes()
    R, L, O, T, K = roles.tolist(), length.tolist(), off.tolist(), logt.tolist(), ks.tolist()
    W, G = widths.tolist(), tags.tolist()
    S = state.tolist()
    last = [row[LAST_TIME] for row in S]
    seen = [row[SEEN] for row in S]
    quick = [
        8 * w if kinds[j] == PROTOBUF and 0 < w <= 15 and 0 <= G[j] < 0x80 else -1
        for j, w in enumerate(W)
    ]
    starts = [0] * n
    top = -1
    for i in range(n):
        j = R[i]
        if j == -1:
            continue
        if j < 0:
            return SLOW, 0
        p = O[i]
        b1 = quick[j]
        if b1 >= 0 and L[i] == b1 + 2 and data[p] == G[j] and data[p + 1] == b1:
            start = p + 2
        else:
            s0, w = _layout(buf, p, L[i], int(kinds[j]), G[j])
            if s0 < 0 or w != W[j]:
                return SLOW, 0
            start = int(s0)
        starts[i] = start
        t = T[i]
        if seen[j] and t < last[j]:
            return BACK, j
        last[j] = t
        seen[j] = 1
        k = K[i]
        if 0 <= k < samples and k > S[j][LAST_K]:
            if k < base:
                return LATE, j
            if k > top:
                top = k
    if top - base >= cap:
        return EMIT, int(top - cap + 1)
    np.add.at(chan_counts, chan, 1)
    residuals = (dt - ks * ts_ns).tolist()
    quarter = ts_ns / 4
    squares: list[float] = []
    jmax = float(jitter_max[0])
    placed: list[list[tuple[int, int]]] = [[] for _ in W]
    for i in range(n):
        j = R[i]
        if j < 0:
            continue
        t = T[i]
        row = S[j]
        row[MESSAGES] += 1
        if row[SEEN] == 0:
            row[FIRST_TIME] = t
            row[SEEN] = 1
        row[LAST_TIME] = t
        k = K[i]
        residual = residuals[i]
        if abs(residual) > quarter:
            row[OFF_GRID] += 1
        if k < 0 or k >= samples:
            row[OUTSIDE] += 1
            continue
        if k == row[LAST_K]:
            row[DUPLICATES] += 1
            continue
        row[LAST_K] = k
        if j < n_meas:
            d = residual / 1e9
            squares.append(d * d)
            if abs(d) > jmax:
                jmax = abs(d)
        placed[j].append((k - base, starts[i]))
        if k > row[FRONTIER]:
            row[FRONTIER] = k
    state[:] = np.array(S, np.int64).reshape(state.shape)
    es.add_array(jitter_sum, np.array(squares, np.float64))
    jitter_max[0] = jmax
    for j, rows_starts in enumerate(placed):
        if not rows_starts:
            continue
        at = np.array(rows_starts, np.int64)
        rows, begin = at[:, 0], at[:, 1]
        w, c0 = W[j], int(cols[j])
        doubles = (
            buf[begin[:, None] + np.arange(8 * w)].copy().view("<f8").reshape(rows.shape[0], w)
        )
        values[rows, c0 : c0 + w] = doubles
        filled[rows, j] = True
        bad[rows, j] = ~np.isfinite(doubles).all(axis=1)
    spacing_block(chan, logt, role_of, sp_prev, sp_values, sp_counts, sp_state, sp_head)
    return OK, 0
