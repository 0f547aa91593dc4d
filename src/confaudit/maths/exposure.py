"""Exposure of a loop: every tap set, the minimal leaking ones, what to protect.

For ``p`` sensor rows and ``m`` actuator rows there are ``2^(p+m)`` tap sets; each is
judged by :class:`confaudit.maths.attackers.Attackers` (the converged recursion, no
cross-check: that is ``check``'s job for a chosen tap set). Then, with *leaking* meaning
the verdict ``leaks`` or ``leaks-slowly``:

* a **minimal leaking** tap set leaks and no tap set with one channel fewer does;
* a set ``P`` of channels is **enough to protect** when tapping every channel outside
  ``P`` does not leak (more data never hurts the optimal attacker, so then no tap set
  avoiding ``P`` leaks); a **minimal protect** set is enough and no set with one channel
  fewer is.

Both rely on monotonicity (a superset's error is never larger), which is proven for the
exact covariances; :attr:`Exposure.monotonicity_violations` counts the pairs (tap set,
one more channel) whose computed errors disagree with it beyond ``MONOTONE_RTOL``.

Both are found one of two ways (``search``):

* **enumeration** judges every tap set (then every row is in :attr:`Exposure.rows`); it
  is the default up to :data:`ENUMERATE_UP_TO` channels (4,096 tap sets, a few seconds)
  and refused beyond :data:`MAX_CHANNELS` (65,536);
* the **lattice search** judges only the tap sets that :func:`confaudit.maths.monotone.
  learn_monotone` asks about (Dualize and Advance: shrink a leaking set to a minimal one,
  grow a non-leaking one to a maximal one, and propose the next candidate from the
  minimal transversals of the complements of the maximal non-leaking sets found, until
  the two families are dual). Its cost is ``O((p + m)(|minimal leaking| + |minimal
  protect|))`` judgements, not ``2^(p+m)``; :attr:`Exposure.rows` then holds the judged
  tap sets only. It is the default above :data:`ENUMERATE_UP_TO` channels, up to
  :data:`MAX_LATTICE_CHANNELS`.

The predicate searched is *leaks* (``leaks`` or ``leaks-slowly``): the limiting error is
zero, an up-set because the error covariance of the predictor, the filter and the
fixed-lag smoother each only decreases with more data (each conditions on a superset).
The finer distinctions are not searched: ``leaks`` against ``leaks-slowly`` is the
convergence rate read off a finite horizon (and the paper's attacker is judged by its
theorems), and ``partial`` against ``confidential`` is a threshold on the residual
ratio, monotone but not the question asked. A marginal verdict (a limit at the
threshold, rounding in the recursion) cannot make the search fail or give families that
contradict each other: a candidate decided by monotonicity from a set already found is
not judged, and the judged tap sets whose verdict disagrees with the families returned
are counted (:attr:`Exposure.inconsistent_sets`; 0 for enumeration, where the families
are read off the rows by definition).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from confaudit import limits
from confaudit.errors import ModelError
from confaudit.maths.access import DEFAULT_LAG, Access, Estimate
from confaudit.maths.attackers import Attackers
from confaudit.maths.monotone import learn_monotone
from confaudit.maths.theory import TheoryOptions, TheoryResult, Verdict
from confaudit.model.records import Model

#: Most channels (sensor plus actuator rows) whose subsets are all enumerated: the bound
#: of :mod:`confaudit.limits`.
MAX_CHANNELS = limits.MAX_CHANNELS
#: Most channels of the lattice search (:mod:`confaudit.limits`).
MAX_LATTICE_CHANNELS = limits.MAX_LATTICE_CHANNELS
#: Most channels enumerated when ``search`` is ``auto`` (2^12 = 4,096 tap sets).
ENUMERATE_UP_TO = 12
#: The ways of finding the minimal sets (``search``).
SEARCHES = ("auto", "enumeration", "lattice")
#: Slack of the monotonicity check, relative to the prior trace.
MONOTONE_RTOL = 1e-6

LEAKING = (Verdict.LEAKS, Verdict.LEAKS_SLOWLY)

TapSet = tuple[tuple[int, ...], tuple[int, ...]]


@dataclass(frozen=True)
class ExposureRow:
    """One tap set's verdict (the JSON row of ``confaudit exposure``)."""

    sensors: tuple[int, ...]
    actuators: tuple[int, ...]
    verdict: Verdict
    attacker_error_trace: float | None
    prior_trace: float | None
    residual_ratio: float | None
    leak_time: int | None
    convergence: str

    @property
    def leaks(self) -> bool:
        return self.verdict in LEAKING

    @property
    def key(self) -> TapSet:
        return (self.sensors, self.actuators)

    def to_json(self) -> dict[str, Any]:
        return {
            "sensors": list(self.sensors),
            "actuators": list(self.actuators),
            "verdict": str(self.verdict),
            "attacker_error_trace": self.attacker_error_trace,
            "prior_trace": self.prior_trace,
            "residual_ratio": self.residual_ratio,
            "leak_time": self.leak_time,
            "convergence": self.convergence,
        }


