"""numba kernel of the tapped attacker's covariance recursions (:mod:`.taprecursion`).

Square-root (array) form: the covariance is carried as a factor ``U`` (``P = U U^T``) and
each step is one orthogonal triangularisation of the pre-array::

    [ H U     L_v  ]        [ X    0  ]   rows of m          X X^T = Om
    [ U       0    ]  Th =  [ Yf   Zf ]   z(k)   | m(0..k)   Zf Zf^T = Pf(k)
    [ Az' U   L_xi ]        [ Yp   Zp ]   z(k+1) | m(0..k)   Zp Zp^T = P(k+1)

(Householder reflections from the right, one per row of ``m``, then a triangularisation
of ``Zp`` into the next ``U``). A row of ``m`` whose residual variance is at most
``tol * max(Om_ii, scale_i)`` is (to that tolerance) a known combination of the rows
before it: conditioning on it would condition on rounding, and leaving its residual in
the factor would let unstable error dynamics amplify it. It is eliminated by a fixed
gain (:func:`condition_rows`): every later row linear in the state loses its multiple
of the residual, no column is removed, and the factor stays an estimator's error
(never below the optimum; :mod:`.taprecursion`). Covariances stay PSD by construction.

The fixed-lag smoother carries, for each sample ``k`` still waiting for ``m(k+L)``, the
rows ``[V_k, 0]`` of ``xc(k)``'s error in the current factor's coordinates. A step maps
them by the same reflections; since they are zero in the noise columns, only the image
``Th_top = [I, 0] Th`` of the first ``n`` columns matters, which the step computes once as
``n`` extra "probe" rows ``[I, 0]``: then ``[V_k, 0] Th = V_k Th_top``. Conditioning
removes the columns the rows of ``m`` take; the columns beyond the next ``U``'s are
independent of every later measurement, so their Gram matrix is added to ``G_k`` for
good. When ``m(k+L)`` has been processed, ``Ssc(k) = V_k V_k^T + G_k`` (columns ``c:``).
No inverse appears anywhere.

The step's parts (:func:`pre_array`, :func:`condition_rows`, :func:`triangularise`,
:func:`next_factor`, :func:`window_step`, and :func:`gram`, :func:`change_of`) serve this
recursion and the tapped replay of :mod:`confaudit.maths.estimators._tap_replay_kernels`,
which carries the estimate along the same step.

Explicit loops, ``cache=True``, ``nogil=True``. :mod:`confaudit.maths._tap_numpy` holds
the numpy twin (the same algorithm, the same parts) the tests hold these kernels to.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from confaudit._jit import kernel
from confaudit._validate import FloatArray

IntArray = npt.NDArray[np.int64]


class TapSystem(NamedTuple):
    """``z+ = A z + L_xi eps``, ``m = H z + L_v eps`` (``eps ~ N(0, I)``); ``scale`` per
    row of ``m``: its prior innovation variance; ``gain0[:, a]``: the regression of ``z``
    on row ``a``'s noise-free part under the prior, ``Sigma0 H_a^T / (H_a Sigma0 H_a^T)``
    (zero for a row with no prior variance), the fixed gain by which a row known to
    within the tolerance is eliminated (:func:`condition_rows`)."""

    A: FloatArray
    L_xi: FloatArray
    H: FloatArray
    L_v: FloatArray
    scale: FloatArray
    gain0: FloatArray


class TapRule(NamedTuple):
    """Controller block ``c0:c1``; horizon ``steps``; smoother ``lag`` and the last
    smoothed sample ``smooth_steps`` (``-1``: no smoother); convergence: ``P`` changes by
    at most ``rtol`` (relative) and ``tr Sc`` by at most ``trace_rtol`` of itself or of
    ``trace_floor``, for ``patience`` steps; ``pivot_tol`` (see module docstring); no
    smoothing window is opened after the filter's trace falls to ``stop`` (``-1``: off)."""

    c0: int
    c1: int
    steps: int
    lag: int
    smooth_steps: int
    rtol: float
    patience: int
    pivot_tol: float
    trace_rtol: float
    trace_floor: float
    stop: float


