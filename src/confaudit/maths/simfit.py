"""How well a controller reproduces a log: the free-run simulation fit of ``u`` from ``y``.

What a control engineer reads (the normalised-RMSE fit of MATLAB's ``compare``): the
controller of eq. (2)::

    xc(k+1) = Ac xc(k) + Bc (y(k) - y0),     u^(k) = Cc xc(k) + Dc (y(k) - y0),

is driven by the logged ``y`` alone over a stretch of the log, from one initial state, and
its output ``u^`` is compared with the logged ``u``, per actuator channel ``j``::

    fit_j = 100 (1 - ||u_j - u^_j|| / ||u_j - mean(u_j)||)   (in %).

100 % is a perfect reproduction, 0 % no better than the mean, negative worse. Unlike a
one-step or windowed residual, where every short window gets its own best state, the
free run lets an error in the dynamics accumulate, so a wrong model cannot hide.

The initial state is estimated by least squares on the first ``INITIAL_SAMPLES`` samples
(at least ``INITIAL_PER_STATE`` per state) of each stretch: with the zero-state response
``u0`` of those samples, ``x0`` solves ``[Cc; Cc Ac; ...] x0 = u - u0`` (rows where ``u``
is logged). A stretch is a run of consecutive samples with ``y`` finite: the controller
cannot be driven across a gap in ``y``, so the simulation restarts after each one (a new
initial state) and the number of stretches is reported; samples without ``u`` drive the
simulation but are not compared.

The recursion runs in the complex Schur basis of ``Ac`` (``Ac = Z T Z^H``, ``Z`` unitary,
``T`` upper triangular): each Schur coordinate is a first-order recursion driven by the
input and the coordinates after it, computed by :func:`scipy.signal.lfilter` in compiled
code, with the rounding of the direct recursion (``Z`` is unitary).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.linalg

from confaudit._validate import FloatArray, frozen

#: A fit below this (in %, any channel) is a poor one: warned about.
POOR_FIT = 50.0
#: Samples at the start of a stretch the initial state is estimated from.
INITIAL_SAMPLES = 50
#: ... and at least this many per state.
INITIAL_PER_STATE = 5
#: A stretch shorter than this many samples beyond its initial ones is not simulated.
MIN_COMPARED = 1
#: Samples simulated per block (the memory of the recursion beside ``u``).
BLOCK = 1 << 15

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class SimulationFit:
    """The free-run fit of ``u`` over a stretch of a log (module docstring).

    Attributes
    ----------
    fit
        Per actuator channel, in %; NaN where ``u`` is constant over the samples compared
        (no variation to fit) or nothing was compared; ``-inf`` where the simulation
        diverged (overflow).
    start, stop
        The half-open sample range simulated.
    compared
        Samples where both ``u`` and the simulation exist (those the fit is over).
    stretches
        Runs of consecutive finite ``y`` simulated, each from its own initial state.
    initial_samples
        Samples at the start of each stretch its initial state was estimated from.
    """

    fit: FloatArray
    start: int
    stop: int
    compared: int
    stretches: int
    initial_samples: int

    @property
    def worst(self) -> float:
        """The lowest fit over the channels with one (NaN when none has)."""
        ok = self.fit[~np.isnan(self.fit)]
        return float(np.min(ok)) if ok.size else float("nan")

    def poor(self, threshold: float = POOR_FIT) -> bool:
        """Whether some channel fits below ``threshold`` % (or nothing could be compared)."""
        return self.compared == 0 or bool(np.any(self.fit < threshold))


def initial_samples(order: int) -> int:
    """Samples the initial state of a stretch is estimated from, for a state of ``order``."""
    return max(INITIAL_SAMPLES, INITIAL_PER_STATE * order)


def simulation_fit(
    A: FloatArray,
    B: FloatArray,
    C: FloatArray,
    D: FloatArray,
    y_offset: FloatArray,
    y: FloatArray,
    u: FloatArray,
    start: int = 0,
    stop: int | None = None,
) -> SimulationFit:
    """The free-run fit of the controller ``(A, B, C, D, y_offset)`` on ``y[start:stop]``,
    ``u[start:stop]`` (module docstring); ``y``, ``u`` are ``N x n_y``, ``N x n_u`` with NaN
    where a sample is missing."""
    stop = y.shape[0] if stop is None else stop
    dy = np.asarray(y[start:stop], dtype=float) - np.asarray(y_offset, dtype=float)
    uu = np.asarray(u[start:stop], dtype=float)
    n, p = A.shape[0], C.shape[0]
    k0 = initial_samples(n)
    u_hat = np.full_like(uu, np.nan)
    stretches = 0
    for a, b in true_runs(np.all(np.isfinite(dy), axis=1)):
        if b - a < min(k0, n + 1) + MIN_COMPARED:
            continue
        stretches += 1
        u_hat[a:b] = _free_run(A, B, C, D, dy[a:b], uu[a : min(b, a + k0)])
    with np.errstate(over="ignore", invalid="ignore"):
        both = np.all(np.isfinite(uu), axis=1) & ~np.all(np.isnan(u_hat), axis=1)
        fit = np.full(p, np.nan)
        for j in range(p):
            if not both.any():
                break
            uj, hj = uu[both, j], u_hat[both, j]
            spread = float(np.linalg.norm(uj - np.mean(uj)))
            miss = float(np.linalg.norm(uj - hj))
            if not np.isfinite(miss):
                fit[j] = -np.inf
            elif spread > 0.0:
                fit[j] = 100.0 * (1.0 - miss / spread)
    return SimulationFit(
        fit=frozen(fit),
        start=int(start),
        stop=int(stop),
        compared=int(np.count_nonzero(both)),
        stretches=stretches,
        initial_samples=k0,
    )


def true_runs(mask: BoolArray) -> list[tuple[int, int]]:
    """Half-open ``[a, b)`` runs where ``mask`` is true, in order."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def outside_range(values: FloatArray, y: FloatArray) -> list[int]:
    """Channels ``j`` where ``values[j]`` lies outside ``[min y_j, max y_j]`` over the finite
    samples (a channel without any is not judged)."""
    out = []
    for j in range(y.shape[1]):
        col = y[:, j][np.isfinite(y[:, j])]
        if col.size and not col.min() <= values[j] <= col.max():
            out.append(j)
    return out


