"""The attacker as it really is: its estimators built from its own model, the data from the true one.

The data come from the true closed loop (eq. 3), ``z+ = Az' z + eta'``, ``y = Cz z + v``;
the attacker runs a linear predictor built from *its* model (the hat quantities)::

    kalman    z^+ = (Az^ - Lz(k) Cz^) z^ + (S^ R^-1 + Lz(k)) y,  Lz(k) from its Riccati (eq. 6)
              started at its own Sigma0^;
    observer  the same with Theorem 2's fixed gain [Lbar^; 0];
    replica   xc^+ = Ac^ xc^ + Bc^ y.

The attacker's Riccati covariance is then only its *belief*. The true error follows
from the augmented system ``[z; z^]``, linear with Gaussian noise ``n = [w; v; nu]``; in
the error coordinates ``w = [z; x^; e_c]``, ``e_c = xc - xc^`` (no cancellation when the
models agree)::

    w(k+1) = Aw(k) w(k) + Ew(k) n(k),    Pi(k+1) = Aw Pi Aw^T + Ew W Ew^T,

from ``Pi(0)``: ``z(0) ~ N(0, Sigma0)`` (the truth's, Assumption 3), ``z^(0) = 0``. For a
fixed gain the limit is the discrete Lyapunov solution, when ``rho(Aw) < 1``; else the
covariance grows without bound. ``rho(Aw) = max(rho(Az'), rho(F))``: the augmented
system is block triangular.

What is read from ``Pi`` (each with its prior, the value of an attacker that knows nothing):

* ``xc``: ``tr Cov(e_c)`` (prior ``tr Sigma0_c``) — only meaningful when the attacker's
  state basis is the model's;
* ``actuator``: ``Cc xc - Cc^ xc^ + (Dc - Dc^)(y - y0)``, the error of the attacker's
  prediction of ``u(k)`` (prior ``tr Cc Sigma0_c Cc^T``);
* ``free-response``: ``Gamma xc - Gamma^ xc^`` with ``Gamma = [Cc; Cc Ac; ...;
  Cc Ac^(nc-1)]``: the controller's future outputs owed to its present state, basis-free
  (prior ``tr Gamma Sigma0_c Gamma^T``).

The attacker's model must have the true controller's state, measurement and actuator
dimensions; its plant order may differ. Numerics only: arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg

from confaudit._validate import BoolArray, FloatArray, frozen
from confaudit.errors import ModelError, TheoryError
from confaudit.maths import _mismatch_kernels as kern
from confaudit.maths.closedloop import (
    RESIDUAL_RTOL,
    ClosedLoop,
    plant_filter_are,
    relative_residual,
    spectral_radius,
    symmetrised,
)
from confaudit.model.records import Model

ReadoutName = Literal["xc", "actuator", "free-response"]
READOUTS: tuple[ReadoutName, ...] = ("xc", "actuator", "free-response")
#: ``rho(Aw)`` above ``1 - STABLE_MARGIN`` has no stationary error (it grows, or never settles).
STABLE_MARGIN = 1e-12
#: ``tr Pi`` beyond this is an overflow (the error has grown without bound).
BLOWUP = 1e150


@dataclass(frozen=True, eq=False)
class Readouts:
    """The quantities read from ``Pi`` (rows of ``M`` in error coordinates), their priors."""

    names: tuple[ReadoutName, ...]
    M: FloatArray  # (len(names), rows, n_w), zero-padded rows
    extra: FloatArray  # constant added to each trace (the Dc mismatch times Sigma_v)
    prior: FloatArray


def same_matrices(a: Model, b: Model) -> bool:
    """Bit-identical plant, controller and sample time (names aside): the paper's attacker."""
    if a.sample_time != b.sample_time or (a.plant is None) != (b.plant is None):
        return False
    if a.controller.state_basis != b.controller.state_basis:
        return False
    keys = [("controller", k) for k in ("A", "B", "C", "D", "Sigma_nu", "y_offset")]
    if a.plant is not None:
        keys += [("plant", k) for k in ("A", "B", "C", "Sigma_w", "Sigma_v")]
    for part, key in keys:
        x, y = getattr(getattr(a, part), key), getattr(getattr(b, part), key)
        if (x is None) != (y is None) or (x is not None and not np.array_equal(x, y)):
            return False
    return True


