"""The augmented-system recursion of a mismatched attacker (see :mod:`confaudit.maths.mismatch`).

One step of the truth ``z`` and the attacker's estimate ``z^`` in error coordinates
``w = [z; x^; e_c]`` (``e_c = xc - xc^``), for an attacker step ``z^+ = F z^ + G y``::

    w+ = Aw w + Ew n,   n = [w; v; nu] ~ N(0, W),   Pi+ = Aw Pi Aw^T + Ew W Ew^T.

:func:`augmented` assembles ``(Aw, Ew)``; :func:`joint` runs it for ``steps`` samples
beside the attacker's own Riccati recursion (which supplies ``F, G`` of the time-varying
filter) or with a fixed ``F, G``; both are numba-compiled and callable from Python (the
plain-Python twin is ``joint.py_func``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from confaudit._jit import kernel
from confaudit._validate import BoolArray, FloatArray


class Truth(NamedTuple):
    """The true closed loop (eq. 3): ``z+ = Az' z + Eeta n``, ``y = Cz z + V n``."""

    Az_prime: FloatArray
    Eeta: FloatArray
    V: FloatArray
    Cz: FloatArray
    W: FloatArray
    c0: int


class Attacker(NamedTuple):
    """The attacker's predictor: its own decorrelated model (for the Riccati recursion and
    the missing-sample step), or a fixed ``F, G`` when ``optimal`` is false."""

    Az: FloatArray
    Cz: FloatArray
    Q: FloatArray
    R: FloatArray
    SRinv: FloatArray
    Az_prime: FloatArray
    Q_prime: FloatArray
    Sigma0: FloatArray
    F: FloatArray
    G: FloatArray
    F_missing: FloatArray
    n_x: int
    optimal: bool


class Rule(NamedTuple):
    """Freeze when the relative change stays ``<= rtol`` for ``patience`` steps; a frozen
    ``Aw`` with ``rho > 1 + unstable_tol`` is unstable (stop there if ``stop_unstable``);
    ``tr Pi > blowup`` is an overflow."""

    rtol: float
    patience: int
    unstable_tol: float
    blowup: float
    stop_unstable: bool


@kernel()
def augmented(
    t: Truth, F: FloatArray, G: FloatArray, n_x: int
) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled; its py_func is tested
    """``(Aw, Ew)`` of the step ``z^+ = F z^ + G y`` (``n_x`` plant rows in ``z^``)."""
    nz = t.Az_prime.shape[0]
    nc = nz - t.c0
    nh = F.shape[0]
    nn = t.W.shape[0]
    n = nz + nh
    S = np.zeros((nc, nz))
    for i in range(nc):
        S[i, t.c0 + i] = 1.0
    Fxx = np.ascontiguousarray(F[:n_x, :n_x])
    Fxc = np.ascontiguousarray(F[:n_x, n_x:])
    Fcx = np.ascontiguousarray(F[n_x:, :n_x])
    Fcc = np.ascontiguousarray(F[n_x:, n_x:])
    Gx = np.ascontiguousarray(G[:n_x])
    Gc = np.ascontiguousarray(G[n_x:])
    A = np.zeros((n, n))
    A[:nz, :nz] = t.Az_prime
    # x^+ = (Gx Cz + Fxc S) z + Fxx x^ - Fxc e_c
    A[nz : nz + n_x, :nz] = Gx @ t.Cz + Fxc @ S
    A[nz : nz + n_x, nz : nz + n_x] = Fxx
    A[nz : nz + n_x, nz + n_x :] = -Fxc
    # e_c+ = (S Az' - Gc Cz - Fcc S) z - Fcx x^ + Fcc e_c
    A[nz + n_x :, :nz] = S @ t.Az_prime - Gc @ t.Cz - Fcc @ S
    A[nz + n_x :, nz : nz + n_x] = -Fcx
    A[nz + n_x :, nz + n_x :] = Fcc
    E = np.zeros((n, nn))
    E[:nz] = t.Eeta
    E[nz : nz + n_x] = Gx @ t.V
    E[nz + n_x :] = S @ t.Eeta - Gc @ t.V
    return A, E


@kernel()
def _gain(
    Az: FloatArray, Cz: FloatArray, R: FloatArray, S: FloatArray
) -> FloatArray:  # pragma: no cover
    ASC = Az @ S @ Cz.T
    out: FloatArray = np.linalg.solve((Cz @ S @ Cz.T + R).T, ASC.T).T  # type: ignore[assignment]
    return out


@kernel()
def _change(new: FloatArray, old: FloatArray) -> tuple[float, float]:  # pragma: no cover
    return np.max(np.abs(new - old)), np.max(np.abs(new))