class TapOutputs(NamedTuple):
    """Traces (``steps+1``, ``steps+1``, ``smooth_steps+1``) and diagonals of ``Sc(k)``
    (0 rows unless stored) for predictor, filter, smoother; final covariances (the
    smoother's: its controller block ``n_c x n_c``)."""

    pred: FloatArray
    filt: FloatArray
    smooth: FloatArray
    pred_diag: FloatArray
    filt_diag: FloatArray
    smooth_diag: FloatArray
    final_pred: FloatArray
    final_filt: FloatArray
    final_smooth: FloatArray


@kernel(error_model="numpy")
def _householder_row(
    M: FloatArray, i: int, c: int, first: int, last: int, v: FloatArray
) -> float:  # pragma: no cover
    """Reflect columns ``c:`` so that row ``i`` keeps only column ``c``; apply the same
    reflection to rows ``first:last``. Returns the new ``M[i, c]`` (its norm, signed)."""
    cols = M.shape[1]
    alpha = 0.0
    for j in range(c, cols):
        alpha += M[i, j] * M[i, j]
    alpha = np.sqrt(alpha)
    if alpha == 0.0:
        return 0.0  # pragma: no cover
    x0 = M[i, c]
    s = -alpha if x0 >= 0.0 else alpha
    vv = 0.0
    for j in range(c, cols):
        v[j] = M[i, j]
    v[c] = x0 - s
    for j in range(c, cols):
        vv += v[j] * v[j]
    if vv == 0.0:
        return float(s)
    beta = 2.0 / vv
    for row in range(first, last):
        if row == i:
            continue
        dot = 0.0
        for j in range(c, cols):
            dot += M[row, j] * v[j]
        dot *= beta
        if dot != 0.0:
            for j in range(c, cols):
                M[row, j] -= dot * v[j]
    M[i, c] = s
    for j in range(c + 1, cols):
        M[i, j] = 0.0
    return float(s)


@kernel(error_model="numpy")
def gram(
    M: FloatArray, row: int, n: int, c: int, out: FloatArray, add: bool
) -> None:  # pragma: no cover
    """``out (+)= M[row:row+n, c:] M[row:row+n, c:]^T``."""
    cols = M.shape[1]
    for i in range(n):
        for j in range(i + 1):
            acc = 0.0
            for l in range(c, cols):
                acc += M[row + i, l] * M[row + j, l]
            if add:
                out[i, j] += acc
                if i != j:
                    out[j, i] += acc
            else:
                out[i, j] = acc
                out[j, i] = acc


@kernel(error_model="numpy")
def _trace_diag(
    P: FloatArray, c0: int, c1: int, diag: FloatArray, row: int
) -> float:  # pragma: no cover
    tr = 0.0
    for i in range(c0, c1):
        tr += P[i, i]
        if diag.shape[0] > 0:
            diag[row, i - c0] = P[i, i]
    return tr


@kernel(error_model="numpy")
def pre_array(sy: TapSystem, U: FloatArray, probe: bool, M: FloatArray) -> None:  # pragma: no cover
    """Rows: ``[H U, L_v]``, ``[A U, L_xi]``, ``[U, 0]`` (filter), ``[I, 0]`` (probe)."""
    A, L_xi, H, L_v = sy.A, sy.L_xi, sy.H, sy.L_v
    n = A.shape[0]
    q = H.shape[0]
    r = L_xi.shape[1]
    for a in range(q):
        for j in range(n):
            acc = 0.0
            for l in range(n):
                acc += H[a, l] * U[l, j]
            M[a, j] = acc
        for e in range(r):
            M[a, n + e] = L_v[a, e]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for l in range(n):
                acc += A[i, l] * U[l, j]
            M[q + i, j] = acc
            M[q + n + i, j] = U[i, j]
        for e in range(r):
            M[q + i, n + e] = L_xi[i, e]
            M[q + n + i, n + e] = 0.0
    if probe:
        for i in range(n):
            for j in range(n + r):
                M[q + 2 * n + i, j] = 1.0 if i == j else 0.0


