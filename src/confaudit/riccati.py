"""The attacker's Riccati recursion, eq. (6), started at ``Sigma0`` (Section 3.1).

::

    Lz(k)      = Az Sz(k) Cz^T (Cz Sz(k) Cz^T + R)^-1
    Sz(k+1)    = (Az - Lz Cz) Sz(k) (Az - Lz Cz)^T + Q + Lz R Lz^T

The Joseph form above equals eq. (6) in exact arithmetic and keeps ``Sz`` PSD in
floating point; ``Sz`` is re-symmetrised every step because the unstable ``Ac``
block of an unstable controller amplifies rounding asymmetry until it overflows.

The gain never becomes exactly constant (it settles into a one-ulp cycle), so the
recursion is declared converged when the relative change of ``Sz`` stays below
``rtol`` for ``patience`` consecutive steps; from there on ``Sz`` is constant.

Two engines compute the same thing: a numba kernel (explicit loops, ``cache=True``)
and a plain numpy loop that serves as the reference and the fallback.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np

from confaudit._validate import FloatArray, frozen

Backend = Literal["numba", "numpy"]

#: Relative change of ``Sz`` per step below which the recursion counts as converged.
DEFAULT_RTOL = 4.0 * float(np.finfo(np.float64).eps)
#: Consecutive steps the change must stay below ``rtol``.
DEFAULT_PATIENCE = 3


@dataclass(frozen=True, eq=False)
class RiccatiSequence:
    """Result of the recursion over ``steps`` steps.

    Attributes
    ----------
    trace_c
        ``tr Sc(k)`` for ``k = 0..steps`` (controller block of ``Sz(k)``).
    diag_c
        ``diag Sc(k)`` for ``k = 0..steps`` (shape ``(steps+1, n_c)``), when requested.
    final
        ``Sz(steps)`` (equal to the converged value once converged).
    converged_at
        First ``k`` from which ``Sz(k)`` is taken as constant, or ``None``.
    gain
        ``Lz`` computed from ``final``.
    """

    trace_c: FloatArray
    diag_c: FloatArray | None
    final: FloatArray
    converged_at: int | None
    gain: FloatArray

    @property
    def steps(self) -> int:
        return int(self.trace_c.shape[0]) - 1


def recursion(
    Az: FloatArray,
    Cz: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    Sigma0: FloatArray,
    steps: int,
    controller_block: slice,
    *,
    store_diag: bool = False,
    rtol: float = DEFAULT_RTOL,
    patience: int = DEFAULT_PATIENCE,
    backend: Backend = "numba",
) -> RiccatiSequence:
    """Run eq. (6) for ``steps`` steps from ``Sigma0`` (see module docstring)."""
    if steps < 0:
        raise ValueError("steps must be >= 0")
    c0, c1 = controller_block.start or 0, controller_block.stop
    n_c = c1 - c0
    trace = np.empty(steps + 1)
    diag = np.empty((steps + 1, n_c)) if store_diag else np.empty((0, n_c))
    args = (
        np.ascontiguousarray(Az, dtype=np.float64),
        np.ascontiguousarray(Cz, dtype=np.float64),
        np.ascontiguousarray(Q, dtype=np.float64),
        np.ascontiguousarray(R, dtype=np.float64),
        np.array(Sigma0, dtype=np.float64),
        steps,
        c0,
        c1,
        float(rtol),
        int(patience),
        trace,
        diag,
    )
    if backend == "numba":
        final, conv = _kernel_numba(*args)
    else:
        final, conv = _kernel_numpy(*args)
    return RiccatiSequence(
        trace_c=frozen(trace),
        diag_c=frozen(diag) if store_diag else None,
        final=frozen(final),
        converged_at=None if conv < 0 else int(conv),
        gain=frozen(predictor_gain(final, Az, Cz, R)),
    )


def predictor_gain(Sigma: FloatArray, Az: FloatArray, Cz: FloatArray, R: FloatArray) -> FloatArray:
    """``Lz = Az Sigma Cz^T (Cz Sigma Cz^T + R)^-1`` (the gain of eq. 5)."""
    ASC = Az @ Sigma @ Cz.T
    return np.asarray(np.linalg.solve((Cz @ Sigma @ Cz.T + R).T, ASC.T).T, dtype=np.float64)


def _kernel_numpy(
    Az: FloatArray,
    Cz: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    S: FloatArray,
    steps: int,
    c0: int,
    c1: int,
    rtol: float,
    patience: int,
    trace: FloatArray,
    diag: FloatArray,
) -> tuple[FloatArray, int]:
    store = diag.shape[0] > 0
    trace[0] = np.trace(S[c0:c1, c0:c1])
    if store:
        diag[0] = np.diag(S)[c0:c1]
    streak = 0
    for k in range(steps):
        K = predictor_gain(S, Az, Cz, R)
        F = Az - K @ Cz
        new = F @ S @ F.T + Q + K @ R @ K.T
        new = 0.5 * (new + new.T)
        change = np.max(np.abs(new - S))
        scale = np.max(np.abs(new))
        S = new
        trace[k + 1] = np.trace(S[c0:c1, c0:c1])
        if store:
            diag[k + 1] = np.diag(S)[c0:c1]
        streak = streak + 1 if change <= rtol * scale else 0
        if streak >= patience:
            trace[k + 2 :] = trace[k + 1]
            if store:
                diag[k + 2 :] = diag[k + 1]
            return S, k + 1
    return S, -1


@numba.njit(cache=True, nogil=True)
def _kernel_numba(
    Az: FloatArray,
    Cz: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    S: FloatArray,
    steps: int,
    c0: int,
    c1: int,
    rtol: float,
    patience: int,
    trace: FloatArray,
    diag: FloatArray,
) -> tuple[FloatArray, int]:  # pragma: no cover - compiled; tested against _kernel_numpy
    n = Az.shape[0]
    m = Cz.shape[0]
    store = diag.shape[0] > 0
    AS = np.empty((n, n))
    ASC = np.empty((n, m))
    CS = np.empty((m, n))
    Sy = np.empty((m, m))
    Lc = np.empty((m, m))
    K = np.empty((n, m))
    F = np.empty((n, n))
    FS = np.empty((n, n))
    KR = np.empty((n, m))
    new = np.empty((n, n))
    tr = 0.0
    for i in range(c0, c1):
        tr += S[i, i]
        if store:
            diag[0, i - c0] = S[i, i]
    trace[0] = tr
    streak = 0
    for k in range(steps):
        # AS = Az S, ASC = AS Cz^T, CS = Cz S, Sy = CS Cz^T + R
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for l in range(n):
                    acc += Az[i, l] * S[l, j]
                AS[i, j] = acc
        for i in range(n):
            for j in range(m):
                acc = 0.0
                for l in range(n):
                    acc += AS[i, l] * Cz[j, l]
                ASC[i, j] = acc
        for i in range(m):
            for j in range(n):
                acc = 0.0
                for l in range(n):
                    acc += Cz[i, l] * S[l, j]
                CS[i, j] = acc
        for i in range(m):
            for j in range(m):
                acc = R[i, j]
                for l in range(n):
                    acc += CS[i, l] * Cz[j, l]
                Sy[i, j] = acc
        # Cholesky Sy = Lc Lc^T, then K = ASC Sy^-1 row by row (Sy symmetric PD)
        for i in range(m):
            for j in range(i + 1):
                acc = 0.5 * (Sy[i, j] + Sy[j, i])
                for l in range(j):
                    acc -= Lc[i, l] * Lc[j, l]
                if i == j:
                    Lc[i, i] = np.sqrt(acc)
                else:
                    Lc[i, j] = acc / Lc[j, j]
        for r in range(n):
            for i in range(m):  # forward: Lc t = ASC[r]
                acc = ASC[r, i]
                for l in range(i):
                    acc -= Lc[i, l] * K[r, l]
                K[r, i] = acc / Lc[i, i]
            for i in range(m - 1, -1, -1):  # backward: Lc^T k = t
                acc = K[r, i]
                for l in range(i + 1, m):
                    acc -= Lc[l, i] * K[r, l]
                K[r, i] = acc / Lc[i, i]
        # F = Az - K Cz, F S = AS - K CS; new = F S F^T + Q + (K R) K^T (Joseph form),
        # only the lower triangle: mirroring it is the re-symmetrisation
        for i in range(n):
            for j in range(n):
                acc = Az[i, j]
                acc2 = AS[i, j]
                for l in range(m):
                    acc -= K[i, l] * Cz[l, j]
                    acc2 -= K[i, l] * CS[l, j]
                F[i, j] = acc
                FS[i, j] = acc2
            for a in range(m):
                acc = 0.0
                for b in range(m):
                    acc += K[i, b] * R[b, a]
                KR[i, a] = acc
        for i in range(n):
            for j in range(i + 1):
                acc = Q[i, j]
                for l in range(n):
                    acc += FS[i, l] * F[j, l]
                for a in range(m):
                    acc += KR[i, a] * K[j, a]
                new[i, j] = acc
        change = 0.0
        scale = 0.0
        for i in range(n):
            for j in range(i + 1):
                v = new[i, j]
                d = abs(v - S[i, j])
                if d > change:
                    change = d
                if abs(v) > scale:
                    scale = abs(v)
                S[i, j] = v
                S[j, i] = v
        tr = 0.0
        for i in range(c0, c1):
            tr += S[i, i]
            if store:
                diag[k + 1, i - c0] = S[i, i]
        trace[k + 1] = tr
        if change <= rtol * scale:
            streak += 1
        else:
            streak = 0
        if streak >= patience:
            for kk in range(k + 2, steps + 1):
                trace[kk] = tr
                if store:
                    for i in range(c0, c1):
                        diag[kk, i - c0] = S[i, i]
            return S, k + 1
    return S, -1