@kernel()
def _record(
    k: int,
    Pi: FloatArray,
    Sh: FloatArray,
    nc: int,
    optimal: bool,
    readouts: FloatArray,
    extra: FloatArray,
    out: FloatArray,
    belief: FloatArray,
    diag: FloatArray,
) -> None:  # pragma: no cover
    for j in range(readouts.shape[0]):
        M = np.ascontiguousarray(readouts[j])
        out[k, j] = np.trace(M @ Pi @ M.T) + extra[j]
    m = Sh.shape[0]
    belief[k] = np.trace(Sh[m - nc :, m - nc :]) if optimal else 0.0
    if diag.shape[0] > 0:
        n = Pi.shape[0]
        for i in range(nc):
            diag[k, i] = Pi[n - nc + i, n - nc + i]


@kernel()
def joint(
    t: Truth,
    a: Attacker,
    rule: Rule,
    Pi0: FloatArray,
    missing: BoolArray,
    readouts: FloatArray,
    extra: FloatArray,
    out: FloatArray,
    belief: FloatArray,
    diag: FloatArray,
) -> tuple[int, int, int, int]:  # pragma: no cover - compiled; its py_func is tested
    """Run ``len(missing)`` steps from ``Pi0``; fill, for ``k = 0..steps``:

    * ``out[k, j] = tr(M_j Pi(k) M_j^T) + extra[j]`` for each readout ``M_j = readouts[j]``;
    * ``belief[k]``: ``tr`` of the controller block of the attacker's own ``Sz(k)``
      (0 for a fixed gain);
    * ``diag[k]``: ``diag`` of the ``e_c`` block of ``Pi(k)`` (when it has rows).

    Returns ``(attacker_converged_at, converged_at, unstable_at, overflow_at)``, ``-1``
    for never. ``unstable_at``: the first step whose frozen gain makes ``Aw`` unstable; the
    run stops there when ``rule.stop_unstable`` (later rows ``inf``), else goes on until
    ``tr Pi > rule.blowup`` (``overflow_at``, later rows ``inf``).
    """
    steps = missing.shape[0]
    nz = t.Az_prime.shape[0]
    nc = nz - t.c0
    Pi = Pi0.copy()
    Sh = a.Sigma0.copy()
    F = a.F.copy()
    G = a.G.copy()
    att_frozen = not a.optimal
    att_conv = -1 if a.optimal else 0
    frozen = False
    checked = False
    conv = -1
    unstable = -1
    streak_a = 0
    streak = 0
    _record(0, Pi, Sh, nc, a.optimal, readouts, extra, out, belief, diag)
    for k in range(steps):
        if frozen and not missing[k]:
            out[k + 1] = out[k]
            belief[k + 1] = belief[k]
            if diag.shape[0] > 0:
                diag[k + 1] = diag[k]
            continue
        frozen = False
        if missing[k]:
            Fk = a.F_missing
            Gk = np.zeros_like(G)
            streak = 0
            if a.optimal:
                Sh = a.Az_prime @ Sh @ a.Az_prime.T + a.Q_prime
                Sh = 0.5 * (Sh + Sh.T)
                att_frozen = False
                checked = False
                streak_a = 0
        else:
            if a.optimal and not att_frozen:
                K = _gain(a.Az, a.Cz, a.R, Sh)
                F = a.Az - K @ a.Cz
                G = a.SRinv + K
                new_s = F @ Sh @ F.T + a.Q + K @ a.R @ K.T
                new_s = 0.5 * (new_s + new_s.T)
                ch, sc = _change(new_s, Sh)
                Sh = new_s
                streak_a = streak_a + 1 if ch <= rule.rtol * sc else 0
                if streak_a >= rule.patience:
                    att_frozen = True
                    att_conv = k + 1
            Fk = F
            Gk = G
        A, E = augmented(t, Fk, Gk, a.n_x)
        if att_frozen and not missing[k] and not checked:
            checked = True
            # complex input: numba's eigvals refuses a real matrix with complex eigenvalues
            if np.max(np.abs(np.linalg.eigvals(A.astype(np.complex128)))) > 1.0 + rule.unstable_tol:
                if unstable < 0:
                    unstable = k
                if rule.stop_unstable:
                    out[k + 1 :] = np.inf
                    belief[k + 1 :] = belief[k]
                    if diag.shape[0] > 0:
                        diag[k + 1 :] = np.inf
                    return att_conv, conv, unstable, -1
        new = A @ Pi @ A.T + E @ t.W @ E.T
        new = 0.5 * (new + new.T)
        ch, sc = _change(new, Pi)
        Pi = new
        _record(k + 1, Pi, Sh, nc, a.optimal, readouts, extra, out, belief, diag)
        if not np.isfinite(sc) or np.trace(Pi) > rule.blowup:
            out[k + 1 :] = np.inf
            if diag.shape[0] > 0:
                diag[k + 1 :] = np.inf
            return att_conv, conv, unstable, k + 1
        if att_frozen and not missing[k]:
            streak = streak + 1 if ch <= rule.rtol * sc else 0
            if streak >= rule.patience:
                frozen = True
                if conv < 0:
                    conv = k + 1
        else:
            streak = 0
    return att_conv, conv, unstable, -1
