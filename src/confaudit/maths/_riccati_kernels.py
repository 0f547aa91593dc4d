"""numba building blocks of one step of the attacker's Riccati recursion (eq. 6).

Shared by :mod:`confaudit.maths.riccati` (the covariance alone) and
:mod:`confaudit.maths.estimators._replay_kernels` (covariance and estimate together), so that both
compute ``Sigma(k)`` in the same summation order — to the bit — and therefore agree on
the step at which the one-ulp cycle counts as converged. Explicit loops over small dense
matrices; the caller owns every work array (no allocation per step).

One step, in Joseph form (``K`` the gain of eq. 5)::

    Sy = Cz S Cz^T + R = Lc Lc^T,   K = Az S Cz^T Sy^-1,
    S+ = F S F^T + Q + K R K^T,     F = Az - K Cz,   F S = Az S - K (Cz S)
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt

from confaudit._jit import kernel
from confaudit._validate import FloatArray


@kernel(error_model="numpy")
def workspace(
    n: int, m: int
) -> tuple[
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
]:  # pragma: no cover
    """The work arrays of one step: ``AS, CS, Sy, Lc, K, F, FS, KR, new``."""
    return (
        np.empty((n, n)),
        np.empty((m, n)),
        np.empty((m, m)),
        np.empty((m, m)),
        np.empty((n, m)),
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty((n, m)),
        np.empty((n, n)),
    )


@kernel(error_model="numpy")
def matmul(A: FloatArray, B: FloatArray, out: FloatArray) -> None:  # pragma: no cover
    """``out = A B``."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            acc = 0.0
            for l in range(A.shape[1]):
                acc += A[i, l] * B[l, j]
            out[i, j] = acc


@kernel(error_model="numpy")
def innovation_covariance(
    Cz: FloatArray, S: FloatArray, R: FloatArray, CS: FloatArray, Sy: FloatArray
) -> None:  # pragma: no cover
    """``CS = Cz S`` and ``Sy = Cz S Cz^T + R``."""
    matmul(Cz, S, CS)
    n = S.shape[0]
    m = Cz.shape[0]
    for i in range(m):
        for j in range(m):
            acc = R[i, j]
            for l in range(n):
                acc += CS[i, l] * Cz[j, l]
            Sy[i, j] = acc


@kernel(error_model="numpy")
def cholesky(M: FloatArray, Lc: FloatArray) -> None:  # pragma: no cover
    """Lower Cholesky factor of the symmetric part of ``M`` (PD: ``M >= R > 0`` here)."""
    m = M.shape[0]
    for i in range(m):
        for j in range(i + 1):
            acc = 0.5 * (M[i, j] + M[j, i])
            for l in range(j):
                acc -= Lc[i, l] * Lc[j, l]
            if i == j:
                Lc[i, i] = np.sqrt(acc)
            else:
                Lc[i, j] = acc / Lc[j, j]
        for j in range(i + 1, m):
            Lc[i, j] = 0.0


@kernel(error_model="numpy")
def gain(AS: FloatArray, Cz: FloatArray, Lc: FloatArray, K: FloatArray) -> None:  # pragma: no cover
    """``K = (Az S) Cz^T Sy^-1``, row by row through the Cholesky factor ``Lc`` of ``Sy``."""
    n = AS.shape[0]
    m = Cz.shape[0]
    for row in range(n):
        for i in range(m):  # forward: Lc t = (AS Cz^T)[row]
            acc = 0.0
            for l in range(n):
                acc += AS[row, l] * Cz[i, l]
            for l in range(i):
                acc -= Lc[i, l] * K[row, l]
            K[row, i] = acc / Lc[i, i]
        for i in range(m - 1, -1, -1):  # backward: Lc^T k = t
            acc = K[row, i]
            for l in range(i + 1, m):
                acc -= Lc[l, i] * K[row, l]
            K[row, i] = acc / Lc[i, i]


@kernel(error_model="numpy")
def joseph_factors(
    Az: FloatArray,
    Cz: FloatArray,
    R: FloatArray,
    K: FloatArray,
    AS: FloatArray,
    CS: FloatArray,
    F: FloatArray,
    FS: FloatArray,
    KR: FloatArray,
) -> None:  # pragma: no cover
    """``F = Az - K Cz``, ``F S = AS - K CS`` and ``K R`` for the Joseph update."""
    n = Az.shape[0]
    m = Cz.shape[0]
    for i in range(n):
        for j in range(n):
            acc = Az[i, j]
            acc2 = AS[i, j]
            for a in range(m):
                acc -= K[i, a] * Cz[a, j]
                acc2 -= K[i, a] * CS[a, j]
            F[i, j] = acc
            FS[i, j] = acc2
        for a in range(m):
            acc = 0.0
            for b in range(m):
                acc += K[i, b] * R[b, a]
            KR[i, a] = acc