def _free_run(
    A: FloatArray, B: FloatArray, C: FloatArray, D: FloatArray, dy: FloatArray, u0: FloatArray
) -> FloatArray:
    """``u^`` over one stretch, from the least-squares initial state on ``u0`` (its first
    samples)."""
    n = A.shape[0]
    k = u0.shape[0]
    # zero-state response and C A^k over the first k samples: a short plain recursion
    obs = np.empty((k, C.shape[0], n))
    zs = np.empty((k, C.shape[0]))
    x = np.zeros(n)
    M = np.array(C, dtype=float)
    for t in range(k):
        zs[t] = C @ x + D @ dy[t]
        obs[t] = M
        x = A @ x + B @ dy[t]
        M = M @ A
    rows = np.all(np.isfinite(u0), axis=1)
    x0 = np.zeros(n)
    if rows.any():
        O = obs[rows].reshape(-1, n)
        r = (u0[rows] - zs[rows]).reshape(-1)
        with np.errstate(over="ignore", invalid="ignore"):
            if np.all(np.isfinite(O)):
                x0 = np.asarray(scipy.linalg.lstsq(O, r)[0], dtype=float)
    return _simulate(A, B, C, D, dy, x0)


def _simulate(
    A: FloatArray, B: FloatArray, C: FloatArray, D: FloatArray, dy: FloatArray, x0: FloatArray
) -> FloatArray:
    """``u(k) = C x(k) + D dy(k)``, ``x(k+1) = A x(k) + B dy(k)``, ``x(0) = x0``, in the
    complex Schur basis (module docstring), by blocks of ``BLOCK`` samples (the state
    carried from one to the next) so that the memory beside ``u`` is one block's."""
    import scipy.signal  # 0.9 s to import: only an audit that replays u pays it

    n, N = A.shape[0], dy.shape[0]
    T, Z = scipy.linalg.schur(A, output="complex")
    ZhB = Z.conj().T @ B
    z0 = Z.conj().T @ x0
    out: FloatArray = np.empty((N, C.shape[0]))
    with np.errstate(over="ignore", invalid="ignore"):
        for a in range(0, N, BLOCK):
            d = dy[a : a + BLOCK]
            f = d @ ZhB.T  # the input in the Schur basis, samples x n
            z = np.empty((d.shape[0], n), dtype=complex)
            for i in range(n - 1, -1, -1):
                g = f[:, i] + z[:, i + 1 :] @ T[i, i + 1 :]
                lam = T[i, i]
                # w(t) = lam w(t-1) + g(t) with w(-1) = z_i(0): w(t) = z_i(t+1)
                w = scipy.signal.lfilter([1.0], [1.0, -lam], g, zi=np.array([lam * z0[i]]))[0]
                z[0, i] = z0[i]
                z[1:, i] = w[:-1]
            z0 = T @ z[-1] + f[-1]
            out[a : a + BLOCK] = (z @ Z.T).real @ C.T + d @ D.T
    return out