@kernel(error_model="numpy")
def condition_rows(
    M: FloatArray,
    q: int,
    rows: int,
    sy: TapSystem,
    tol: float,
    v: FloatArray,
    coef: FloatArray,
    accepted: IntArray,
    ratio: FloatArray,
    fixed: IntArray,
) -> int:  # pragma: no cover
    """Triangularise the ``q`` rows of ``m``; returns the columns used.

    A row whose residual variance is above ``tol * max(Om_ii, scale_i)`` is conditioned
    on (a reflection: a new column). Any other row with a residual ``rho = M[a, c:]`` is
    eliminated by the fixed gain ``g = sy.gain0[:, a]`` (``H_a g = 1``): the estimator
    adds ``g`` times the row's innovation, so every later row ``r`` linear in the state
    loses ``(h_r . g) rho`` (``h_r``: ``H_b``, ``A_i``, ``e_i`` for the rows of ``m``,
    ``z(k+1)``, ``z(k)``; the probe rows are no function of the estimate) and row ``a``
    becomes exactly zero. No column is removed, so no variance is taken away; the
    factor stays that of an estimator's error, never below the optimum.

    When ``accepted`` has room, row ``a`` of the ``c``-th column used is recorded there and
    its pivot over its scale in ``ratio``, and ``fixed[a]`` is the number of columns used
    when row ``a`` was eliminated (``-1``: not eliminated); the replay estimators need
    all three, the covariance recursions pass empty arrays. ``coef`` is work space
    (``rows``).
    """
    A, H, g0 = sy.A, sy.H, sy.gain0
    n = A.shape[0]
    cols = M.shape[1]
    record = accepted.shape[0] > 0
    if record:
        for a in range(q):
            fixed[a] = -1
    c = 0
    for a in range(q):
        if c >= cols:
            break
        total = 0.0
        for j in range(cols):
            total += M[a, j] * M[a, j]
        resid = 0.0
        for j in range(c, cols):
            resid += M[a, j] * M[a, j]
        ref = total if total > sy.scale[a] else sy.scale[a]
        if resid > tol * ref and resid > 0.0:
            _householder_row(M, a, c, a + 1, rows, v)
            if record:
                accepted[c] = a
                ratio[c] = resid / ref
            c += 1
            continue
        if resid == 0.0:
            continue
        own = 0.0
        for l in range(n):
            own += H[a, l] * g0[l, a]
        if own == 0.0:
            continue  # a row without prior variance: nothing to fix it by
        for r in range(a + 1, rows):
            coef[r] = 0.0
        for b in range(a + 1, q):
            acc = 0.0
            for l in range(n):
                acc += H[b, l] * g0[l, a]
            coef[b] = acc
        for i in range(n):
            acc = 0.0
            for l in range(n):
                acc += A[i, l] * g0[l, a]
            coef[q + i] = acc
            coef[q + n + i] = g0[i, a]
        last = q + 2 * n if rows > q + 2 * n else rows
        for r in range(a + 1, last):
            k = coef[r]
            if k != 0.0:
                for j in range(c, cols):
                    M[r, j] -= k * M[a, j]
        for j in range(c, cols):
            M[a, j] = 0.0
        if record:
            fixed[a] = c
    return c


@kernel(error_model="numpy")
def triangularise(
    M: FloatArray, q: int, n: int, c: int, rows: int, v: FloatArray
) -> None:  # pragma: no cover
    """Triangularise ``Zp`` (rows ``q:q+n``, columns ``c:``) into the next factor, the
    rows below (``Zf``, the probe) reflected along."""
    cols = M.shape[1]
    for i in range(n):
        col = c + i
        if col >= cols:
            break
        _householder_row(M, q + i, col, q + i + 1, rows, v)


@kernel(error_model="numpy")
def change_of(P: FloatArray, Pprev: FloatArray) -> tuple[float, float]:  # pragma: no cover
    """``max |P - Pprev|`` and ``max |P|`` (entrywise): the convergence test's terms."""
    n = P.shape[0]
    change = 0.0
    big = 0.0
    for i in range(n):
        for j in range(n):
            d = abs(P[i, j] - Pprev[i, j])
            if d > change:
                change = d
            if abs(P[i, j]) > big:
                big = abs(P[i, j])
    return change, big


@kernel(error_model="numpy")
def next_factor(
    M: FloatArray, q: int, c: int, U: FloatArray, P: FloatArray, Pprev: FloatArray
) -> None:  # pragma: no cover
    """``U`` of the next step (``Zp``'s first ``n`` columns from ``c``, zero past the
    last), and ``Pprev = P``."""
    n = U.shape[0]
    cols = M.shape[1]
    for i in range(n):
        for j in range(n):
            col = c + j
            U[i, j] = M[q + i, col] if col < cols else 0.0
            Pprev[i, j] = P[i, j]


