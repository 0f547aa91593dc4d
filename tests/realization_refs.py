"""A reference for ``realize_controller``: the direct MOESP, quadratic in memory.

It factors the whole ``(N x rows)`` transposed data matrix at once (``qr(mode="r")``
returns an ``N x rows`` R) and takes the full SVD of ``L22`` (an ``(N - r) x (N - r)``
right factor): the same equations as :mod:`confaudit.maths.realization`, computed the
textbook way, so that the chunked factorisation can be compared with it on small logs.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from confaudit.errors import IdentificationError
from confaudit.maths.realization import (
    MAX_CONDITION,
    NO_STATE,
    Realization,
    _input_matrices,
    _order,
    _toeplitz,
)


def quadratic_realization(
    y: np.ndarray,
    u: np.ndarray,
    *,
    y_offset: np.ndarray | None = None,
    order: int | None = None,
    block_rows: int = 10,
) -> Realization:
    """Deterministic MOESP with the whole Hankel matrices in memory (module docstring)."""
    i = block_rows
    m, p = y.shape[1], u.shape[1]
    max_order = (i - 1) * p
    estimate = y_offset is None
    y0 = np.zeros(m) if y_offset is None else np.asarray(y_offset, dtype=float).reshape(m)
    Uf, Yf = _hankel(y - y0, u, i)
    Ui = np.vstack([Uf, np.ones((1, Uf.shape[1]))])
    cond = _scaled_condition(Ui)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        raise IdentificationError("not exciting")
    r = Ui.shape[0]
    L = np.asarray(scipy.linalg.qr(np.vstack([Ui, Yf]).T, mode="r")[0]).T
    L11, L21, L22 = L[:r, :r], L[r:, :r], L[r:, r:]
    U, s, _ = np.linalg.svd(L22)
    if s[0] <= NO_STATE * float(np.linalg.norm(L21)):
        raise IdentificationError("no state")
    sv = s / s[0]
    n, gap = _order(sv, max_order, order)
    Gamma = U[:, :n]
    C = Gamma[:p]
    A = np.linalg.lstsq(Gamma[:-p], Gamma[p:], rcond=None)[0]
    perp = U[:, n:].T
    rhs = perp @ L21 @ np.linalg.inv(L11)
    D, B = _input_matrices(A, C, perp, rhs[:, : i * m], i, m)
    H = _toeplitz(A, B, C, D, i)
    if estimate:
        ones = np.kron(np.ones((i, 1)), np.eye(m))
        G = perp @ H @ ones
        y0 = y0 + np.linalg.lstsq(G, -rhs[:, i * m], rcond=None)[0]
        Uf, Yf = _hankel(y - y0, u, i)
    E = Yf - H @ Uf
    X = np.linalg.lstsq(Gamma, E, rcond=None)[0]
    residual = float(np.linalg.norm(E - Gamma @ X)) / float(np.linalg.norm(Yf))
    return Realization(
        Ac=A,
        Bc=B,
        Cc=C,
        Dc=D,
        y_offset=y0,
        offset_estimated=estimate,
        order=n,
        order_given=order is not None,
        singular_values=sv,
        order_gap=gap,
        block_rows=i,
        windows=int(Uf.shape[1]),
        condition_number=cond,
        residual=residual,
    )


def _hankel(dy: np.ndarray, u: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
    ok = np.all(np.isfinite(dy), axis=1) & np.all(np.isfinite(u), axis=1)
    cols = np.flatnonzero(np.lib.stride_tricks.sliding_window_view(ok, i).all(axis=1))
    idx = cols[None, :] + np.arange(i)[:, None]
    Uf = dy[idx].transpose(0, 2, 1).reshape(i * dy.shape[1], cols.size)
    Yf = u[idx].transpose(0, 2, 1).reshape(i * u.shape[1], cols.size)
    return Uf, Yf


def _scaled_condition(M: np.ndarray) -> float:
    norms = np.linalg.norm(M, axis=1)
    if np.any(norms == 0.0):
        return float("inf")
    sv = np.linalg.svd(M / norms[:, None], compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
