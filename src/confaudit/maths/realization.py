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

Only the small factor ``L`` (``rows x rows``, ``rows = i (n_y + n_u) + 1``) is ever
formed: its transpose is accumulated by a running QR over chunks of Hankel columns, so
the memory beside the log's arrays is one chunk, whatever the log's length, and the SVD
is that of ``L22`` (``i n_u x i n_u``). The residual and the excitation are computed from
``L`` too (``Q`` has orthonormal rows, so norms and singular values carry over).

Refused (:class:`IdentificationError`) when the data cannot determine the controller:
too few windows of consecutive finite samples, an input that does not excite the
controller (``U_f`` numerically rank-deficient: ``y`` is not persistently exciting of
order ``i``), or an output that does not depend on a state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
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
#: Bytes of one chunk of Hankel columns factored at a time (the memory beside the log):
#: small enough to stay in cache, which on two cores is faster than larger chunks.
CHUNK_BYTES = 1 << 19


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
    dy = y - y0
    starts = _window_starts(dy, u, i)
    rows = i * m + 1 + i * p
    need = COLUMNS_PER_ROW * rows
    if starts.size < need:
        raise IdentificationError(
            f"too few samples: {starts.size} windows of {i} consecutive finite samples "
            f"({y.shape[0]} samples), need at least {need} "
            f"(about {need + i - 1} consecutive samples) to realize a controller with "
            f"{m} inputs and {p} outputs from {i} block rows"
        )
    L = _data_factor(dy, u, i, starts)
    r = i * m + 1
    L11, L21, L22 = L[:r, :r], L[r:, :r], L[r:, r:]
    cond = _scaled_condition(L11)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        raise IdentificationError(
            f"the measurements do not excite the controller: the Hankel matrix of y over "
            f"{i} samples (with a constant) is rank-deficient (scaled condition number "
            f"{cond:.3g}); y must vary, in every channel, independently over {i} samples"
        )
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
    shift = np.zeros(i * m)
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
        shift = np.tile(dy0, i)
    residual = _residual(Gamma, H, L, shift)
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
        windows=int(starts.size),
        condition_number=cond,
        residual=residual,
    )


def _window_starts(dy: FloatArray, u: FloatArray, i: int) -> npt.NDArray[np.intp]:
    """First samples of the windows of ``i`` consecutive samples with every entry finite:
    the Hankel columns (a window across a gap is skipped, never joined)."""
    if dy.shape[0] < i:
        return np.empty(0, dtype=np.intp)
    ok = np.all(np.isfinite(dy), axis=1) & np.all(np.isfinite(u), axis=1)
    return np.flatnonzero(np.lib.stride_tricks.sliding_window_view(ok, i).all(axis=1))


def _data_factor(dy: FloatArray, u: FloatArray, i: int, starts: npt.NDArray[np.intp]) -> FloatArray:
    """``L`` (square, lower triangular) with ``[U_f; 1; Y_f] = L Q``, ``Q Q^T = I``.

    The LQ factor of the wide data matrix is the transposed R of the QR factorisation
    of its transpose, whose rows are the Hankel columns. That R is accumulated over
    chunks of rows: if ``[M_1; M_2] = Q R`` and ``M_1 = Q_1 R_1`` then
    ``[R_1; M_2] = diag(Q_1^T, I) Q R`` has the same R (up to the signs of its rows,
    which no later step depends on: they flip columns of ``L``, i.e. of ``L11, L21`` and
    of ``L22`` together, leaving ``L21 L11^-1`` and the left singular vectors of ``L22``
    unchanged up to sign). The memory is that of one chunk, not of the ``N x rows``
    matrix; the arithmetic is the same Householder QR.
    """
    m, p = dy.shape[1], u.shape[1]
    rows = i * m + 1 + i * p
    chunk = max(4 * rows, CHUNK_BYTES // (8 * rows))
    lags = np.arange(i)
    R = np.zeros((0, rows))
    for a in range(0, starts.size, chunk):
        idx = starts[a : a + chunk, None] + lags  # Hankel columns x lags
        k, top = idx.shape[0], R.shape[0]
        # Fortran order: LAPACK's own, so scipy factors it in place without a copy
        block = np.empty((top + k, rows), order="F")
        block[:top] = R
        # a window's samples lag by lag, each one's channels in order: U_f's row order
        block[top:, : i * m] = dy[idx].reshape(k, i * m)
        block[top:, i * m] = 1.0
        block[top:, i * m + 1 :] = u[idx].reshape(k, i * p)
        R = np.asarray(scipy.linalg.qr(block, mode="r", overwrite_a=True, check_finite=False)[0])[
            :rows
        ]
    L: FloatArray = np.ascontiguousarray(R.T)
    return L


def _scaled_condition(L11: FloatArray) -> float:
    """Row-scaled condition number of ``[U_f; 1] = L11 Q_1``: that of ``L11`` with the
    same row scaling, since ``Q_1`` has orthonormal rows (row norms and singular values
    are those of ``L11``)."""
    norms = np.linalg.norm(L11, axis=1)
    if np.any(norms == 0.0):
        return float("inf")
    sv = np.linalg.svd(L11 / norms[:, None], compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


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


def _residual(Gamma: FloatArray, H: FloatArray, L: FloatArray, shift: FloatArray) -> float:
    """Relative misfit of ``Y_f = Gamma X + H U_f`` with least-squares states ``X``.

    ``U_f`` is that of ``y - y0``; with the offset moved by ``dy0`` (``shift`` is
    ``1 (x) dy0``) it is ``U_f - shift 1^T``, so the misfit before the states is
    ``E = [-H, H shift, I] [U_f; 1; Y_f] = [-H, H shift, I] L Q``; the states remove its
    part in the column space of ``Gamma`` (orthonormal columns), and ``Q`` (orthonormal
    rows) leaves the Frobenius norm unchanged.
    """
    r = H.shape[1] + 1
    W = np.hstack([-H, (H @ shift)[:, None], np.eye(H.shape[0])])
    E = W @ L
    E -= Gamma @ (Gamma.T @ E)
    scale = float(np.linalg.norm(L[r:]))
    return float(np.linalg.norm(E)) / scale if scale > 0 else 0.0