@kernel(error_model="numpy")
def window_step(
    V: FloatArray,
    G: FloatArray,
    s: int,
    M: FloatArray,
    probe_row: int,
    first: int,
    c: int,
    close: bool,
    Ps: FloatArray,
    W: FloatArray,
) -> None:  # pragma: no cover
    """Map the rows ``V[s]`` (``n_c x n``) of window ``s`` by the step (``W = V[s] Th_top``,
    columns ``first:``; the covariance needs ``c:``, the replay's estimate ``0:c`` too); on
    ``close`` write ``Ps = G[s] + W[:, c:] W[:, c:]^T``, else keep ``W[:, c:c+n]`` in
    ``V[s]`` and add the Gram matrix of ``W[:, c+n:]`` to ``G[s]``."""
    _, nc, n = V.shape
    cols = M.shape[1]
    for i in range(nc):
        for j in range(first, cols):
            acc = 0.0
            for l in range(n):
                acc += V[s, i, l] * M[probe_row + l, j]
            W[i, j] = acc
    if close:
        for i in range(nc):
            for j in range(i + 1):
                acc = G[s, i, j]
                for l in range(c, cols):
                    acc += W[i, l] * W[j, l]
                Ps[i, j] = acc
                Ps[j, i] = acc
        return
    for i in range(nc):
        for j in range(n):
            col = c + j
            V[s, i, j] = W[i, col] if col < cols else 0.0
    if c + n < cols:
        for i in range(nc):
            for j in range(i + 1):
                acc = 0.0
                for l in range(c + n, cols):
                    acc += W[i, l] * W[j, l]
                G[s, i, j] += acc
                if i != j:
                    G[s, j, i] += acc


