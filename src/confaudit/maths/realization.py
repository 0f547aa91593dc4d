"""A state-space realization of the controller from what an eavesdropper overhears: ``y -> u``.

The controller of eq. (2) is a linear system with input ``y - y0`` and output ``u``::

    xc(k+1) = Ac xc(k) + Bc (y(k) - y0),     u(k) = Cc xc(k) + Dc (y(k) - y0).

Without ``xc`` it is determined by ``y`` and ``u`` only up to a change of basis
``xc -> T xc`` (``(T Ac T^-1, T Bc, Cc T^-1, Dc)``); what is determined is its transfer
function, i.e. its Markov parameters ``Dc, Cc Bc, Cc Ac Bc, ...``.

The method is deterministic MOESP (Verhaegen & Dewilde 1992; Katayama, *Subspace Methods
for System Identification*, 2005, Sec. 6.3), exact for noise-free data. With ``i`` block
rows the block-Hankel matrices of the input ``U_f`` and output ``Y_f`` (column ``t`` is
the window ``t .. t+i-1``) satisfy::

    Y_f = Gamma_i X + H_i U_f + h 1^T,

``Gamma_i = [Cc; Cc Ac; ...; Cc Ac^(i-1)]`` the extended observability matrix, ``X`` the
states at the window starts, ``H_i`` the block lower-triangular Toeplitz matrix of the
Markov parameters and ``h = -H_i (1 (x) y0)`` the response to the operating point. The
LQ factorisation of ``[U_f; 1; Y_f]`` projects out the inputs: the column space of
``L22`` is that of ``Gamma_i``, its rank (the order) the number of singular values before
the largest gap; ``Ac, Cc`` follow from its shift invariance, and ``Dc, Bc`` (then
``y0``) from the linear equations ``Gamma^perp [H_i, h] = Gamma^perp L21 L11^-1``
(``Gamma^perp`` the orthogonal complement). A closed loop does not bias this: the
controller has no noise of its own, so its output is an exact function of its input.

Refused (:class:`IdentificationError`) when the data cannot determine the controller:
too few windows of consecutive finite samples, an input that does not excite the
controller (``U_f`` numerically rank-deficient: ``y`` is not persistently exciting of
order ``i``), or an output that does not depend on a state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from confaudit._validate import FloatArray, frozen
from confaudit.errors import IdentificationError
from confaudit.maths.closedloop import spectral_radius

#: Block rows of the Hankel matrices (orders up to ``(BLOCK_ROWS - 1) n_u`` can be found).
BLOCK_ROWS = 10
#: Hankel columns required per row of the stacked data matrix.
COLUMNS_PER_ROW = 2
#: Column-scaled condition number of ``[U_f; 1]`` above which ``y`` counts as not exciting.
MAX_CONDITION = 1e10
#: Singular values of ``L22`` below this fraction of the largest are not a state (no order).
NO_STATE = 1e-12


@dataclass(frozen=True, eq=False)
class Realization:
    """A controller realized from ``y`` and ``u`` (its state basis is arbitrary).

    Attributes
    ----------
    Ac, Bc, Cc, Dc
        The realization (basis fixed by the SVD: ``Gamma_i`` has orthonormal columns).
    y_offset
        The operating point used (given, or estimated when ``offset_estimated``).
    order, order_given
        The state dimension, and whether it was given rather than chosen.
    singular_values
        Those of ``L22`` divided by the largest: the order is where they drop.
    order_gap
        ``sigma_n / sigma_(n+1)`` at the chosen order (``inf`` for an exact rank).
    block_rows, windows
        ``i``, and the number of Hankel columns (windows of ``2 i`` finite samples) used.
    condition_number
        Column-scaled condition number of ``[U_f; 1]`` (the excitation of the input).
    residual
        ``||Y_f - Gamma X - H U_f - h 1^T||_F / ||Y_f||_F`` with the realization's own
        matrices and least-squares states: 0 up to rounding for a linear, noise-free
        controller of that order.
    """

    Ac: FloatArray
    Bc: FloatArray
    Cc: FloatArray
    Dc: FloatArray
    y_offset: FloatArray
    offset_estimated: bool
    order: int
    order_given: bool
    singular_values: FloatArray
    order_gap: float
    block_rows: int
    windows: int
    condition_number: float
    residual: float

    @property
    def controller_spectral_radius(self) -> float:
        return spectral_radius(self.Ac)

    def markov(self, count: int) -> FloatArray:
        """``Dc, Cc Bc, Cc Ac Bc, ...``: ``count`` Markov parameters (``count x n_u x n_y``)."""
        return markov_parameters(self.Ac, self.Bc, self.Cc, self.Dc, count)


def markov_parameters(
    A: FloatArray, B: FloatArray, C: FloatArray, D: FloatArray, count: int
) -> FloatArray:
    """``[D, C B, C A B, ..., C A^(count-2) B]`` stacked (``count x p x m``): basis-free."""
    out = np.empty((count, C.shape[0], B.shape[1]))
    if count == 0:
        return out
    out[0] = D
    M = np.array(B, dtype=float)
    for k in range(1, count):
        out[k] = C @ M
        M = A @ M
    return out


def realize_controller(
    y: FloatArray,
    u: FloatArray,
    *,
    y_offset: FloatArray | None = None,
    order: int | None = None,
    block_rows: int = BLOCK_ROWS,
) -> Realization:
    """Realize the controller ``y -> u`` from samples (see module docstring).

    Parameters
    ----------
    y, u
        ``N x n_y`` and ``N x n_u`` on one grid; a row with a NaN is a missing sample
        (windows across it are skipped, never joined).
    y_offset
        The operating point ``y0``; ``None`` estimates it with the matrices.
    order
        The state dimension; ``None`` chooses it at the largest gap of the singular values.
    block_rows
        ``i``; ``order`` may be at most ``(i - 1) n_u``.
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    if y.ndim != 2 or u.ndim != 2 or y.shape[0] != u.shape[0]:
        raise IdentificationError("y and u must be sample-by-channel arrays of the same length")
    i = int(block_rows)
    m, p = y.shape[1], u.shape[1]
    max_order = (i - 1) * p
    if i < 2:
        raise IdentificationError(f"must be at least 2, got {i}", parameter="block_rows")
    if order is not None and not 1 <= order <= max_order:
        raise IdentificationError(
            f"must be between 1 and {max_order} ((block rows - 1) x actuator channels), "
            f"got {order}",
            parameter="order",
        )
    estimate = y_offset is None
    y0 = np.zeros(m) if y_offset is None else np.asarray(y_offset, dtype=float).reshape(m)
    Uf, Yf = _hankel(y - y0, u, i)
    rows = i * m + 1 + i * p
    need = COLUMNS_PER_ROW * rows
    if Uf.shape[1] < need:
        raise IdentificationError(
            f"too few samples: {Uf.shape[1]} windows of {i} consecutive finite samples "
            f"({y.shape[0]} samples), need at least {need} "
            f"(about {need + i - 1} consecutive samples) to realize a controller with "
            f"{m} inputs and {p} outputs from {i} block rows"
        )
    Ui = np.vstack([Uf, np.ones((1, Uf.shape[1]))])
    cond = _scaled_condition(Ui)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        raise IdentificationError(
            f"the measurements do not excite the controller: the Hankel matrix of y over "
            f"{i} samples (with a constant) is rank-deficient (scaled condition number "
            f"{cond:.3g}); y must vary, in every channel, independently over {i} samples"
        )
    L11, L21, L22 = _lq_blocks(Ui, Yf)
    U, s, _ = np.linalg.svd(L22)
    if s.size == 0 or s[0] <= NO_STATE * max(float(np.linalg.norm(L21)), np.finfo(float).tiny):
        raise IdentificationError(
            "u does not depend on a controller state (it is a static function of y): "
            "nothing to realize"
        )
    sv = s / s[0]
    n, gap = _order(sv, max_order, order)
    Gamma = U[:, :n]
    C = Gamma[:p]
    A = np.linalg.lstsq(Gamma[:-p], Gamma[p:], rcond=None)[0]
    perp = U[:, n:].T
    # Gamma^perp Y_f [U_f; 1]^+ = Gamma^perp [H_i, h], since Gamma^perp Gamma = 0
    rhs = perp @ L21 @ np.linalg.inv(L11)
    D, B = _input_matrices(A, C, perp, rhs[:, : i * m], i, m)
    H = _toeplitz(A, B, C, D, i)
    if estimate:
        # h = -H_i (1 (x) y0): the constant column is linear in y0 once H_i is known
        ones = np.kron(np.ones((i, 1)), np.eye(m))
        G = perp @ H @ ones
        if np.linalg.matrix_rank(G) < m:
            raise IdentificationError(
                "the operating point y_offset cannot be estimated (the controller's DC "
                "response does not determine it): give it"
            )
        dy0 = np.linalg.lstsq(G, -rhs[:, i * m], rcond=None)[0]
        y0 = y0 + dy0
        Uf, Yf = _hankel(y - y0, u, i)
    residual = _residual(Gamma, H, Uf, Yf)
    return Realization(
        Ac=frozen(A),
        Bc=frozen(B),
        Cc=frozen(C),
        Dc=frozen(D),
        y_offset=frozen(y0),
        offset_estimated=estimate,
        order=n,
        order_given=order is not None,
        singular_values=frozen(sv),
        order_gap=gap,
        block_rows=i,
        windows=int(Uf.shape[1]),
        condition_number=cond,
        residual=residual,
    )


