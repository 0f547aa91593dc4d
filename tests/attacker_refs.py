"""Independent references for the tapped attacker, written for the tests only.

Nothing here imports the recursions under test: the measurement model is rebuilt from the
model's matrices, and each covariance is computed another way.

* :func:`batch_cov`: direct Gaussian conditioning of ``z(k)`` on the stacked measurements
  ``m(0..last)``, every quantity a linear map of ``[z(0); eps(0..T-1)]``;
* :func:`plain_recursion`: the Kalman recursion with correlated noise on factors, each
  step one SVD projection (no gain, no inverse, no Householder pivoting);
* :func:`augmented_smoother`: the fixed-lag smoother as the filter of the state augmented
  with ``lag`` delayed copies, by :func:`plain_recursion`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from confaudit.model.records import Controller, Model, Plant, observer_based_controller


@dataclass
class Meas:
    """``z+ = A z + Lx e``, ``m = H z + Lv e``, ``e ~ N(0, I)``, ``z(0) ~ N(0, S0)``."""

    A: np.ndarray
    Lx: np.ndarray
    H: np.ndarray
    Lv: np.ndarray
    S0: np.ndarray
    n_x: int
    n_c: int

    @property
    def blk(self) -> slice:
        return slice(self.n_x, self.n_x + self.n_c)

    @property
    def prior(self) -> float:
        return float(np.trace(self.S0[self.blk, self.blk]))


def _sqrt(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return V * np.sqrt(np.clip(w, 0, None))


def measurement(model: Model, sensors, actuators) -> Meas:
    """The tapped measurement model, from the paper's Section 2 and the taps' H, G."""
    p, c = model.plant, model.controller
    A, B, C, Ac, Bc, Cc, Dc = p.A, p.B, p.C, c.A, c.B, c.C, c.D
    nx, nc, ny, nu = A.shape[0], Ac.shape[0], C.shape[0], B.shape[1]
    Snu = c.Sigma_nu if c.Sigma_nu is not None else np.zeros((nc, nc))
    Azp = np.block([[A + B @ Dc @ C, B @ Cc], [Bc @ C, Ac]])
    W, V, N = _sqrt(p.Sigma_w), _sqrt(p.Sigma_v), _sqrt(Snu)
    Lx = np.block([[W, B @ Dc @ V, np.zeros((nx, nc))], [np.zeros((nc, nx)), Bc @ V, N]])
    Es, Et = np.eye(ny)[list(sensors)], np.eye(nu)[list(actuators)]
    H = np.vstack(
        [np.hstack([Es @ C, np.zeros((len(sensors), nc))]), np.hstack([Et @ Dc @ C, Et @ Cc])]
    )
    G = np.vstack([Es, Et @ Dc])
    Lv = np.hstack([np.zeros((H.shape[0], nx)), G @ V, np.zeros((H.shape[0], nc))])
    S0 = scipy.linalg.solve_discrete_lyapunov(Azp, Lx @ Lx.T)
    return Meas(Azp, Lx, H, Lv, 0.5 * (S0 + S0.T), nx, nc)


def _project_out(F: np.ndarray, rows: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """``F (I - V V^T)``: remove from the factor ``F`` the span of the measurement factor
    ``rows`` (rows normalised, singular values below ``rtol`` dropped). Conditioning a
    Gaussian ``[a; m] = [F; rows] e`` on ``m`` leaves ``a``'s factor ``F (I - V V^T)``."""
    if rows.shape[0] == 0:
        return F
    norms = np.linalg.norm(rows, axis=1)
    keep = norms > 0
    if not np.any(keep):
        return F
    R = rows[keep] / norms[keep, None]
    _, sv, Vt = np.linalg.svd(R, full_matrices=False)
    V = Vt[sv > rtol * sv[0]].T
    return F - (F @ V) @ V.T


def batch_cov(ms: Meas, k: int, last: int) -> np.ndarray:
    """``Cov(z(k) | m(0..last))`` by one Gaussian conditioning (``last = -1``: no data),
    in factor form: every quantity is a linear map of ``[z(0); eps(0..T-1)]``."""
    A, Lx, H, Lv = ms.A, ms.Lx, ms.H, ms.Lv
    n, r = A.shape[0], Lx.shape[1]
    T = max(last, k) + 1
    dim = n + r * T
    root = np.zeros((dim, dim))  # W^(1/2) of [z(0); eps]
    root[:n, :n] = _sqrt(ms.S0)
    root[n:, n:] = np.eye(r * T)
    zc = np.zeros((n, dim))
    zc[:, :n] = np.eye(n)
    Z = []
    for t in range(T):
        Z.append(zc.copy())
        nxt = A @ zc
        nxt[:, n + t * r : n + (t + 1) * r] += Lx
        zc = nxt
    target = Z[k] @ root
    rows = []
    for t in range(last + 1):
        mt = H @ Z[t]
        mt[:, n + t * r : n + (t + 1) * r] += Lv
        rows.append(mt @ root)
    M = np.vstack(rows) if rows else np.zeros((0, dim))
    F = _project_out(target, M)
    return F @ F.T