@kernel(error_model="numpy")
def tap_recursion(
    sy: TapSystem, rule: TapRule, U0: FloatArray, out: TapOutputs
) -> tuple[int, int, int]:  # pragma: no cover - compiled; tested against the numpy twin
    """Predictor, filter and fixed-lag smoother covariances from ``P(0) = U0 U0^T``.

    See :func:`confaudit.maths.taprecursion.tap_recursion` for the contract. Returns the
    first ``k`` from which ``P(k)`` is constant (``-1``: not within the horizon), the
    last ``k`` of the predictor and filter written (``conv``, or the horizon) and the
    last smoothed ``k`` written (``-1``: none); later entries are not written.
    """
    c0, c1, steps, lag, smooth_steps, rtol, patience, tol, trace_rtol, floor, stop = rule
    n = sy.A.shape[0]
    q = sy.H.shape[0]
    nc = c1 - c0
    cols = n + sy.L_xi.shape[1]
    use_smooth = smooth_steps >= 0
    slots = lag + 1 if use_smooth else 1
    M = np.zeros((q + 3 * n, cols))
    v = np.zeros(cols)
    no_rows = np.empty(0, np.int64)  # condition_rows records nothing here
    no_ratio = np.empty(0)
    coef = np.zeros(q + 3 * n)
    U = U0.copy()
    P = np.empty((n, n))
    Pprev = np.empty((n, n))
    Pf = np.empty((n, n))
    Ps = np.zeros((nc, nc))
    Wk = np.zeros((nc, cols))
    V = np.zeros((slots, nc, n))
    G = np.zeros((slots, nc, nc))
    start = np.full(slots, -1)
    k_end = steps
    if use_smooth and smooth_steps + lag > k_end:
        k_end = smooth_steps + lag
    streak = 0
    conv = -1
    last = -1
    steady = -1
    opening = use_smooth
    smoothed = -1
    c = 0
    t = 0
    while True:
        main = last < 0
        gram(U, 0, n, 0, P, False)  # P = U U^T
        if main and t > 0:
            change, big = change_of(P, Pprev)
            tr = 0.0
            tr_prev = 0.0
            for i in range(c0, c1):
                tr += P[i, i]
                tr_prev += Pprev[i, i]
            ref = abs(tr) if abs(tr) > floor else floor
            quiet = change <= rtol * big and abs(tr - tr_prev) <= trace_rtol * ref
            streak = streak + 1 if quiet else 0
            if streak >= patience:
                conv = t
        is_last = main and (conv >= 0 or t >= k_end)
        if is_last:
            last = t
        if use_smooth and ((main and opening and t <= smooth_steps) or is_last):
            s = t % slots
            start[s] = t
            for i in range(nc):
                for j in range(n):
                    V[s, i, j] = U[c0 + i, j]
                for j in range(nc):
                    G[s, i, j] = 0.0
            if is_last:
                steady = s
        rows = q + 3 * n if use_smooth else q + 2 * n
        pre_array(sy, U, use_smooth, M)
        c = condition_rows(M, q, rows, sy, tol, v, coef, no_rows, no_ratio, no_rows)
        gram(M, q + n, n, c, Pf, False)
        if main and t <= steps:
            out.pred[t] = _trace_diag(P, c0, c1, out.pred_diag, t)
            out.filt[t] = _trace_diag(Pf, c0, c1, out.filt_diag, t)
            if stop >= 0.0 and out.filt[t] <= stop:
                # the smoother's leak time is at most the filter's: no later window needed
                opening = False
        if is_last:
            for i in range(n):
                for j in range(n):
                    out.final_pred[i, j] = P[i, j]
                    out.final_filt[i, j] = Pf[i, j]
        triangularise(M, q, n, c, rows, v)
        if use_smooth:
            for s in range(slots):
                if start[s] < 0:
                    continue
                close = t - start[s] == lag
                window_step(V, G, s, M, q + 2 * n, c, c, close, Ps, Wk)
                if not close:
                    continue
                kk = start[s]
                if kk <= smooth_steps and kk == smoothed + 1:
                    tr = 0.0
                    for i in range(nc):
                        tr += Ps[i, i]
                        if out.smooth_diag.shape[0] > 0:
                            out.smooth_diag[kk, i] = Ps[i, i]
                    out.smooth[kk] = tr
                    smoothed = kk
                if s == steady:
                    for i in range(nc):
                        for j in range(nc):
                            out.final_smooth[i, j] = Ps[i, j]
                    steady = -2
                start[s] = -1
        if last >= 0 and (not use_smooth or steady == -2):
            break
        next_factor(M, q, c, U, P, Pprev)
        t += 1
    return conv, last, smoothed


# --- twins: each ``acc += a * b`` of a loop above as one whole-array operation per term,
# in the same order of the summed index (the same roundings), or as Python floats.


def _sum_of_products(start: FloatArray, left: FloatArray, right: FloatArray) -> FloatArray:
    """``start[i, j] + left[i, 0] * right[0, j] + left[i, 1] * right[1, j] + ...``, added
    left to right (``acc += left[i, l] * right[l, j]`` over ``l``: every product at once,
    then ``np.add.accumulate`` over ``l``, which adds in that order)."""
    if left.shape[1] == 0:
        return start
    products = left[:, :, None] * right[None, :, :]
    np.add(start, products[:, 0, :], out=products[:, 0, :])
    result: FloatArray = np.add.accumulate(products, axis=1)[:, -1, :]
    return result


def _lower_gram(X: FloatArray, start: FloatArray) -> FloatArray:
    """``start[i, j] + X[i, 0] X[j, 0] + X[i, 1] X[j, 1] + ...`` (the kernels' ``i >= j``
    order of the factors; only the lower triangle is read)."""
    return _sum_of_products(start, X, X.T)


