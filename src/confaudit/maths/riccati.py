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

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from confaudit._jit import kernel
from confaudit._validate import FloatArray, frozen
from confaudit.maths import _riccati_kernels as kern

Backend = Literal["numba", "numpy"]

#: Relative change of ``Sz`` per step below which the recursion counts as converged.
DEFAULT_RTOL = 4.0 * float(np.finfo(np.float64).eps)
#: Consecutive steps the change must stay below ``rtol``.
DEFAULT_PATIENCE = 3
#: Wall time of one block of the kernel: the longest wait for a stop signal.
BLOCK_SECONDS = 0.1
#: Steps of the first block (later blocks are sized from its time).
FIRST_BLOCK = 256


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
    """Run eq. (6) for ``steps`` steps from ``Sigma0`` (see module docstring).

    The kernel runs in blocks of about :data:`BLOCK_SECONDS` each, so that a stop signal
    (Ctrl-C, SIGTERM) is handled between two blocks, never waits for the whole horizon.
    """
    if steps < 0:
        raise ValueError("steps must be >= 0")
    c0, c1 = controller_block.start or 0, controller_block.stop
    n_c = c1 - c0
    trace = np.empty(steps + 1)
    diag = np.empty((steps + 1, n_c)) if store_diag else np.empty((0, n_c))
    S = np.array(Sigma0, dtype=np.float64)
    trace[0] = float(np.trace(S[c0:c1, c0:c1]))
    if store_diag:
        diag[0] = np.diag(S)[c0:c1]
    fixed = (
        np.ascontiguousarray(Az, dtype=np.float64),
        np.ascontiguousarray(Cz, dtype=np.float64),
        np.ascontiguousarray(Q, dtype=np.float64),
        np.ascontiguousarray(R, dtype=np.float64),
    )
    run_block = _kernel_numba if backend == "numba" else _kernel_numpy
    conv, streak, k0, size = -1, 0, 0, FIRST_BLOCK
    while k0 < steps and conv < 0:
        k1 = min(steps, k0 + size)
        began = time.perf_counter()
        S, conv, streak = run_block(
            *fixed, S, k0, k1, c0, c1, float(rtol), int(patience), streak, trace, diag
        )
        # the next block takes about BLOCK_SECONDS, whatever the size of the system
        took = max(time.perf_counter() - began, 1e-6)
        size = int(min(max(size * BLOCK_SECONDS / took, FIRST_BLOCK), 4 * size))
        k0 = k1
    return RiccatiSequence(
        trace_c=frozen(trace),
        diag_c=frozen(diag) if store_diag else None,
        final=frozen(S),
        converged_at=None if conv < 0 else int(conv),
        gain=frozen(predictor_gain(S, Az, Cz, R)),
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
    k0: int,
    k1: int,
    c0: int,
    c1: int,
    rtol: float,
    patience: int,
    streak: int,
    trace: FloatArray,
    diag: FloatArray,
) -> tuple[FloatArray, int, int]:
    """Steps ``k0 .. k1 - 1`` from ``S = Sz(k0)``: ``(Sz(k1), converged_at or -1, streak)``."""
    store = diag.shape[0] > 0
    for k in range(k0, k1):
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
            return S, k + 1, streak
    return S, -1, streak


@kernel(error_model="numpy")
def _kernel_numba(
    Az: FloatArray,
    Cz: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    S: FloatArray,
    k0: int,
    k1: int,
    c0: int,
    c1: int,
    rtol: float,
    patience: int,
    streak: int,
    trace: FloatArray,
    diag: FloatArray,
) -> tuple[FloatArray, int, int]:  # pragma: no cover - compiled; tested against _kernel_numpy
    n = Az.shape[0]
    m = Cz.shape[0]
    steps = trace.shape[0] - 1
    store = diag.shape[0] > 0
    AS, CS, Sy, Lc, K, F, FS, KR, new = kern.workspace(n, m)
    for k in range(k0, k1):
        kern.matmul(Az, S, AS)
        kern.innovation_covariance(Cz, S, R, CS, Sy)
        kern.cholesky(Sy, Lc)
        kern.gain(AS, Cz, Lc, K)
        kern.joseph_factors(Az, Cz, R, K, AS, CS, F, FS, KR)
        change, scale = kern.joseph_update(Q, F, FS, K, KR, S, new)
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
            return S, k + 1, streak
    return S, -1, streak


@_kernel_numba.twin
def _kernel_twin(
    Az: FloatArray,
    Cz: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    S: FloatArray,
    k0: int,
    k1: int,
    c0: int,
    c1: int,
    rtol: float,
    patience: int,
    streak: int,
    trace: FloatArray,
    diag: FloatArray,
) -> tuple[FloatArray, int, int]:
    """The kernel's steps through the step kernels' twins; the constant tail after
    convergence written as whole slices (the kernel's loop over the horizon)."""
    n = Az.shape[0]
    m = Cz.shape[0]
    store = diag.shape[0] > 0
    AS, CS, Sy, Lc, K, F, FS, KR, new = kern.workspace(n, m)
    for k in range(k0, k1):
        kern.matmul(Az, S, AS)
        kern.innovation_covariance(Cz, S, R, CS, Sy)
        kern.cholesky(Sy, Lc)
        kern.gain(AS, Cz, Lc, K)
        kern.joseph_factors(Az, Cz, R, K, AS, CS, F, FS, KR)
        change, scale = kern.joseph_update(Q, F, FS, K, KR, S, new)
        tr = 0.0
        for i in range(c0, c1):
            tr += S[i, i]
        if store:
            diag[k + 1] = S.diagonal()[c0:c1]
        trace[k + 1] = tr
        if change <= rtol * scale:
            streak += 1
        else:
            streak = 0
        if streak >= patience:
            trace[k + 2 :] = tr
            if store:
                diag[k + 2 :] = S.diagonal()[c0:c1]
            return S, k + 1, streak
    return S, -1, streak