def check_dimensions(truth: Model, attacker: Model) -> None:
    """The attacker's model must fit the truth's signals and controller state (plant order free).

    Raises
    ------
    ModelError
        A controller-state, measurement or actuator dimension differs, or the sample time.
    """
    t, a = truth.controller, attacker.controller
    for what, mine, theirs in (
        ("controller states", t.n_c, a.n_c),
        ("measurements", t.n_y, a.n_y),
        ("actuator channels", t.n_u, a.n_u),
    ):
        if theirs is not None and mine is not None and mine != theirs:
            raise ModelError(
                f"the attacker's model has {theirs} {what}, the true model {mine}: "
                "they must agree (only the plant order may differ)",
                parameter="attacker_model",
            )
    if attacker.sample_time != truth.sample_time:
        raise ModelError(
            f"the attacker's model has sample_time {attacker.sample_time!r}, the true model "
            f"{truth.sample_time!r}: they must agree",
            parameter="attacker_model",
        )


def truth_system(model: Model, cl: ClosedLoop) -> kern.Truth:
    """The true closed loop's ``(Az', Eeta, V, Cz, W)``: ``eta' = Eeta n``, ``v = V n``."""
    p, c = model.plant, model.controller
    assert p is not None and c.D is not None
    nx, nc, ny = cl.n_x, cl.n_c, cl.n_y
    Snu = c.Sigma_nu if c.Sigma_nu is not None else np.zeros((nc, nc))
    Eeta = np.block(
        [[np.eye(nx), p.B @ c.D, np.zeros((nx, nc))], [np.zeros((nc, nx)), c.B, np.eye(nc)]]
    )
    V = np.hstack([np.zeros((ny, nx)), np.eye(ny), np.zeros((ny, nc))])
    W = scipy.linalg.block_diag(p.Sigma_w, p.Sigma_v, Snu)
    return kern.Truth(
        np.array(cl.Az_prime), Eeta, V, np.array(cl.Cz), np.ascontiguousarray(W), int(nx)
    )


def replica_predictor(attacker: Model) -> kern.Attacker:
    """The attacker's controller replica ``xc^+ = Ac^ xc^ + Bc^ y`` for the kernel (it needs
    only the attacker's controller)."""
    c = attacker.controller
    nc, ny = c.n_c, c.n_y
    z = np.zeros((nc, nc))
    return kern.Attacker(
        z, np.zeros((ny, nc)), z, np.eye(ny), np.zeros((nc, ny)), z, z, z,
        np.array(c.A), np.array(c.B), np.array(c.A), 0, False,
    )  # fmt: skip


def fixed_gain_predictor(
    attacker: Model, acl: ClosedLoop, gain: FloatArray | None = None
) -> kern.Attacker:
    """The attacker's one-step predictor of ``z`` for the kernel, from its closed loop ``acl``.

    Without ``gain`` the time-varying filter (its Riccati, eq. 6, from ``Sigma0^``); with
    ``gain`` a fixed-gain predictor (Theorem 2's observer: ``[Lbar^; 0]``).
    """
    if acl.Sigma0 is None:
        raise ModelError("the attacker's predictor needs its own plant and a stable closed loop")
    ny = attacker.controller.n_y
    optimal = gain is None
    L = np.zeros((acl.n_z, ny)) if gain is None else np.asarray(gain, dtype=float)
    return kern.Attacker(
        np.array(acl.Az), np.array(acl.Cz), np.array(acl.Q), np.array(acl.R),
        np.array(acl.SRinv), np.array(acl.Az_prime), np.array(acl.Q_prime),
        np.array(acl.Sigma0), np.array(acl.Az - L @ acl.Cz), np.array(acl.SRinv + L),
        np.array(acl.Az_prime), int(acl.n_x), bool(optimal),
    )  # fmt: skip