@functools.cache
def _lower_indices(n: int) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Rows and columns of the lower triangle of ``n x n``, then of its strict part."""
    il, jl = np.tril_indices(n)
    io, jo = np.tril_indices(n, -1)
    return il, jl, io, jo


def _write_symmetric(out: FloatArray, acc: FloatArray, add: bool) -> None:
    """``out[i, j] (+)= acc[i, j]`` and ``out[j, i] (+)= acc[i, j]`` for ``i >= j``."""
    il, jl, io, jo = _lower_indices(acc.shape[0])
    v = acc[il, jl]
    if add:
        out[il, jl] += v
        out[jo, io] += acc[io, jo]
    else:
        out[il, jl] = v
        out[jl, il] = v


def _sum_of_squares(values: list[float]) -> float:
    acc = 0.0
    for x in values:
        acc += x * x
    return acc


def _reflect(block: FloatArray, w: FloatArray, beta: float) -> None:
    """Each row ``b`` of ``block`` with ``d = beta * (0.0 + b_0 w_0 + b_1 w_1 + ...)``
    (added left to right: ``np.add.accumulate``) nonzero becomes ``b - d w``."""
    products = block * w
    np.add(0.0, products[:, 0], out=products[:, 0])
    dot = np.add.accumulate(products, axis=1)[:, -1] * beta
    moved = dot != 0.0
    if moved.all():
        block -= dot[:, None] * w
    else:
        block[moved] = block[moved] - dot[moved, None] * w


@_householder_row.twin
def _householder_row_twin(
    M: FloatArray, i: int, c: int, first: int, last: int, v: FloatArray
) -> float:
    cols = M.shape[1]
    row = M[i, c:].tolist()
    alpha = math.sqrt(_sum_of_squares(row))  # a sum of squares: never below zero
    if alpha == 0.0:
        return 0.0
    x0 = row[0] if row else 0.0
    s = -alpha if x0 >= 0.0 else alpha
    v[c:] = M[i, c:]
    v[c] = x0 - s
    vv = _sum_of_squares(v[c:].tolist())
    if vv == 0.0:
        return s
    beta = 2.0 / vv
    if c < cols and first < last:
        w = v[c:cols]
        if i < first or i >= last:
            _reflect(M[first:last, c:], w, beta)  # a view: reflected in place
        else:
            rows = np.array([r for r in range(first, last) if r != i], dtype=np.int64)
            block = M[rows, c:]
            _reflect(block, w, beta)
            M[rows, c:] = block
    M[i, c] = s
    M[i, c + 1 :] = 0.0
    return s


@gram.twin
def _gram_twin(M: FloatArray, row: int, n: int, c: int, out: FloatArray, add: bool) -> None:
    X = M[row : row + n, c:]
    _write_symmetric(out, _lower_gram(X, np.zeros((n, n))), add)


@pre_array.twin
def _pre_array_twin(sy: TapSystem, U: FloatArray, probe: bool, M: FloatArray) -> None:
    A, L_xi, H, L_v = sy.A, sy.L_xi, sy.H, sy.L_v
    n = A.shape[0]
    q = H.shape[0]
    r = L_xi.shape[1]
    M[:q, :n] = _sum_of_products(np.zeros((q, n)), H, U)
    M[:q, n : n + r] = L_v
    M[q : q + n, :n] = _sum_of_products(np.zeros((n, n)), A, U)
    M[q + n : q + 2 * n, :n] = U
    M[q : q + n, n : n + r] = L_xi
    M[q + n : q + 2 * n, n : n + r] = 0.0
    if probe:
        M[q + 2 * n : q + 3 * n, : n + r] = np.eye(n, n + r)


@next_factor.twin
def _next_factor_twin(
    M: FloatArray, q: int, c: int, U: FloatArray, P: FloatArray, Pprev: FloatArray
) -> None:
    n = U.shape[0]
    k = max(0, min(n, M.shape[1] - c))
    U[:, :k] = M[q : q + n, c : c + k]
    U[:, k:] = 0.0
    Pprev[:, :] = P


@window_step.twin
def _window_step_twin(
    V: FloatArray,
    G: FloatArray,
    s: int,
    M: FloatArray,
    probe_row: int,
    first: int,
    c: int,
    close: bool,
    Ps: FloatArray,
    W: FloatArray,
) -> None:
    _, nc, n = V.shape
    cols = M.shape[1]
    W[:, first:cols] = _sum_of_products(
        np.zeros((nc, max(cols - first, 0))), V[s], M[probe_row : probe_row + n, first:cols]
    )
    if close:
        _write_symmetric(Ps, _lower_gram(W[:, c:cols], G[s]), False)
        return
    k = max(0, min(n, cols - c))
    V[s, :, :k] = W[:, c : c + k]
    V[s, :, k:] = 0.0
    if c + n < cols:
        _write_symmetric(G[s], _lower_gram(W[:, c + n : cols], np.zeros((nc, nc))), True)