def _hankel(dy: FloatArray, u: FloatArray, i: int) -> tuple[FloatArray, FloatArray]:
    """Block-Hankel matrices (``i`` block rows) over the windows with every sample finite."""
    n = dy.shape[0]
    if n < i:
        return np.empty((i * dy.shape[1], 0)), np.empty((i * u.shape[1], 0))
    ok = np.all(np.isfinite(dy), axis=1) & np.all(np.isfinite(u), axis=1)
    windows = np.lib.stride_tricks.sliding_window_view(ok, i).all(axis=1)
    cols = np.flatnonzero(windows)
    idx = cols[None, :] + np.arange(i)[:, None]  # i x j sample indices
    Uf = dy[idx].transpose(0, 2, 1).reshape(i * dy.shape[1], cols.size)
    Yf = u[idx].transpose(0, 2, 1).reshape(i * u.shape[1], cols.size)
    return Uf, Yf


def _scaled_condition(M: FloatArray) -> float:
    norms = np.linalg.norm(M, axis=1)
    if np.any(norms == 0.0):
        return float("inf")
    sv = np.linalg.svd(M / norms[:, None], compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def _lq_blocks(Ui: FloatArray, Yf: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``[Ui; Yf] = [[L11, 0], [L21, L22]] [Q1; Q2]`` (LQ by QR of the transpose)."""
    r = Ui.shape[0]
    L = np.asarray(scipy.linalg.qr(np.vstack([Ui, Yf]).T, mode="r")[0]).T
    return L[:r, :r], L[r:, :r], L[r:, r:]


def _order(sv: FloatArray, max_order: int, given: int | None) -> tuple[int, float]:
    """The order at the largest drop ``sigma_n / sigma_(n+1)`` (or the given one)."""
    top = min(max_order, sv.size)
    with np.errstate(divide="ignore"):
        ratios = sv[:top] / np.append(sv[1 : top + 1], 0.0)[:top]
    if given is not None:
        if given > sv.size:
            raise IdentificationError(f"must be at most {sv.size} for this data", parameter="order")
        return given, float(ratios[given - 1])
    n = int(np.argmax(ratios)) + 1
    return n, float(ratios[n - 1])


def _input_matrices(
    A: FloatArray, C: FloatArray, perp: FloatArray, K: FloatArray, i: int, m: int
) -> tuple[FloatArray, FloatArray]:
    """``Dc, Bc`` from ``perp H_i = K``: block column ``c`` of ``perp H_i`` is
    ``perp_c D + sum_(r>c) perp_r C A^(r-c-1) B``, linear in ``(D, B)``."""
    p, n = C.shape
    blocks = [perp[:, r * p : (r + 1) * p] for r in range(i)]
    CA = [C]
    for _ in range(i - 2):
        CA.append(CA[-1] @ A)
    rows, rhs = [], []
    eye = np.eye(m)
    for c in range(i):
        N = np.zeros((perp.shape[0], n))
        for r in range(c + 1, i):
            N += blocks[r] @ CA[r - c - 1]
        # vec(P X) = (I (x) P) vec(X) with column-major vec
        rows.append(np.hstack([np.kron(eye, blocks[c]), np.kron(eye, N)]))
        rhs.append(K[:, c * m : (c + 1) * m].reshape(-1, order="F"))
    M = np.vstack(rows)
    sol = scipy.linalg.lstsq(M, np.concatenate(rhs))[0]
    D = sol[: p * m].reshape((p, m), order="F")
    B = sol[p * m :].reshape((n, m), order="F")
    return D, B


def _toeplitz(A: FloatArray, B: FloatArray, C: FloatArray, D: FloatArray, i: int) -> FloatArray:
    """``H_i``: block ``(r, c)`` is ``D`` on the diagonal, ``C A^(r-c-1) B`` below it."""
    p, m = D.shape
    h = markov_parameters(A, B, C, D, i)
    H = np.zeros((i * p, i * m))
    for r in range(i):
        for c in range(r + 1):
            H[r * p : (r + 1) * p, c * m : (c + 1) * m] = h[r - c]
    return H


def _residual(Gamma: FloatArray, H: FloatArray, Uf: FloatArray, Yf: FloatArray) -> float:
    """Relative misfit of ``Y_f = Gamma X + H U_f`` with least-squares states ``X``."""
    E = Yf - H @ Uf
    X = np.linalg.lstsq(Gamma, E, rcond=None)[0]
    scale = float(np.linalg.norm(Yf))
    return float(np.linalg.norm(E - Gamma @ X)) / scale if scale > 0 else 0.0
