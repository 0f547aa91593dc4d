"""Closed-loop simulation of plant and controller (paper eqs. 1-2, Section 2.1).

::

    x(k+1)  = A x(k) + B u(k) + w(k),            y(k) = C x(k) + v(k)
    xc(k+1) = Ac xc(k) + Bc y(k) + nu(k),         u(k) = Cc xc(k) + Dc y(k)

with ``w ~ N(0, Sigma_w)``, ``v ~ N(0, Sigma_v)`` and, when the model has ``Sigma_nu``, the
defence noise ``nu ~ N(0, Sigma_nu)`` of Section 4.1. ``y`` here is the deviation from the
operating point; a model with ``y_offset`` reports ``y + y_offset`` as the measurement (what
the plant outputs), while the controller works on ``y`` itself.

The initial state ``z(0) = [x(0); xc(0)]`` is drawn from the stationary distribution
``N(0, Sigma0)`` (Assumption 3), so the trajectory starts in steady state as the paper
assumes.

Noise is drawn from ``numpy.random.default_rng(seed)`` in a fixed order: first ``n_z``
standard normals for ``z(0)``, then for each sample ``k`` the ``n_x + n_y (+ n_c)``
standard normals of ``[w(k); v(k) (; nu(k))]``, row after row. Blocks draw consecutive
rows of that one stream, so the result does not depend on the block size. Covariances
are factored by ``eigh`` (``Sigma = F F^T``, ``F = V sqrt(max(lambda, 0))``), not by
Cholesky, because ``Sigma_w`` and ``Sigma_nu`` may be singular.

Two engines run the recursion: a numba kernel (explicit loops, ``cache=True``) and a
plain numpy per-sample loop, the reference the tests compare it with.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np

from confaudit._jit import kernel
from confaudit._validate import FloatArray, frozen
from confaudit.errors import ModelError, RecordError
from confaudit.limits import check_seed, check_steps
from confaudit.maths.closedloop import closed_loop
from confaudit.model._display import compact_repr
from confaudit.model.records import Model

Backend = Literal["numba", "numpy"]

#: Samples simulated per block: bounds memory and how long a stop request waits.
DEFAULT_BLOCK_SIZE = 1 << 14
#: Largest number of samples: the log's ``sequence`` field is a uint32.


@dataclass(frozen=True, eq=False)
class LoopMatrices:
    """What the recursion needs, taken from a model: matrices and noise factors.

    ``F_w``, ``F_v``, ``F_nu`` and ``F_0`` satisfy ``F F^T = Sigma`` for ``Sigma_w``,
    ``Sigma_v``, ``Sigma_nu`` and ``Sigma0``; ``F_nu`` has zero columns when the model has
    no ``Sigma_nu`` (then no ``nu`` is drawn at all). ``y_offset`` is zero when absent.
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    Ac: FloatArray
    Bc: FloatArray
    Cc: FloatArray
    Dc: FloatArray
    F_w: FloatArray
    F_v: FloatArray
    F_nu: FloatArray
    F_0: FloatArray
    y_offset: FloatArray

    @property
    def n_x(self) -> int:
        return int(self.A.shape[0])

    @property
    def n_c(self) -> int:
        return int(self.Ac.shape[0])

    @property
    def n_y(self) -> int:
        return int(self.C.shape[0])

    @property
    def n_u(self) -> int:
        return int(self.B.shape[1])

    @property
    def n_noise(self) -> int:
        """Standard normals drawn per sample: ``n_x + n_y (+ n_c with Sigma_nu)``."""
        return self.n_x + self.n_y + int(self.F_nu.shape[1])


@dataclass(frozen=True, eq=False)
class Block:
    """Samples ``start .. start + samples - 1`` of a simulated trajectory (one row each).

    ``y`` is the measurement as the plant outputs it (``y_offset`` added back).
    """

    def __repr__(self) -> str:
        return compact_repr(self)

    start: int
    y: FloatArray
    u: FloatArray
    x: FloatArray
    xc: FloatArray

    @property
    def samples(self) -> int:
        return int(self.y.shape[0])