def kalman_limit_gain(
    attacker: Model, acl: ClosedLoop, unit_circle_tol: float
) -> FloatArray | None:
    """The gain the attacker's time-varying filter tends to (its own Riccati's limit).

    Theorem 1: with ``rho(Ac^) <= 1`` and no ``Sigma_nu^`` the limit is ``blkdiag(P^, 0)``
    and the gain ``[Lbar^; 0]``; otherwise the limit is the stabilising solution of the
    attacker's DARE (scipy, residual-checked). ``None`` when neither exists.
    """
    c = attacker.controller
    rho_c = spectral_radius(c.A)
    if rho_c <= 1.0 + unit_circle_tol and not c.defended:
        if acl.Lbar is None:
            return None
        return frozen(np.vstack([acl.Lbar, np.zeros((acl.n_c, acl.n_y))]))
    Sigma = plant_filter_are(np.array(acl.Az), np.array(acl.Cz), np.array(acl.Q), np.array(acl.R))
    if Sigma is None:
        return None
    ASC = acl.Az @ Sigma @ acl.Cz.T
    return frozen(np.linalg.solve((acl.Cz @ Sigma @ acl.Cz.T + acl.R).T, ASC.T).T)


def initial_covariance(cl: ClosedLoop, n_hat_x: int) -> FloatArray:
    """``Pi(0)`` in error coordinates: ``z ~ N(0, Sigma0)``, ``x^ = 0``, ``e_c = xc``."""
    assert cl.Sigma0 is not None
    nz, nc = cl.n_z, cl.n_c
    T = np.zeros((nz + n_hat_x + nc, nz))
    T[:nz] = np.eye(nz)
    T[nz + n_hat_x :, cl.n_x :] = np.eye(nc)
    return np.ascontiguousarray(T @ cl.Sigma0 @ T.T)


def readouts(
    truth: Model, cl: ClosedLoop, attacker: Model, n_hat_x: int,
    names: tuple[ReadoutName, ...] = READOUTS,
) -> Readouts:  # fmt: skip
    """The rows of each quantity in the error coordinates ``[x; xc; x^; e_c]``."""
    assert cl.Sigma0 is not None and truth.plant is not None
    t, a = truth.controller, attacker.controller
    nx, nc, n = cl.n_x, cl.n_c, cl.n_z + n_hat_x + cl.n_c
    Sc = cl.Sigma0[nx:, nx:]
    rows: list[FloatArray] = []
    extra: list[float] = []
    prior: list[float] = []
    for name in names:
        if name == "xc":
            M = np.zeros((nc, n))
            M[:, n - nc :] = np.eye(nc)
            rows.append(M)
            extra.append(0.0)
            prior.append(float(np.trace(Sc)))
            continue
        if t.C is None or a.C is None or t.D is None or a.D is None:
            raise ModelError(f"the {name} error needs both models' actuator maps (C and D)")
        if name == "actuator":
            Gt, Ga, dD = t.C, a.C, t.D - a.D
        else:
            Gt, Ga, dD = observability(t.C, t.A), observability(a.C, a.A), None
        M = np.zeros((Gt.shape[0], n))
        M[:, nx : nx + nc] = Gt - Ga
        M[:, n - nc :] = Ga
        if dD is not None:
            M[:, :nx] = dD @ truth.plant.C
            extra.append(float(np.trace(dD @ truth.plant.Sigma_v @ dD.T)))
        else:
            extra.append(0.0)
        rows.append(M)
        prior.append(float(np.trace(Gt @ Sc @ Gt.T)))
    width = max(r.shape[0] for r in rows)
    stack = np.zeros((len(rows), width, n))
    for j, r in enumerate(rows):
        stack[j, : r.shape[0]] = r
    return Readouts(tuple(names), frozen(stack), frozen(np.array(extra)), frozen(np.array(prior)))