@kernel(error_model="numpy")
def joseph_update(
    Q: FloatArray,
    F: FloatArray,
    FS: FloatArray,
    K: FloatArray,
    KR: FloatArray,
    S: FloatArray,
    new: FloatArray,
) -> tuple[float, float]:  # pragma: no cover
    """``S <- F S F^T + Q + (K R) K^T`` in place; returns ``(max|change|, max|S+|)``.

    Only the lower triangle is computed and then mirrored: that is the re-symmetrisation
    that keeps an unstable controller block from amplifying rounding asymmetry.
    """
    n = S.shape[0]
    m = K.shape[1]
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
    return change, scale


# --- twins: the same sums over whole rows and columns at once, each ``acc += a * b`` of a
# loop above one whole-array operation in the same order of ``l`` (the same roundings).


def _sum_of_products(start: FloatArray, left: FloatArray, right: FloatArray) -> FloatArray:
    """``start[i, j] + left[i, 0] * right[0, j] + left[i, 1] * right[1, j] + ...``,
    added left to right."""
    acc = start
    for l in range(left.shape[1]):
        acc = acc + left[:, l, None] * right[None, l, :]
    return acc


@matmul.twin
def _matmul_twin(A: FloatArray, B: FloatArray, out: FloatArray) -> None:
    out[:] = _sum_of_products(np.zeros((A.shape[0], B.shape[1])), A, B)


@innovation_covariance.twin
def _innovation_covariance_twin(
    Cz: FloatArray, S: FloatArray, R: FloatArray, CS: FloatArray, Sy: FloatArray
) -> None:
    _matmul_twin(Cz, S, CS)
    Sy[:] = _sum_of_products(R, CS, Cz.T)


@gain.twin
def _gain_twin(AS: FloatArray, Cz: FloatArray, Lc: FloatArray, K: FloatArray) -> None:
    n, m = AS.shape[0], Cz.shape[0]
    for i in range(m):
        acc = np.zeros(n)
        for l in range(n):
            acc = acc + AS[:, l] * Cz[i, l]
        for l in range(i):
            acc = acc - Lc[i, l] * K[:, l]
        K[:, i] = acc / Lc[i, i]
    for i in range(m - 1, -1, -1):
        acc = K[:, i].copy()
        for l in range(i + 1, m):
            acc = acc - Lc[l, i] * K[:, l]
        K[:, i] = acc / Lc[i, i]


@joseph_factors.twin
def _joseph_factors_twin(
    Az: FloatArray,
    Cz: FloatArray,
    R: FloatArray,
    K: FloatArray,
    AS: FloatArray,
    CS: FloatArray,
    F: FloatArray,
    FS: FloatArray,
    KR: FloatArray,
) -> None:
    f, fs = Az, AS
    for a in range(Cz.shape[0]):
        f = f - K[:, a, None] * Cz[None, a, :]
        fs = fs - K[:, a, None] * CS[None, a, :]
    F[:] = f
    FS[:] = fs
    KR[:] = _sum_of_products(np.zeros(KR.shape), K, R)


@functools.cache
def _lower(n: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """The lower triangle's rows and columns of ``n x n`` (one per size, read only)."""
    return np.tril_indices(n)


@joseph_update.twin
def _joseph_update_twin(
    Q: FloatArray,
    F: FloatArray,
    FS: FloatArray,
    K: FloatArray,
    KR: FloatArray,
    S: FloatArray,
    new: FloatArray,
) -> tuple[float, float]:
    full = _sum_of_products(_sum_of_products(Q, FS, F.T), KR, K.T)
    lower = _lower(S.shape[0])
    v = full[lower]
    new[lower] = v
    # the kernel's running maxima start at 0.0 and pass over NaN (``d > change`` is false)
    change = float(np.fmax.reduce(np.abs(v - S[lower]), initial=0.0))
    scale = float(np.fmax.reduce(np.abs(v), initial=0.0))
    S[lower] = v
    S.T[lower] = v
    return change, scale
