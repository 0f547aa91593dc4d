"""numba kernels of the attacker's estimators (see :mod:`confaudit.maths.estimators.replay`).

Explicit loops over small dense matrices, nothing assumed about their structure
(no block sparsity of ``Az`` or ``Cz`` is exploited), ``cache=True`` so the compile
cost (seconds) is paid once per machine, ``nogil=True`` so estimators may run in
threads. :mod:`confaudit.maths.estimators._replay_numpy` holds the plain-numpy twins used as
reference.

A kernel replays one block of samples and carries everything the next block needs in a
state it updates in place (:class:`PredictorState`, the replica's estimate): replaying a
log block by block gives, to the bit, the numbers of replaying it at once, whatever the
blocks (tests/test_estimator_blocks.py), so a log of any length is replayed in bounded
memory.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from confaudit._jit import kernel
from confaudit._validate import FloatArray
from confaudit.maths import _riccati_kernels as kern

BoolArray = npt.NDArray[np.bool_]


class PredictorSystem(NamedTuple):
    """The matrices of one predictor: eq. (5) when ``optimal``, else eq. (7) with
    ``fixed_gain`` (its ``Lz``; ignored when ``optimal``). ``Az_prime``/``Q_prime`` serve
    the correlated prediction step of a missing sample."""

    Az: FloatArray
    SRinv: FloatArray
    Cz: FloatArray
    Q: FloatArray
    R: FloatArray
    Az_prime: FloatArray
    Q_prime: FloatArray
    fixed_gain: FloatArray
    optimal: bool


class PredictorRule(NamedTuple):
    """Where ``xc`` sits in ``z`` (``c0:c1``), when ``Sigma`` counts as converged
    (relative change ``<= rtol`` for ``patience`` steps), and when a Cholesky pivot makes
    the NIS meaningless (``singular_pivot``)."""

    c0: int
    c1: int
    rtol: float
    patience: int
    singular_pivot: float


#: Entries of :attr:`PredictorState.flags`.
SY_VALID, GAIN_VALID, FROZEN, FINITE, STREAK, FIRST_FROZEN, K0 = range(7)


class PredictorState(NamedTuple):
    """What a predictor carries from one block to the next, updated in place.

    ``S`` is ``Sigma(k)`` and ``z`` the estimate ``z^(k)`` at the next sample ``k``; the
    other arrays are the step's work arrays (the innovation covariance, its Cholesky
    factor and the gain stay valid across steps while ``Sigma`` is frozen); ``flags``
    holds, by the indices above, whether ``Sy``/``Lc`` and the gain belong to ``S``,
    whether ``Sigma`` is frozen and finite, the convergence streak, the first ``k`` at
    which ``Sigma`` froze (``-1``: never) and ``k`` itself.
    """

    S: FloatArray
    z: FloatArray
    AS: FloatArray
    CS: FloatArray
    Sy: FloatArray
    Lc: FloatArray
    K: FloatArray
    F: FloatArray
    FS: FloatArray
    KR: FloatArray
    new: FloatArray
    flags: npt.NDArray[np.int64]


def predictor_state(Sigma0: FloatArray, n_y: int, optimal: bool) -> PredictorState:
    """The state before sample 0: ``Sigma(0) = Sigma0``, ``z^(0) = 0``."""
    n = Sigma0.shape[0]
    flags = np.zeros(7, np.int64)
    flags[GAIN_VALID] = not optimal
    flags[FINITE] = 1
    flags[FIRST_FROZEN] = -1
    return PredictorState(
        np.array(Sigma0, dtype=np.float64),
        np.zeros(n),
        np.zeros((n, n)),
        np.zeros((n_y, n)),
        np.zeros((n_y, n_y)),
        np.zeros((n_y, n_y)),
        np.zeros((n, n_y)),
        np.zeros((n, n)),
        np.zeros((n, n)),
        np.zeros((n, n_y)),
        np.zeros((n, n)),
        flags,
    )


class PredictorOutputs(NamedTuple):
    """Per-sample output arrays, ``N`` rows each (``cov``, and ``Sy`` and ``const`` for a
    replay that does not keep them, have 0 rows: not stored)."""

    z: FloatArray
    r: FloatArray
    Sy: FloatArray
    nis: FloatArray
    diag: FloatArray
    const: BoolArray
    cov: FloatArray


@kernel(error_model="numpy")
def predictor(
    system: PredictorSystem,
    rule: PredictorRule,
    state: PredictorState,
    y: FloatArray,
    y_offset: FloatArray,
    missing: BoolArray,
    out: PredictorOutputs,
) -> None:  # pragma: no cover - compiled; tested against numpy
    """One-step predictor eq. (5) (``optimal``) or eq. (7) (``fixed_gain``) over the block ``y``.

    Per sample ``k`` it writes the prior ``z^(k)``, the innovation and its covariance,
    the NIS, ``diag Sc(k)``, whether ``Sigma(k)`` was frozen, and (if ``out_cov`` has
    rows) ``Sigma(k)``. Missing samples take the correlated prediction step
    ``z^ <- Az' z^``, ``Sigma <- Az' Sigma Az'^T + Q'``. ``state`` starts at the block's
    first sample and ends after its last (``state.S``: the final ``Sigma``, ``state.K``:
    the gain last used, ``flags[FIRST_FROZEN]``: the first ``k`` at which ``Sigma`` froze).
    """
    Az, SRinv, Cz, Q, R = system.Az, system.SRinv, system.Cz, system.Q, system.R
    Az_prime, Q_prime, fixed_gain, optimal = (
        system.Az_prime,
        system.Q_prime,
        system.fixed_gain,
        system.optimal,
    )
    c0, c1, rtol, patience, singular_pivot = rule
    out_z, out_r, out_Sy, out_nis, out_diag, out_const, out_cov = out
    n = Az.shape[0]
    m = Cz.shape[0]
    N = y.shape[0]
    store_cov = out_cov.shape[0] > 0
    store_sy = out_Sy.shape[0] > 0
    store_const = out_const.shape[0] > 0
    S, zh, AS, CS, Sy, Lc, K, F, FS, KR, new, flags = state
    zn = np.empty(n)
    yk = np.empty(m)
    r = np.empty(m)
    t = np.empty(m)
    if not optimal:
        # a fixed gain fixes F = Az - K Cz and K R of the Joseph term
        for i in range(n):
            for a in range(m):
                K[i, a] = fixed_gain[i, a]
        for i in range(n):
            for j in range(n):
                acc = Az[i, j]
                for a in range(m):
                    acc -= K[i, a] * Cz[a, j]
                F[i, j] = acc
        for i in range(n):
            for a in range(m):
                acc = 0.0
                for b in range(m):
                    acc += K[i, b] * R[b, a]
                KR[i, a] = acc
    sy_valid = flags[SY_VALID] != 0  # CS, Sy and Lc belong to the current S
    sy_ok = True
    if sy_valid:
        for i in range(m):
            sy_ok = sy_ok and Lc[i, i] * Lc[i, i] > singular_pivot * Sy[i, i]
            for j in range(m):
                sy_ok = sy_ok and np.isfinite(Sy[i, j])
    gain_valid = flags[GAIN_VALID] != 0  # K (and AS) belong to the current S
    frozen = flags[FROZEN] != 0
    finite = flags[FINITE] != 0
    streak = flags[STREAK]
    first_frozen = flags[FIRST_FROZEN]
    k0 = flags[K0]
    for k in range(N):
        for i in range(n):
            out_z[k, i] = zh[i]
        for i in range(c0, c1):
            out_diag[k, i - c0] = S[i, i]
        if store_const:
            out_const[k] = frozen
        if store_cov:
            for i in range(n):
                for j in range(n):
                    out_cov[k, i, j] = S[i, j]
        if not sy_valid:
            kern.innovation_covariance(Cz, S, R, CS, Sy)
            kern.cholesky(Sy, Lc)
            sy_valid = True
            # whether a NIS on this Sy means anything (it holds as long as Sy does)
            sy_ok = True
            for i in range(m):
                # a pivot lost to cancellation: Sy numerically singular (a diverging observer)
                sy_ok = sy_ok and Lc[i, i] * Lc[i, i] > singular_pivot * Sy[i, i]
                for j in range(m):
                    sy_ok = sy_ok and np.isfinite(Sy[i, j])
        if store_sy:
            for i in range(m):
                for j in range(m):
                    out_Sy[k, i, j] = Sy[i, j]

        if missing[k]:
            for i in range(m):
                out_r[k, i] = np.nan
            out_nis[k] = np.nan
            for i in range(n):
                acc = 0.0
                for l in range(n):
                    acc += Az_prime[i, l] * zh[l]
                zn[i] = acc
            for i in range(n):
                zh[i] = zn[i]
            if finite:
                kern.matmul(Az_prime, S, AS)
                for i in range(n):
                    for j in range(i + 1):
                        acc = Q_prime[i, j]
                        for l in range(n):
                            acc += AS[i, l] * Az_prime[j, l]
                        S[i, j] = acc
                        S[j, i] = acc
            frozen = False
            streak = 0
            sy_valid = False
            gain_valid = not optimal
            continue

        for i in range(m):
            yk[i] = y[k, i] - y_offset[i]
        for i in range(m):
            acc = yk[i]
            for l in range(n):
                acc -= Cz[i, l] * zh[l]
            r[i] = acc
            out_r[k, i] = acc
        # NIS r^T Sy^-1 r = |Lc^-1 r|^2 (NaN once r or Sy has overflowed or Sy is singular)
        nis = 0.0
        for i in range(m):
            acc = r[i]
            for l in range(i):
                acc -= Lc[i, l] * t[l]
            t[i] = acc / Lc[i, i]
            nis += t[i] * t[i]
        usable = np.isfinite(nis) and sy_ok
        out_nis[k] = nis if usable else np.nan

        if not gain_valid:
            kern.matmul(Az, S, AS)
            kern.gain(AS, Cz, Lc, K)  # Lz = Az S Cz^T Sy^-1
            gain_valid = True

        for i in range(n):
            acc = 0.0
            for l in range(n):
                acc += Az[i, l] * zh[l]
            for a in range(m):
                acc += SRinv[i, a] * yk[a] + K[i, a] * r[a]
            zn[i] = acc
        for i in range(n):
            zh[i] = zn[i]

        if frozen or not finite:
            continue
        # Joseph form S+ = F S F^T + Q + K R K^T, in confaudit.maths.riccati's summation order:
        # the same Sigma(k) to the bit, hence the same step at which it counts as converged
        if optimal:
            kern.joseph_factors(Az, Cz, R, K, AS, CS, F, FS, KR)
        else:
            kern.matmul(F, S, FS)
        change, scale = kern.joseph_update(Q, F, FS, K, KR, S, new)
        sy_valid = False
        gain_valid = not optimal
        if not np.isfinite(scale) or not np.isfinite(change):
            # a diverging fixed-gain error covariance: report NaN from here on
            finite = False
            for i in range(n):
                for j in range(n):
                    S[i, j] = np.nan
            if optimal:
                for i in range(n):
                    for a in range(m):
                        K[i, a] = np.nan
                gain_valid = True
            continue
        if change <= rtol * scale:
            streak += 1
        else:
            streak = 0
        if streak >= patience:
            frozen = True
            if first_frozen < 0:
                first_frozen = k0 + k + 1
    flags[SY_VALID] = sy_valid
    flags[GAIN_VALID] = gain_valid
    flags[FROZEN] = frozen
    flags[FINITE] = finite
    flags[STREAK] = streak
    flags[FIRST_FROZEN] = first_frozen
    flags[K0] = k0 + N


@kernel(error_model="numpy")
def replica(
    Ac: FloatArray,
    Bc: FloatArray,
    y: FloatArray,
    y_offset: FloatArray,
    missing: BoolArray,
    out: FloatArray,
    xh: FloatArray,
) -> None:  # pragma: no cover - compiled; tested against numpy
    """Controller replica ``xc^(k+1) = Ac xc^ + Bc (y - y_offset)``, zero deviation if
    missing, over the block ``y``; ``xh`` is ``xc^`` at the block's first sample and is
    left at ``xc^`` after its last."""
    n = Ac.shape[0]
    m = Bc.shape[1]
    xn = np.empty(n)
    for k in range(y.shape[0]):
        for i in range(n):
            out[k, i] = xh[i]
        skip = missing[k]
        for i in range(n):
            acc = 0.0
            for l in range(n):
                acc += Ac[i, l] * xh[l]
            if not skip:
                for a in range(m):
                    acc += Bc[i, a] * (y[k, a] - y_offset[a])
            xn[i] = acc
        for i in range(n):
            xh[i] = xn[i]


def _rows(a: Any, k: int, end: int) -> Any:
    """Rows ``k:end`` of an output array, or the array itself when it stores nothing."""
    return a[k:end] if a.shape[0] else a


@predictor.twin
def _predictor_twin(
    system: PredictorSystem,
    rule: PredictorRule,
    state: PredictorState,
    y: FloatArray,
    y_offset: FloatArray,
    missing: BoolArray,
    out: PredictorOutputs,
) -> None:
    """:func:`predictor` without numba, to the bit.

    Steps that change ``Sigma`` (before it freezes, and from a missing sample on) run the
    kernel's source on a few samples at a time, 1, 2, 4, ... up to 256 while ``Sigma``
    does not freeze (the kernel is exact block by block); a run of
    samples with ``Sigma`` frozen, its factors and gain valid, needs only the innovation,
    the NIS and the estimate update, which :func:`_steady` computes on Python floats in
    the kernel's order of operations.
    """
    N = y.shape[0]
    flags = state.flags
    k = 0
    chunk = 1  # samples given to the source at once: doubled while Sigma does not freeze
    while k < N:
        steady = (
            flags[FROZEN] != 0
            and flags[FINITE] != 0
            and flags[SY_VALID] != 0
            and flags[GAIN_VALID] != 0
            and bool(np.all(np.diagonal(state.Lc) != 0.0))  # Python's / raises on 0.0
        )
        if steady and not missing[k]:
            gaps = np.flatnonzero(missing[k:])
            end = k + int(gaps[0]) if gaps.shape[0] else N
            _steady(system, rule, state, y[k:end], y_offset, k, out)
            k = end
            chunk = 1
            continue
        end = min(N, k + chunk)
        part = PredictorOutputs(*(_rows(a, k, end) for a in out))
        predictor.py_func(system, rule, state, y[k:end], y_offset, missing[k:end], part)
        k = end
        chunk = min(2 * chunk, 256)


def _steady(
    system: PredictorSystem,
    rule: PredictorRule,
    state: PredictorState,
    y: FloatArray,
    y_offset: FloatArray,
    k0: int,
    out: PredictorOutputs,
) -> None:
    """Samples ``k0 ..`` of the block, none missing, ``Sigma`` frozen: the kernel's
    frozen step (innovation, NIS, ``z^ <- Az z^ + SRinv y + K r``) on Python floats."""
    Az, SRinv, Cz = system.Az.tolist(), system.SRinv.tolist(), system.Cz.tolist()
    S, Sy, Lc, K = state.S, state.Sy, state.Lc, state.K
    n, m, N = len(Az), len(Cz), y.shape[0]
    end = k0 + N
    sy_ok = True
    for i in range(m):
        sy_ok = sy_ok and Lc[i, i] * Lc[i, i] > rule.singular_pivot * Sy[i, i]
        for j in range(m):
            sy_ok = sy_ok and bool(np.isfinite(Sy[i, j]))
    out_z, out_r, out_Sy, out_nis, out_diag, out_const, out_cov = out
    out_diag[k0:end] = np.diagonal(S)[rule.c0 : rule.c1]
    if out_const.shape[0]:
        out_const[k0:end] = True
    if out_cov.shape[0]:
        out_cov[k0:end] = S
    if out_Sy.shape[0]:
        out_Sy[k0:end] = Sy
    L, G = Lc.tolist(), K.tolist()
    zh: list[float] = state.z.tolist()
    zs: list[list[float]] = []
    rs: list[list[float]] = []
    nises: list[float] = []
    nan = float("nan")
    for yk in (y - y_offset).tolist():
        zs.append(zh)
        r: list[float] = []
        for i in range(m):
            acc = yk[i]
            row = Cz[i]
            for l in range(n):
                acc -= row[l] * zh[l]
            r.append(acc)
        nis = 0.0
        t: list[float] = []
        for i in range(m):
            acc = r[i]
            row = L[i]
            for l in range(i):
                acc -= row[l] * t[l]
            ti = acc / row[i]
            t.append(ti)
            nis += ti * ti
        nises.append(nis if sy_ok and math.isfinite(nis) else nan)
        rs.append(r)
        zn: list[float] = []
        for i in range(n):
            acc = 0.0
            row = Az[i]
            for l in range(n):
                acc += row[l] * zh[l]
            s_row, g_row = SRinv[i], G[i]
            for a in range(m):
                acc += s_row[a] * yk[a] + g_row[a] * r[a]
            zn.append(acc)
        zh = zn
    out_z[k0:end] = np.array(zs, np.float64).reshape(N, n)
    out_r[k0:end] = np.array(rs, np.float64).reshape(N, m)
    out_nis[k0:end] = nises
    state.z[:] = zh
    state.flags[K0] += N