def observability(C: FloatArray, A: FloatArray) -> FloatArray:
    """``[C; C A; ...; C A^(n-1)]``."""
    blocks = [np.array(C)]
    for _ in range(A.shape[0] - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


@dataclass(frozen=True, eq=False)
class Stationary:
    """The limit of ``Pi`` for a fixed-gain attacker: ``values`` per readout (``None``
    when ``rho(Aw) >= 1``: the error grows without bound or never settles)."""

    spectral_radius: float
    values: FloatArray | None
    Pi: FloatArray | None


def augmented_lyapunov(A: FloatArray, Q: FloatArray) -> FloatArray:
    """``X = A X A^T + Q`` by the Kronecker form (scipy's ``direct`` method), residual-checked.

    The augmented matrices are small (``n <= ~30``); scipy's default for ``n >= 10`` (a
    bilinear transform) warns and perturbs when two eigenvalues multiply to ``-1`` or sit at
    0 and ``+-1``, which deadbeat error dynamics (a tapped ``u = Cc xc``) produce.
    """
    X = symmetrised(np.asarray(scipy.linalg.solve_discrete_lyapunov(A, Q, method="direct")))
    res = relative_residual(X, A @ X @ A.T + Q)
    if not np.isfinite(res) or res > RESIDUAL_RTOL:
        raise TheoryError(f"augmented error covariance: Lyapunov residual {res:.2e}")
    return X


def stationary(t: kern.Truth, a: kern.Attacker, r: Readouts) -> Stationary:
    """Discrete Lyapunov solution of the augmented system for the fixed ``F, G`` of ``a``."""
    A, E = kern.augmented(t, a.F, a.G, a.n_x)
    rho = spectral_radius(A)
    if not rho < 1.0 - STABLE_MARGIN:
        return Stationary(rho, None, None)
    try:
        Pi = augmented_lyapunov(A, E @ t.W @ E.T)
    except TheoryError:
        return Stationary(rho, None, None)
    vals = np.array([np.trace(M @ Pi @ M.T) for M in r.M]) + r.extra
    return Stationary(rho, frozen(vals), frozen(Pi))


@dataclass(frozen=True, eq=False)
class Sequence:
    """``Pi(k)`` read out over ``k = 0..steps`` (see :func:`kern.joint`)."""

    values: FloatArray  # (steps + 1, readouts); inf after a divergence
    belief: FloatArray  # attacker's own tr Sc^(k) (kalman); zeros for a fixed gain
    diag: FloatArray | None  # diag Cov(e_c)(k), when asked for
    attacker_converged_at: int | None
    converged_at: int | None
    unstable_at: int | None
    overflow_at: int | None

    @property
    def bounded(self) -> bool:
        return self.unstable_at is None and self.overflow_at is None


def sequence(
    t: kern.Truth,
    a: kern.Attacker,
    r: Readouts,
    Pi0: FloatArray,
    missing: BoolArray,
    *,
    rtol: float,
    patience: int,
    store_diag: bool = False,
    stop_unstable: bool = True,
    unstable_tol: float = 1e-9,
) -> Sequence:
    """Run the augmented recursion over ``len(missing)`` samples (``missing[k]``: no ``y(k)``)."""
    steps = int(missing.shape[0])
    nc = t.Az_prime.shape[0] - t.c0
    out = np.empty((steps + 1, r.M.shape[0]))
    belief = np.empty(steps + 1)
    diag = np.empty((steps + 1 if store_diag else 0, nc))
    rule = kern.Rule(float(rtol), int(patience), float(unstable_tol), BLOWUP, bool(stop_unstable))
    miss = np.ascontiguousarray(missing, dtype=np.bool_)
    with np.errstate(over="ignore", invalid="ignore"):
        ac, cv, un, ov = kern.joint(
            t, a, rule, np.ascontiguousarray(Pi0), miss, np.array(r.M), np.array(r.extra),
            out, belief, diag,
        )  # fmt: skip

    def opt(v: int) -> int | None:
        return None if v < 0 else int(v)

    return Sequence(
        frozen(out), frozen(belief), frozen(diag) if store_diag else None,
        opt(ac), opt(cv), opt(un), opt(ov),
    )  # fmt: skip
