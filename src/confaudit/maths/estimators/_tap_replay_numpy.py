"""Plain numpy reference of the tapped attacker's replay (:mod:`.tapped`, :mod:`._tap_replay_kernels`).

The same algorithm as the numba kernel, one sample per iteration with numpy's slicing:
the square-root array step of :mod:`confaudit.maths._tap_kernels` carrying the estimate.
With ``e(k) = m(k) - H z^(k)`` and the accepted rows' triangular block ``X_A`` after the
reflections, the normalised innovation ``nu`` solves ``X_A nu = e_A``; then (columns
``< c`` of each block of the post-array)::

    z^(k+1)   = Az' z^(k) + Y_p nu          predictor
    z^f(k)    = z^(k) + Y_f nu              filter
    xc^s(k)  += W_k[:, :c] nu  (each step)  fixed-lag smoother, from xc^(k) over m(k..k+L)

A missing ``m(k)`` (any tapped row not finite) is a prediction step: no row conditioned.
The smoother's last ``L`` samples have no estimate at lag ``L`` (NaN).
"""

from __future__ import annotations

import numpy as np

from confaudit._validate import BoolArray, FloatArray
from confaudit.maths._tap_kernels import TapSystem
from confaudit.maths.estimators._tap_replay_kernels import TapReplayOutputs, TapReplayRule, TapState
from confaudit.maths.taprecursion import _reflect


def tap_step_numpy(
    sy: TapSystem,
    rule: TapReplayRule,
    st: TapState,
    m: FloatArray,
    missing: BoolArray,
    out: TapReplayOutputs,
    base: int,
) -> None:
    """Reference twin of :func:`confaudit.maths.estimators._tap_replay_kernels.tap_step` (the same
    state carried, the same rows written)."""
    A, L_xi, H, L_v, scale = sy
    c0, c1, kind, lag, rtol, patience, tol, nis_floor = rule
    n, q, r = A.shape[0], H.shape[0], L_xi.shape[1]
    cols = n + r
    smooth = kind == 2
    slots = lag + 1 if smooth else 1
    U, Pprev, zh = np.array(st.U), np.array(st.Pprev), np.array(st.zh)
    V, G, est, start, gain = st.V, st.G, st.est, st.start, np.array(st.gain)
    T, streak, conv = (int(v) for v in st.flags)
    for i_ in range(m.shape[0]):
        t = T + i_
        r_ = t - base
        live = True
        P = U @ U.T
        if t > 0:
            change = float(np.max(np.abs(P - Pprev)))
            streak = streak + 1 if change <= rtol * float(np.max(np.abs(P))) else 0
            if streak >= patience and conv < 0:
                conv = t
        out.x_hat[r_] = zh[:c0]
        out.const[r_] = streak >= patience
        if smooth and live:
            s = t % slots
            start[s], V[s], G[s], est[s] = t, U[c0:c1], 0.0, zh[c0:c1]
        rows = q + 3 * n if smooth else q + 2 * n
        M = np.zeros((rows, cols))
        M[:q, :n], M[:q, n:] = H @ U, L_v
        M[q : q + n, :n], M[q : q + n, n:] = A @ U, L_xi
        M[q + n : q + 2 * n, :n] = U
        if smooth:
            M[q + 2 * n :, :n] = np.eye(n)
        if live:
            Om = M[:q] @ M[:q].T
            out.innovation_cov[r_] = Om
        observed = live and not missing[i_]
        e = np.full(q, np.nan)
        if observed:
            e = m[i_] - H @ zh
        c = 0
        accepted: list[int] = []
        ratios: list[float] = []
        if observed:
            for a in range(q):
                if c >= cols:
                    break
                resid = float(M[a, c:] @ M[a, c:])
                ref = max(float(M[a] @ M[a]), float(scale[a]))
                if resid == 0.0 or resid <= tol * ref:
                    continue
                _reflect(M, a, c, a + 1, rows)
                accepted.append(a)
                ratios.append(resid / ref)
                c += 1
        nu = np.zeros(c)
        for b, a in enumerate(accepted):
            nu[b] = (e[a] - M[a, :b] @ nu[:b]) / M[a, b]
        counted = np.array(ratios) >= nis_floor if c else np.zeros(0, dtype=bool)
        Zf = M[q + n : q + 2 * n, c:]
        Pf = Zf @ Zf.T
        if live:
            out.innovation[r_] = e
            out.nis[r_] = float(nu[counted] @ nu[counted]) if observed else np.nan
            out.dof[r_] = int(np.count_nonzero(counted)) if observed else 0
            if kind == 0:
                out.xc_hat[r_], out.diag[r_] = zh[c0:c1], np.diag(P)[c0:c1]
            elif kind == 1:
                zf = zh + M[q + n : q + 2 * n, :c] @ nu
                out.xc_hat[r_], out.diag[r_] = zf[c0:c1], np.diag(Pf)[c0:c1]
        if c:
            XA = M[accepted, :c]
            gain = np.zeros((n, q))
            gain[:, accepted] = np.linalg.solve(XA.T, M[q : q + n, :c].T).T
        zh = A @ zh + M[q : q + n, :c] @ nu
        for i in range(n):
            if c + i >= cols:
                break
            _reflect(M, q + i, c + i, q + i + 1, rows)
        if smooth:
            probe = M[q + 2 * n :]
            for s in range(slots):
                if start[s] < 0:
                    continue
                W = V[s] @ probe
                est[s] += W[:, :c] @ nu
                if t - start[s] == lag:
                    k = int(start[s]) - base
                    out.xc_hat[k] = est[s]
                    out.diag[k] = np.diag(G[s] + W[:, c:] @ W[:, c:].T)
                    start[s] = -1
                    continue
                width = min(n, cols - c)
                V[s] = 0.0
                V[s][:, :width] = W[:, c : c + width]
                G[s] += W[:, c + n :] @ W[:, c + n :].T
        width = min(n, cols - c)
        U = np.zeros((n, n))
        U[:, :width] = M[q : q + n, c : c + width]
        Pprev = P
    st.U[...] = U
    st.Pprev[...] = Pprev
    st.zh[...] = zh
    st.gain[...] = gain
    st.flags[:] = (T + m.shape[0], streak, conv)