def psd_factor(Sigma: FloatArray) -> FloatArray:
    """``F`` with ``F F^T = Sigma`` for a symmetric PSD ``Sigma`` (by ``eigh``).

    Rounding-sized negative eigenvalues are clipped to zero, so singular covariances
    (a noise-free state, a rank-deficient ``Sigma_w``) are fine.
    """
    lam, V = np.linalg.eigh(0.5 * (Sigma + Sigma.T))
    return frozen(V * np.sqrt(np.clip(lam, 0.0, None)))


def loop_matrices(model: Model) -> LoopMatrices:
    """Matrices and noise factors of ``model``'s closed loop.

    Raises
    ------
    ModelError
        The model has no plant or no actuator map (``u`` cannot be simulated), or the
        closed loop is not stable, so there is no stationary ``Sigma0`` to start from
        (Assumption 2).
    """
    plant, ctrl = model.plant, model.controller
    if plant is None:
        raise ModelError("plant: a recording simulates the plant, so the model needs a [plant]")
    cl = closed_loop(model)  # also refuses a controller without C, D
    if cl.Sigma0 is None:
        raise ModelError(
            f"the closed loop is not stable (rho(Az') = {cl.closed_loop_spectral_radius:.6g}"
            " >= 1): no stationary distribution to start a recording from (Assumption 2)"
        )
    if ctrl.C is None or ctrl.D is None:  # closed_loop refuses this already
        raise ModelError("controller.C: a recording needs the actuator map (C and D)")
    F_nu = (
        psd_factor(ctrl.Sigma_nu) if ctrl.Sigma_nu is not None else frozen(np.zeros((ctrl.n_c, 0)))
    )
    y_offset = ctrl.y_offset if ctrl.y_offset is not None else frozen(np.zeros(plant.n_y))
    return LoopMatrices(
        A=plant.A,
        B=plant.B,
        C=plant.C,
        Ac=ctrl.A,
        Bc=ctrl.B,
        Cc=ctrl.C,
        Dc=ctrl.D,
        F_w=psd_factor(plant.Sigma_w),
        F_v=psd_factor(plant.Sigma_v),
        F_nu=F_nu,
        F_0=psd_factor(cl.Sigma0),
        y_offset=frozen(y_offset),
    )


def simulate_blocks(
    model: Model | LoopMatrices,
    steps: int,
    seed: int,
    *,
    block_size: int = DEFAULT_BLOCK_SIZE,
    backend: Backend = "numba",
) -> Iterator[Block]:
    """Simulate ``steps`` samples of the closed loop, yielding them block by block.

    The generator is lazy: a consumer that stops iterating stops the simulation at a
    block boundary. Results are identical for every ``block_size``.

    Parameters
    ----------
    model
        The model (needs a plant and the actuator map), or its :class:`LoopMatrices`.
    steps
        Number of samples ``k = 0 .. steps-1``.
    seed
        Seed of ``numpy.random.default_rng``.
    block_size
        Samples per block.
    backend
        ``"numba"`` (the kernel) or ``"numpy"`` (the per-sample reference loop).
    """
    check_steps(steps)
    check_seed(seed)
    if block_size < 1:
        raise RecordError(f"block_size: must be >= 1, got {block_size}")
    m = model if isinstance(model, LoopMatrices) else loop_matrices(model)
    return _blocks(m, int(steps), int(seed), int(block_size), backend)


def _blocks(
    m: LoopMatrices, steps: int, seed: int, block_size: int, backend: Backend
) -> Iterator[Block]:
    rng = np.random.default_rng(seed)
    z0 = m.F_0 @ rng.standard_normal(m.n_x + m.n_c)
    x = np.array(z0[: m.n_x])
    xc = np.array(z0[m.n_x :])
    run = _run_block_numba if backend == "numba" else _run_block_numpy
    start = 0
    while start < steps:
        n = min(block_size, steps - start)
        e = rng.standard_normal((n, m.n_noise))
        y = np.empty((n, m.n_y))
        u = np.empty((n, m.n_u))
        xs = np.empty((n, m.n_x))
        xcs = np.empty((n, m.n_c))
        run(
            m.A, m.B, m.C, m.Ac, m.Bc, m.Cc, m.Dc, m.F_w, m.F_v, m.F_nu, m.y_offset,
            e, x, xc, y, u, xs, xcs,
        )  # fmt: skip
        yield Block(start, y, u, xs, xcs)
        start += n


