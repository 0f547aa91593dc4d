"""Plain numpy reference of the tapped attacker's replay (:mod:`.tapped`, :mod:`._tap_replay_kernels`).

The same algorithm as the numba kernel, one sample per iteration with numpy's slicing:
the square-root array step of :mod:`confaudit.maths._tap_kernels` carrying the estimate
(its parts from :mod:`confaudit.maths._tap_numpy`).
With ``e(k) = m(k) - H z^(k)`` and the accepted rows' triangular block ``X_A`` after the
reflections, the normalised innovation ``nu`` solves ``X_A nu = e_A``, row by row in the
order of ``m``. A row eliminated by its fixed gain ``g_a`` (a row known to within the
tolerance, :func:`confaudit.maths._tap_kernels.condition_rows`) has the innovation
``eps_a = e_a - X_a nu`` beyond the columns before it; the filter's estimate gains
``g_a eps_a`` (summed: ``f``) and every later row's innovation loses ``H_b g_a eps_a``, as
the rows of the array do. Then (columns ``< c`` of each block of the post-array)::

    z^(k+1)   = Az' (z^(k) + f) + Y_p nu    predictor
    z^f(k)    = z^(k) + f + Y_f nu          filter
    xc^s(k)  += W_k[:, :c] nu  (each step)  fixed-lag smoother, from xc^(k) over m(k..k+L)

(the smoother's estimates of past samples take no fixed-gain correction: in the array
its probe rows are no function of the current estimate).

A missing ``m(k)`` (any tapped row not finite) is a prediction step: no row conditioned.
The smoother's last ``L`` samples have no estimate at lag ``L`` (NaN).
"""

from __future__ import annotations

import numpy as np

from confaudit._validate import BoolArray, FloatArray
from confaudit.maths._tap_kernels import TapSystem
from confaudit.maths._tap_numpy import (
    condition_rows,
    next_factor,
    pre_array,
    triangularise,
    window_step,
)
from confaudit.maths.estimators._tap_replay_kernels import TapReplayOutputs, TapReplayRule, TapState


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
    A, H = sy.A, sy.H
    c0, c1, kind, lag, rtol, patience, tol, nis_floor = rule
    n, q = A.shape[0], H.shape[0]
    smooth = kind == 2
    slots = lag + 1 if smooth else 1
    U, Pprev, zh = np.array(st.U), np.array(st.Pprev), np.array(st.zh)
    V, G, est, start, gain = st.V, st.G, st.est, st.start, np.array(st.gain)
    T, streak, conv = (int(v) for v in st.flags)
    for i_ in range(m.shape[0]):
        t = T + i_
        r_ = t - base
        P = U @ U.T
        if t > 0:
            change = float(np.max(np.abs(P - Pprev)))
            streak = streak + 1 if change <= rtol * float(np.max(np.abs(P))) else 0
            if streak >= patience and conv < 0:
                conv = t
        out.x_hat[r_] = zh[:c0]
        out.const[r_] = streak >= patience
        if smooth:
            s = t % slots
            start[s], V[s], G[s], est[s] = t, U[c0:c1], 0.0, zh[c0:c1]
        M = pre_array(sy, U, smooth)
        out.innovation_cov[r_] = M[:q] @ M[:q].T
        observed = not missing[i_]
        e = m[i_] - H @ zh if observed else np.full(q, np.nan)
        c, accepted, ratios, fixed = condition_rows(M, q, sy, tol) if observed else (0, [], [], [])
        nu = np.zeros(c)
        fz = np.zeros(n)  # the eliminated rows' correction of the filter's estimate
        inn = np.array(e)
        col = {a: b for b, a in enumerate(accepted)}
        at = dict(fixed)
        for a in range(q):
            if a in col:
                b = col[a]
                nu[b] = (inn[a] - M[a, :b] @ nu[:b]) / M[a, b]
            elif a in at:
                g = sy.gain0[:, a]
                eps = inn[a] - M[a, : at[a]] @ nu[: at[a]]
                fz += g * eps
                inn[a + 1 :] -= (H[a + 1 :] @ g) * eps
        counted = np.array(ratios) >= nis_floor if c else np.zeros(0, dtype=bool)
        Zf = M[q + n : q + 2 * n, c:]
        Pf = Zf @ Zf.T
        out.innovation[r_] = e
        out.nis[r_] = float(nu[counted] @ nu[counted]) if observed else np.nan
        out.dof[r_] = int(np.count_nonzero(counted)) if observed else 0
        if kind == 0:
            out.xc_hat[r_], out.diag[r_] = zh[c0:c1], np.diag(P)[c0:c1]
        elif kind == 1:
            zf = zh + fz + M[q + n : q + 2 * n, :c] @ nu
            out.xc_hat[r_], out.diag[r_] = zf[c0:c1], np.diag(Pf)[c0:c1]
        if c:
            XA = M[accepted, :c]
            gain = np.zeros((n, q))
            gain[:, accepted] = np.linalg.solve(XA.T, M[q : q + n, :c].T).T
        zh = A @ (zh + fz) + M[q : q + n, :c] @ nu
        triangularise(M, q, n, c)
        if smooth:
            probe = M[q + 2 * n :]
            for s in range(slots):
                if start[s] < 0:
                    continue
                W, Ps = window_step(V[s], G[s], probe, c, t - start[s] == lag)
                est[s] += W[:, :c] @ nu
                if Ps is not None:
                    k = int(start[s]) - base
                    out.xc_hat[k], out.diag[k] = est[s], np.diag(Ps)
                    start[s] = -1
        U = next_factor(M, q, n, c)
        Pprev = P
    st.U[...] = U
    st.Pprev[...] = Pprev
    st.zh[...] = zh
    st.gain[...] = gain
    st.flags[:] = (T + m.shape[0], streak, conv)
