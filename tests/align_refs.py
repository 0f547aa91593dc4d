"""Independent references for channels at different rates: plain Python loops over the
grid points and the messages, written from the rule as docs/log-layout.md states it
("Channels at different rates"), not from :mod:`confaudit.logs.grid`."""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Sequence

DROPOUT = 1.5  # the stated dropout factor
REGULAR = 0.9  # the stated fraction of intervals that the regular interval bounds


def period(times: Sequence[int]) -> float | None:
    """The median positive interval between consecutive (sorted) times."""
    t = sorted(times)
    steps = [b - a for a, b in itertools.pairwise(t) if b > a]
    return float(statistics.median(steps)) if steps else None


def longest_normal(times: Sequence[int]) -> float:
    """The longest interval that is no dropout: 1.5 times the smallest interval that at
    least nine tenths of the intervals do not exceed (at least the median)."""
    steps = sorted(b - a for a, b in itertools.pairwise(sorted(times)) if b > a)
    if not steps:
        return math.inf
    regular = next(s for s in steps if sum(1 for x in steps if x <= s) >= REGULAR * len(steps))
    return DROPOUT * max(regular, statistics.median(steps))


def rate_stats(times: Sequence[int]) -> dict[str, float | int | None]:
    """Period, rate, jitter (rms and max of the normal intervals about the period, s),
    dropouts and the messages they lack."""
    t = sorted(times)
    p = period(t)
    assert p is not None
    limit = longest_normal(t)
    steps = [b - a for a, b in itertools.pairwise(t) if b > a]
    normal = [s - p for s in steps if s <= limit]
    gaps = [s for s in steps if s > limit]
    mean = sum(s for s in steps if s <= limit) / len(normal)
    return {
        "period_s": p / 1e9,
        "rate_hz": 1e9 / p,
        "jitter_rms_s": math.sqrt(sum(d * d for d in normal) / len(normal)) / 1e9,
        "jitter_max_s": max(abs(d) for d in normal) / 1e9,
        "dropouts": len(gaps),
        "dropout_messages": sum(max(round(s / mean) - 1, 1) for s in gaps),
    }


def _k(t: int, t0: int, ts_ns: float) -> int:
    return round((t - t0) / ts_ns)


def hold(times: Sequence[int], t0: int, ts_ns: float, samples: int) -> list[int]:
    """Per grid point the index of the message held there (-1: none)."""
    p = period(times) or ts_ns
    limit = longest_normal(times)
    order = sorted(range(len(times)), key=lambda i: (times[i], i))
    order = [i for i in order if 0 <= _k(times[i], t0, ts_ns) < samples]
    out = []
    for k in range(samples):
        latest = None
        for pos, i in enumerate(order):
            if _k(times[i], t0, ts_ns) <= k:
                latest = pos
        if latest is None:
            out.append(-1)
            continue
        i = order[latest]
        ki = _k(times[i], t0, ts_ns)
        nxt = order[latest + 1] if latest + 1 < len(order) else None
        normal = nxt is not None and times[nxt] - times[i] <= limit
        out.append(i if ki == k or normal or (k - ki) * ts_ns < p else -1)
    return out


def nearest(times: Sequence[int], t0: int, ts_ns: float, samples: int) -> list[int]:
    """Per grid point the index of the nearest message (-1: none within the rule)."""
    p = period(times) or ts_ns
    limit = longest_normal(times)
    inside = [i for i in range(len(times)) if 0 <= _k(times[i], t0, ts_ns) < samples]
    out = []
    for k in range(samples):
        g = t0 + k * ts_ns
        best = min(inside, key=lambda i: (abs(times[i] - g), times[i] > g, times[i], i))
        dist = abs(times[best] - g)
        before = [times[i] for i in inside if times[i] < g]
        after = [times[i] for i in inside if times[i] >= g]
        inner = bool(before and after) and min(after) - max(before) <= limit
        ok = _k(times[best], t0, ts_ns) == k or dist <= ts_ns / 2 or inner or dist < p / 2
        out.append(best if ok else -1)
    return out