@dataclass(frozen=True, eq=False)
class Exposure:
    """Every tap set of one model against one kind of attacker."""

    model_name: str | None
    estimate: Estimate
    lag: int
    n_sensors: int
    n_actuators: int
    rows: tuple[ExposureRow, ...]
    minimal_leaking: tuple[TapSet, ...]
    minimal_protect: tuple[TapSet, ...]
    monotonicity_violations: int
    sensor_names: tuple[str, ...] = ()
    actuator_names: tuple[str, ...] = ()
    #: ``enumeration`` (every tap set in :attr:`rows`) or ``lattice`` (the judged ones).
    search: str = "enumeration"
    #: Judged tap sets whose verdict disagrees with the minimal sets (lattice search).
    inconsistent_sets: int = 0

    @property
    def tap_sets(self) -> int:
        """``2^(p+m)``: every tap set there is."""
        return 1 << (self.n_sensors + self.n_actuators)

    @property
    def sets_judged(self) -> int:
        """Tap sets whose verdict was computed (all of them for enumeration)."""
        return len(self.rows)

    @property
    def complete(self) -> bool:
        """:attr:`rows` holds every tap set."""
        return self.sets_judged == self.tap_sets

    def row(self, sensors: tuple[int, ...], actuators: tuple[int, ...]) -> ExposureRow:
        for r in self.rows:
            if r.sensors == tuple(sensors) and r.actuators == tuple(actuators):
                return r
        raise KeyError((sensors, actuators))

    @property
    def anything_leaks(self) -> bool:
        return bool(self.minimal_leaking)

    def to_json(self) -> dict[str, Any]:
        """The JSON of ``confaudit exposure`` (the keys of docs/json.md, then extras)."""
        lag = self.lag if self.estimate is Estimate.SMOOTHER else None
        return {
            "model": self.model_name,
            "access": {"estimate": str(self.estimate), "lag": lag},
            "n_sensors": self.n_sensors,
            "n_actuators": self.n_actuators,
            "sensor_names": list(self.sensor_names),
            "actuator_names": list(self.actuator_names),
            "rows": [r.to_json() for r in self.rows],
            "minimal_leaking": [_taps_json(t) for t in self.minimal_leaking],
            "minimal_protect": [_taps_json(t) for t in self.minimal_protect],
            "monotonicity_violations": self.monotonicity_violations,
            "search": self.search,
            "tap_sets": self.tap_sets,
            "sets_judged": self.sets_judged,
            "rows_complete": self.complete,
            "inconsistent_sets": self.inconsistent_sets,
        }


def _taps_json(t: TapSet) -> dict[str, list[int]]:
    return {"sensors": list(t[0]), "actuators": list(t[1])}


def subsets(n: int) -> list[tuple[int, ...]]:
    """Every subset of ``range(n)``, by size, then lexicographically."""
    return [c for k in range(n + 1) for c in itertools.combinations(range(n), k)]


