"""numba kernel of the tapped attacker's replay (see :mod:`._tap_replay_numpy` for the equations).

The square-root array step of :mod:`confaudit.maths._tap_kernels` (its pre-array, row
acceptance, triangularisation and next factor, called from there) with the estimate
carried along; the smoother's window step is written out here (a call of
:func:`~confaudit.maths._tap_kernels.window_step` per open window costs the smoother's
replay about a tenth of its time). ``cache=True``, ``nogil=True``. Tested
against the numpy twin :func:`confaudit.maths.estimators._tap_replay_numpy.tap_step_numpy`.

:func:`tap_step` replays one block of samples and leaves its state (:class:`TapState`:
the covariance factor, the estimate, the convergence count and the smoother's open
windows) at the block's end, so that a log replayed in blocks gives bit for bit what it
gives at once (:class:`~confaudit.maths.estimators.tapped.TappedStepper`). The outputs
of sample ``t`` go to row ``t - base`` of the output arrays; the smoother's estimate of
sample ``k`` is final only at sample ``k + L`` and goes to row ``k - base`` then, so
``base`` may lie up to ``L`` samples before the block.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from confaudit._jit import kernel
from confaudit._validate import BoolArray, FloatArray
from confaudit.maths._tap_kernels import (
    IntArray,
    TapSystem,
    change_of,
    condition_rows,
    gram,
    next_factor,
    pre_array,
    triangularise,
)

#: ``TapReplayRule.kind``: what ``xc_hat`` holds.
PREDICTOR, FILTER, SMOOTHER = 0, 1, 2


class TapReplayRule(NamedTuple):
    """Controller block ``c0:c1``; ``kind`` (:data:`PREDICTOR`, :data:`FILTER`,
    :data:`SMOOTHER`) and the smoother's ``lag``; convergence flags by ``rtol`` over
    ``patience`` steps; ``pivot_tol`` of the row acceptance; rows whose pivot is below
    ``nis_floor`` of their scale are left out of the NIS (nearly known rows: their
    normalised innovation is the estimate's rounding over the covariance's)."""

    c0: int
    c1: int
    kind: int
    lag: int
    rtol: float
    patience: int
    pivot_tol: float
    nis_floor: float


class TapReplayOutputs(NamedTuple):
    """Per sample: the estimate of the chosen kind and ``diag`` of its error covariance,
    the predictor's plant estimate, the innovation, its covariance, NIS and degrees of
    freedom (rows used), and whether the covariance had converged."""

    xc_hat: FloatArray
    x_hat: FloatArray
    innovation: FloatArray
    innovation_cov: FloatArray
    nis: FloatArray
    dof: FloatArray
    diag: FloatArray
    const: BoolArray


class TapState(NamedTuple):
    """What the replay carries from one block to the next: the predictor covariance
    factor ``U`` and the ``P`` of the step before, the estimate ``zh``, the smoother's
    windows (``V``, ``G``, ``est`` per slot, the sample each ``start``-ed at, ``-1``:
    free), the last gain, and ``flags`` (:data:`T_NEXT`, :data:`STREAK`, :data:`CONV`)."""

    U: FloatArray
    Pprev: FloatArray
    zh: FloatArray
    V: FloatArray
    G: FloatArray
    est: FloatArray
    start: IntArray
    gain: FloatArray
    flags: IntArray


#: ``TapState.flags``: the next sample's index, the convergence streak, the first
#: converged sample (``-1``: not yet).
T_NEXT, STREAK, CONV = 0, 1, 2


def tap_state(U0: FloatArray, q: int, nc: int, slots: int) -> TapState:
    """The state before sample 0, from the prior factor ``U0`` (``Sigma0 = U0 U0^T``)."""
    n = U0.shape[0]
    U = np.array(U0, dtype=np.float64)
    return TapState(
        U=U,
        Pprev=U @ U.T,
        zh=np.zeros(n),
        V=np.zeros((slots, nc, n)),
        G=np.zeros((slots, nc, nc)),
        est=np.zeros((slots, nc)),
        start=np.full(slots, -1, dtype=np.int64),
        gain=np.zeros((n, q)),
        flags=np.array([0, 0, -1], dtype=np.int64),
    )


@kernel(error_model="numpy")
def tap_step(
    sy: TapSystem,
    rule: TapReplayRule,
    st: TapState,
    m: FloatArray,
    missing: BoolArray,
    out: TapReplayOutputs,
    base: int,
) -> None:  # pragma: no cover - compiled; tested against numpy
    """Replay the tapped measurements ``m`` (deviations, ``b x q``) of samples
    ``T .. T + b - 1`` (``T = st.flags[T_NEXT]``), writing sample ``t``'s outputs to row
    ``t - base`` (module docstring) and leaving ``st`` after the block."""
    A, H, g0 = sy.A, sy.H, sy.gain0
    c0, c1, kind, lag, rtol, patience, tol, nis_floor = rule
    n = A.shape[0]
    q = H.shape[0]
    nc = c1 - c0
    cols = n + sy.L_xi.shape[1]
    smooth = kind == SMOOTHER
    b = m.shape[0]
    slots = lag + 1 if smooth else 1
    rows = q + 3 * n if smooth else q + 2 * n
    M = np.zeros((q + 3 * n, cols))
    v = np.zeros(cols)
    U, Pprev, zh, V, G, est, start, gain = (
        st.U,
        st.Pprev,
        st.zh,
        st.V,
        st.G,
        st.est,
        st.start,
        st.gain,
    )
    P = np.empty((n, n))
    zn = np.zeros(n)
    e = np.zeros(q)
    nu = np.zeros(max(q, 1))
    accepted = np.zeros(max(q, 1), dtype=np.int64)
    ratio = np.zeros(max(q, 1))
    fixed = np.zeros(max(q, 1), dtype=np.int64)
    coef = np.zeros(q + 3 * n)
    fz = np.zeros(n)  # the fixed-gain rows' correction of the filter's estimate
    W = np.zeros((nc, cols))
    T = st.flags[T_NEXT]
    streak = st.flags[STREAK]
    conv = st.flags[CONV]
    for i_ in range(b):
        t = T + i_
        r_ = t - base
        gram(U, 0, n, 0, P, False)  # P = U U^T
        if t > 0:
            change, big = change_of(P, Pprev)
            streak = streak + 1 if change <= rtol * big else 0
            if streak >= patience and conv < 0:
                conv = t
        for i in range(c0):
            out.x_hat[r_, i] = zh[i]
        out.const[r_] = streak >= patience
        if smooth:
            s = t % slots
            start[s] = t
            for i in range(nc):
                est[s, i] = zh[c0 + i]
                for j in range(n):
                    V[s, i, j] = U[c0 + i, j]
                for j in range(nc):
                    G[s, i, j] = 0.0
        pre_array(sy, U, smooth, M)
        for a in range(q):
            for bb in range(q):
                acc = 0.0
                for j in range(cols):
                    acc += M[a, j] * M[bb, j]
                out.innovation_cov[r_, a, bb] = acc
        observed = not missing[i_]
        c = 0
        if observed:
            for a in range(q):
                acc = m[i_, a]
                for l in range(n):
                    acc -= H[a, l] * zh[l]
                e[a] = acc
                out.innovation[r_, a] = acc
            c = condition_rows(M, q, rows, sy, tol, v, coef, accepted, ratio, fixed)
            nis = 0.0
            dof = 0
            bb = 0
            for a in range(q):
                if bb < c and accepted[bb] == a:
                    acc = e[a]
                    for l in range(bb):
                        acc -= M[a, l] * nu[l]
                    nu[bb] = acc / M[a, bb]
                    if ratio[bb] >= nis_floor:
                        nis += nu[bb] * nu[bb]
                        dof += 1
                    bb += 1
                elif fixed[a] >= 0:
                    # eliminated: its innovation beyond the columns before it, by g
                    acc = e[a]
                    for l in range(fixed[a]):
                        acc -= M[a, l] * nu[l]
                    for i in range(n):
                        fz[i] += g0[i, a] * acc
                    for b2 in range(a + 1, q):
                        hg = 0.0
                        for l in range(n):
                            hg += H[b2, l] * g0[l, a]
                        e[b2] -= hg * acc
            out.nis[r_] = nis
            out.dof[r_] = dof
        else:
            for a in range(q):
                out.innovation[r_, a] = np.nan
            out.nis[r_] = np.nan
            out.dof[r_] = 0.0
        if kind == PREDICTOR:
            for i in range(nc):
                out.xc_hat[r_, i] = zh[c0 + i]
                out.diag[r_, i] = P[c0 + i, c0 + i]
        elif kind == FILTER:
            for i in range(nc):
                acc = zh[c0 + i] + fz[c0 + i]
                for bb in range(c):
                    acc += M[q + n + c0 + i, bb] * nu[bb]
                out.xc_hat[r_, i] = acc
                d = 0.0
                for l in range(c, cols):
                    d += M[q + n + c0 + i, l] * M[q + n + c0 + i, l]
                out.diag[r_, i] = d
        if c > 0:
            # gain = Y_p X_A^-1 in the accepted rows' columns (X_A lower triangular)
            for i in range(n):
                for a in range(q):
                    gain[i, a] = 0.0
                for bb in range(c - 1, -1, -1):
                    acc = M[q + i, bb]
                    for l in range(bb + 1, c):
                        acc -= gain[i, accepted[l]] * M[accepted[l], bb]
                    gain[i, accepted[bb]] = acc / M[accepted[bb], bb]
        for i in range(n):
            acc = 0.0
            for l in range(n):
                acc += A[i, l] * (zh[l] + fz[l])
            for bb in range(c):
                acc += M[q + i, bb] * nu[bb]
            zn[i] = acc
        for i in range(n):
            zh[i] = zn[i]
            fz[i] = 0.0
        triangularise(M, q, n, c, rows, v)
        if smooth:
            for s in range(slots):
                if start[s] < 0:
                    continue
                # window_step's arithmetic, written out: called, it costs the smoother's
                # replay about a tenth of its time at three-tank sizes
                for i in range(nc):
                    for j in range(cols):
                        acc = 0.0
                        for l in range(n):
                            acc += V[s, i, l] * M[q + 2 * n + l, j]
                        W[i, j] = acc
                for i in range(nc):
                    acc = 0.0
                    for bb in range(c):
                        acc += W[i, bb] * nu[bb]
                    est[s, i] += acc
                if t - start[s] == lag:
                    k = start[s] - base
                    for i in range(nc):
                        out.xc_hat[k, i] = est[s, i]
                        d = G[s, i, i]
                        for l in range(c, cols):
                            d += W[i, l] * W[i, l]
                        out.diag[k, i] = d
                    start[s] = -1
                    continue
                for i in range(nc):
                    for j in range(n):
                        col = c + j
                        V[s, i, j] = W[i, col] if col < cols else 0.0
                    for j in range(i + 1):
                        acc = 0.0
                        for l in range(c + n, cols):
                            acc += W[i, l] * W[j, l]
                        G[s, i, j] += acc
                        if i != j:
                            G[s, j, i] += acc
        next_factor(M, q, c, U, P, Pprev)
    st.flags[T_NEXT] = T + b
    st.flags[STREAK] = streak
    st.flags[CONV] = conv


@kernel()
def covariance_of(U: FloatArray) -> FloatArray:  # pragma: no cover - compiled
    """``P = U U^T`` (symmetric by construction)."""
    n = U.shape[0]
    P = np.empty((n, n))
    gram(U, 0, n, 0, P, False)
    return P