def batch_traces(ms: Meas, steps: int, lag: int) -> dict[str, np.ndarray]:
    """``tr Sc`` of :func:`batch_cov` for the predictor (``m(0..k-1)``), filter
    (``m(0..k)``) and fixed-lag smoother (``m(0..k+lag)``), ``k = 0..steps``: the same
    conditioning, one projection per prefix of the stacked rows."""
    A, Lx, H, Lv = ms.A, ms.Lx, ms.H, ms.Lv
    n, r, q = A.shape[0], Lx.shape[1], H.shape[0]
    T = steps + lag + 1
    dim = n + r * T
    root_z = _sqrt(ms.S0)
    zc = np.zeros((n, dim))  # z(t) as a map of the standardised [z(0); eps]
    zc[:, :n] = root_z
    Z, rows = [], []
    for t in range(T):
        Z.append(zc.copy())
        mt = H @ zc
        mt[:, n + t * r : n + (t + 1) * r] += Lv
        rows.append(mt)
        nxt = A @ zc
        nxt[:, n + t * r : n + (t + 1) * r] += Lx
        zc = nxt
    M = np.vstack(rows) if q else np.zeros((0, dim))
    out = {name: np.zeros(steps + 1) for name in ("predictor", "filter", "smoother")}
    for last in range(-1, T):
        # one projection per prefix m(0..last), for each estimate that ends there
        wanted = [("predictor", last + 1), ("filter", last), ("smoother", last - lag)]
        wanted = [(name, k) for name, k in wanted if 0 <= k <= steps]
        if not wanted:
            continue
        F = _project_out(np.vstack([Z[k] for _, k in wanted]), M[: q * (last + 1)])
        for i, (name, _) in enumerate(wanted):
            Fi = F[i * n : (i + 1) * n]
            out[name][wanted[i][1]] = float(np.trace((Fi @ Fi.T)[ms.blk, ms.blk]))
    return out