def channel_count(model: Model) -> tuple[int, int]:
    """``(p, m)``: sensor rows, and actuator rows (0 without an actuator map)."""
    c = model.controller
    return c.n_y, (c.n_u or 0)


def resolve_search(model: Model, search: str = "auto") -> str:
    """``enumeration`` or ``lattice``: ``auto`` enumerates up to :data:`ENUMERATE_UP_TO`
    channels.

    Raises
    ------
    ModelError
        An unknown ``search``, or more channels than that search takes.
    """
    if search not in SEARCHES:
        raise ModelError(f"exposure: unknown search {search!r} (one of {', '.join(SEARCHES)})")
    p, m = channel_count(model)
    n = p + m
    if search == "auto":
        search = "enumeration" if n <= ENUMERATE_UP_TO else "lattice"
    if search == "enumeration" and n > MAX_CHANNELS:
        raise ModelError(
            f"exposure: the model has {p} sensor and {m} actuator rows, {n} channels, "
            f"so 2^{n} = {2**n:,} tap sets; exposure enumerates every tap set "
            f"only up to {MAX_CHANNELS} channels ({2**MAX_CHANNELS:,} sets); the "
            "lattice search takes more",
            fix="search",
        )
    if search == "lattice" and n > MAX_LATTICE_CHANNELS:
        raise ModelError(
            f"exposure: the model has {p} sensor and {m} actuator rows, {n} channels; "
            f"exposure searches at most {MAX_LATTICE_CHANNELS} channels; judge particular "
            "tap sets one at a time instead"
        )
    return search


def exposure(
    model: Model,
    estimate: Estimate = Estimate.PREDICTOR,
    lag: int = DEFAULT_LAG,
    options: TheoryOptions | None = None,
    *,
    workers: int | None = None,
    sensor_names: tuple[str, ...] = (),
    actuator_names: tuple[str, ...] = (),
    search: str = "auto",
) -> Exposure:
    """The minimal leaking and protect sets of ``model`` for ``estimate`` (module
    docstring), by enumeration or by the lattice search (``search``: ``auto``,
    ``enumeration`` or ``lattice``).

    ``workers`` threads share the tap sets of an enumeration (the numba kernel releases
    the GIL); the default is the machine's core count, the bound
    :data:`~confaudit.limits.MAX_WORKERS`. The lattice search judges one tap set at a time
    (each candidate depends on the verdicts before it).

    Raises
    ------
    ModelError
        An unknown ``search``, or more channels than it takes.
    ConfauditError
        ``workers`` outside ``1 .. MAX_WORKERS``.
    """
    limits.check_workers(workers)
    how = resolve_search(model, search)
    p, m = channel_count(model)
    judge = Attackers(model, options or TheoryOptions())
    _ = judge.base  # computed once, before the threads share it

    def one(key: TapSet) -> ExposureRow:
        r = judge.judge(Access(key[0], key[1], estimate, lag), cross=False, lean=True)
        return _row(key, r)

    common: dict[str, Any] = {
        "model_name": model.name,
        "estimate": Estimate(estimate),
        "lag": int(lag),
        "n_sensors": p,
        "n_actuators": m,
        "sensor_names": sensor_names,
        "actuator_names": actuator_names,
    }
    if how == "lattice":
        return _lattice(one, p, m, common)
    keys = [(s, a) for s in subsets(p) for a in subsets(m)]
    n_workers = max(1, min(workers or (os.cpu_count() or 1), len(keys)))
    if n_workers > 1:
        pool = ThreadPoolExecutor(max_workers=n_workers)
        try:
            rows = tuple(pool.map(one, keys, chunksize=16))
        except BaseException:
            # a stop signal: drop the tap sets not begun, do not wait for those running
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()
    else:
        rows = tuple(one(k) for k in keys)
    by_key = {r.key: r for r in rows}
    return Exposure(
        rows=rows,
        minimal_leaking=tuple(_minimal_leaking(by_key)),
        minimal_protect=tuple(_minimal_protect(by_key, p, m)),
        monotonicity_violations=_violations(by_key),
        search="enumeration",
        **common,
    )