def simulate(
    model: Model | LoopMatrices, steps: int, seed: int, *, backend: Backend = "numba"
) -> Block:
    """The whole trajectory of :func:`simulate_blocks` as one :class:`Block`."""
    parts = list(simulate_blocks(model, steps, seed, backend=backend))
    return Block(
        0,
        np.concatenate([b.y for b in parts]),
        np.concatenate([b.u for b in parts]),
        np.concatenate([b.x for b in parts]),
        np.concatenate([b.xc for b in parts]),
    )


@kernel()
def _matvec_add(M: FloatArray, v: FloatArray, out: FloatArray) -> None:  # pragma: no cover
    for i in range(M.shape[0]):
        s = out[i]
        for j in range(M.shape[1]):
            s += M[i, j] * v[j]
        out[i] = s


@kernel()
def _run_block_numba(
    A: FloatArray,
    B: FloatArray,
    C: FloatArray,
    Ac: FloatArray,
    Bc: FloatArray,
    Cc: FloatArray,
    Dc: FloatArray,
    F_w: FloatArray,
    F_v: FloatArray,
    F_nu: FloatArray,
    y_offset: FloatArray,
    e: FloatArray,
    x: FloatArray,
    xc: FloatArray,
    out_y: FloatArray,
    out_u: FloatArray,
    out_x: FloatArray,
    out_xc: FloatArray,
) -> None:  # pragma: no cover - compiled; checked against _run_block_numpy
    """Eqs. (1)-(2) over one block; ``x``, ``xc`` carry the state in and out."""
    n_x, n_c, n_y, n_u = A.shape[0], Ac.shape[0], C.shape[0], B.shape[1]
    n_nu = F_nu.shape[1]
    y = np.empty(n_y)
    u = np.empty(n_u)
    x_next = np.empty(n_x)
    xc_next = np.empty(n_c)
    for k in range(e.shape[0]):
        ek = e[k]
        # y = C x + F_v e_v
        y[:] = 0.0
        _matvec_add(C, x, y)
        _matvec_add(F_v, ek[n_x : n_x + n_y], y)
        # u = Cc xc + Dc y
        u[:] = 0.0
        _matvec_add(Cc, xc, u)
        _matvec_add(Dc, y, u)
        for i in range(n_y):
            out_y[k, i] = y[i] + y_offset[i]
        out_u[k, :] = u
        out_x[k, :] = x
        out_xc[k, :] = xc
        # x+ = A x + B u + F_w e_w
        x_next[:] = 0.0
        _matvec_add(A, x, x_next)
        _matvec_add(B, u, x_next)
        _matvec_add(F_w, ek[:n_x], x_next)
        # xc+ = Ac xc + Bc y (+ F_nu e_nu)
        xc_next[:] = 0.0
        _matvec_add(Ac, xc, xc_next)
        _matvec_add(Bc, y, xc_next)
        if n_nu > 0:
            _matvec_add(F_nu, ek[n_x + n_y :], xc_next)
        x[:] = x_next
        xc[:] = xc_next


def _run_block_numpy(
    A: FloatArray,
    B: FloatArray,
    C: FloatArray,
    Ac: FloatArray,
    Bc: FloatArray,
    Cc: FloatArray,
    Dc: FloatArray,
    F_w: FloatArray,
    F_v: FloatArray,
    F_nu: FloatArray,
    y_offset: FloatArray,
    e: FloatArray,
    x: FloatArray,
    xc: FloatArray,
    out_y: FloatArray,
    out_u: FloatArray,
    out_x: FloatArray,
    out_xc: FloatArray,
) -> None:
    """Reference for :func:`_run_block_numba`: the same recursion, one numpy step per sample."""
    n_x, n_y = A.shape[0], C.shape[0]
    for k in range(e.shape[0]):
        w = F_w @ e[k, :n_x]
        v = F_v @ e[k, n_x : n_x + n_y]
        nu = F_nu @ e[k, n_x + n_y :]
        y = C @ x + v
        u = Cc @ xc + Dc @ y
        out_y[k] = y + y_offset
        out_u[k] = u
        out_x[k] = x
        out_xc[k] = xc
        x[:] = A @ x + B @ u + w
        xc[:] = Ac @ xc + Bc @ y + nu