def plain_recursion(ms: Meas, steps: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Predictor ``P(k)`` and filter ``Pf(k)``, ``k = 0..steps``: the Kalman recursion on
    factors, each step one orthogonal projection (SVD) of ``[A U, Lx]`` and ``[U, 0]``
    off the span of ``[H U, Lv]``; the factor is recompressed by an SVD."""
    A, Lx, H, Lv = ms.A, ms.Lx, ms.H, ms.Lv
    n, r = A.shape[0], Lx.shape[1]
    U = _sqrt(ms.S0)
    preds, filts = [], []
    for _ in range(steps + 1):
        meas = np.hstack([H @ U, Lv])
        nxt = _project_out(np.hstack([A @ U, Lx]), meas)
        cur = _project_out(np.hstack([U, np.zeros((n, r))]), meas)
        preds.append(U @ U.T)
        filts.append(cur @ cur.T)
        u, sv, _ = np.linalg.svd(nxt, full_matrices=False)
        U = u[:, :n] * sv[:n]
    return preds, filts


def augmented_smoother(ms: Meas, lag: int, steps: int) -> list[np.ndarray]:
    """``Cov(z(k) | m(0..k+lag))``, ``k = 0..steps``: the augmented filter's last block."""
    n = ms.A.shape[0]
    N = n * (lag + 1)
    A = np.zeros((N, N))
    A[:n, :n] = ms.A
    for j in range(lag):
        A[(j + 1) * n : (j + 2) * n, j * n : (j + 1) * n] = np.eye(n)
    Lx = np.zeros((N, ms.Lx.shape[1]))
    Lx[:n] = ms.Lx
    H = np.hstack([ms.H, np.zeros((ms.H.shape[0], N - n))])
    S0 = np.zeros((N, N))
    for i in range(lag + 1):  # block i is z(-i): Cov(z(-i), z(-j)) = A^(j-i) S0 for j >= i
        for j in range(i, lag + 1):
            blk = np.linalg.matrix_power(ms.A, j - i) @ ms.S0
            S0[i * n : (i + 1) * n, j * n : (j + 1) * n] = blk
            S0[j * n : (j + 1) * n, i * n : (i + 1) * n] = blk.T
    aug = Meas(A, Lx, H, ms.Lv, S0, ms.n_x, ms.n_c)
    _, filts = plain_recursion(aug, steps + lag)
    tail = slice(lag * n, (lag + 1) * n)
    return [f[tail, tail] for f in filts[lag:]]


def random_model(seed: int, *, feedthrough: bool, defended: bool, unstable: bool = False) -> Model:
    """An LQG loop (observer-based controller, ``Dc = 0``), optionally with a feedthrough
    ``Dc`` added, a low-rank defence ``Sigma_nu`` and a rank-deficient ``Sigma_w``."""
    rng = np.random.default_rng(seed)
    nx, ny, nu = int(rng.integers(1, 4)), int(rng.integers(1, 3)), int(rng.integers(1, 3))
    A = rng.standard_normal((nx, nx))
    A *= rng.uniform(0.5, 1.3) / max(1e-3, float(np.max(np.abs(np.linalg.eigvals(A)))))
    B, C = rng.standard_normal((nx, nu)), rng.standard_normal((ny, nx))
    G = rng.standard_normal((nx, int(rng.integers(1, nx + 1))))
    Sw, Sv = G @ G.T + 1e-3 * np.eye(nx), np.diag(rng.uniform(0.05, 0.5, ny))
    X = scipy.linalg.solve_discrete_are(A, B, np.eye(nx), np.eye(nu))
    K = np.linalg.solve(B.T @ X @ B + np.eye(nu), B.T @ X @ A)
    P = scipy.linalg.solve_discrete_are(A.T, C.T, Sw, Sv)
    L = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + Sv)
    if unstable:
        L = L * rng.uniform(0.0, 2.0)
    plant = Plant(A, B, C, Sw, Sv)
    Ac, Bc, Cc, Dc = observer_based_controller(plant, K, L)
    if feedthrough:
        Dc = 0.2 * rng.standard_normal(Dc.shape)
    Snu = None
    if defended:
        g = rng.standard_normal((nx, 1))
        Snu = 0.3 * g @ g.T
    return Model(1.0, Controller(Ac, Bc, Cc, Dc, Snu), plant, f"random {seed}")


def closed_loop_stable(model: Model, margin: float = 0.97) -> bool:
    p, c = model.plant, model.controller
    Azp = np.block([[p.A + p.B @ c.D @ p.C, p.B @ c.C], [c.B @ p.C, c.A]])
    return float(np.max(np.abs(np.linalg.eigvals(Azp)))) < margin


def wide_model(
    seed: int, n_y: int, n_u: int, *, n_x: int = 4, n_c: int = 3, read: float = 0.5
) -> Model:
    """A stable plant with ``n_y`` sensors and ``n_u`` actuators under a random sparse
    controller, for ``exposure`` on many channels.

    The controller reads each sensor with probability ``read`` (``Bc``'s other columns are zero);
    each actuator's feedthrough row ``Dc`` reads one sensor (or, one in five, none), so that an actuator
    can stand in for that sensor; ``Cc`` is sparse; ``Ac`` stable and undefended. The
    gains are halved until the closed loop is stable (:func:`closed_loop_stable`). The leaking tap sets then have several minimal members
    of different sizes instead of one."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n_x, n_x))
    A *= 0.8 / float(np.max(np.abs(np.linalg.eigvals(A))))
    B = 0.3 * rng.standard_normal((n_x, n_u))
    C = rng.standard_normal((n_y, n_x))
    Sw, Sv = np.eye(n_x), np.diag(rng.uniform(0.05, 0.5, n_y))
    Ac = np.diag(rng.uniform(-0.9, 0.9, n_c))
    Bc = rng.standard_normal((n_c, n_y)) * (rng.random(n_y) < read)
    Cc = rng.standard_normal((n_u, n_c)) * (rng.random((n_u, n_c)) < 0.5)
    Dc = np.zeros((n_u, n_y))
    for j in range(n_u):
        if rng.random() < 0.8:
            Dc[j, rng.integers(n_y)] = rng.standard_normal()
    plant = Plant(A, B, C, Sw, Sv)
    gain = 0.3
    while True:  # the gains shrink until the closed loop is stable
        ctrl = Controller(Ac, gain * Bc, gain * Cc, gain * Dc)
        model = Model(1.0, ctrl, plant, f"wide {seed} ({n_y}+{n_u})")
        if closed_loop_stable(model):
            return model
        gain /= 2