def _to_key(x: int, p: int, m: int) -> TapSet:
    """Bit ``i < p`` is sensor ``i``, bit ``p + j`` actuator ``j``."""
    return (
        tuple(i for i in range(p) if x >> i & 1),
        tuple(j for j in range(m) if x >> (p + j) & 1),
    )


def _order(key: TapSet) -> tuple[int, tuple[int, ...], int, tuple[int, ...]]:
    """The enumeration's order: sensor subsets by size then lexicographically, then the
    actuator subsets likewise."""
    return (len(key[0]), key[0], len(key[1]), key[1])


def _lattice(
    one: Callable[[TapSet], ExposureRow], p: int, m: int, common: dict[str, Any]
) -> Exposure:
    """The lattice search (module docstring): :func:`learn_monotone` on *leaks*."""
    judged: dict[TapSet, ExposureRow] = {}

    def leaks(x: int) -> bool:
        key = _to_key(x, p, m)
        judged[key] = one(key)
        return judged[key].leaks

    found = learn_monotone(p + m, leaks)
    full = (1 << (p + m)) - 1
    leaking = sorted((_to_key(x, p, m) for x in found.minimal_true), key=_order)
    if leaking:
        protect = sorted((_to_key(full & ~b, p, m) for b in found.maximal_false), key=_order)
    else:
        protect = []  # nothing leaks: the empty set is enough, as for the enumeration
    rows = tuple(sorted(judged.values(), key=lambda r: _order(r.key)))
    return Exposure(
        rows=rows,
        minimal_leaking=tuple(leaking),
        minimal_protect=tuple(protect),
        monotonicity_violations=_violations(judged),
        search="lattice",
        inconsistent_sets=found.conflicts,
        **common,
    )


def _row(key: TapSet, r: TheoryResult) -> ExposureRow:
    return ExposureRow(
        sensors=key[0],
        actuators=key[1],
        verdict=r.verdict,
        attacker_error_trace=r.attacker_error_trace,
        prior_trace=r.prior_trace,
        residual_ratio=r.residual_ratio,
        leak_time=r.leak_time,
        convergence=str(r.convergence),
    )


def _without_one(key: TapSet) -> Iterator[TapSet]:
    s, a = key
    for i in s:
        yield (tuple(x for x in s if x != i), a)
    for j in a:
        yield (s, tuple(x for x in a if x != j))


def _minimal_leaking(by_key: dict[TapSet, ExposureRow]) -> list[TapSet]:
    return [
        k
        for k, r in by_key.items()
        if r.leaks and not any(by_key[sub].leaks for sub in _without_one(k))
    ]


def _complement(key: TapSet, p: int, m: int) -> TapSet:
    s, a = key
    return (
        tuple(i for i in range(p) if i not in s),
        tuple(j for j in range(m) if j not in a),
    )


def _minimal_protect(by_key: dict[TapSet, ExposureRow], p: int, m: int) -> list[TapSet]:
    """Minimal ``P`` with ``complement(P)`` not leaking (none if the empty set suffices)."""

    def enough(prot: TapSet) -> bool:
        return not by_key[_complement(prot, p, m)].leaks

    if enough(((), ())):
        return []
    return [k for k in by_key if enough(k) and not any(enough(sub) for sub in _without_one(k))]


def _violations(by_key: dict[TapSet, ExposureRow]) -> int:
    """Pairs (tap set, one more channel), both judged, whose computed errors break
    monotonicity."""
    bad = 0
    for k, r in by_key.items():
        if r.attacker_error_trace is None or r.prior_trace is None:
            continue
        slack = MONOTONE_RTOL * r.prior_trace
        for sub in _without_one(k):
            if sub not in by_key:
                continue
            e = by_key[sub].attacker_error_trace
            if e is not None and r.attacker_error_trace > e + slack:
                bad += 1
    return bad
