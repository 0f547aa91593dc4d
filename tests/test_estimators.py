"""The attacker's estimators against independent references.

References: filterpy's ``KalmanFilter`` (update then ``predict(u=y)`` with ``F = Az``,
``B = S R^-1``; an explicit prediction-only step with ``F = Az'``, ``Q = Q'`` on a missing
sample), a plain numpy loop in the *correlated* form written here (no decorrelation at
all), the numpy backend, :mod:`confaudit.maths.riccati` and :func:`theory.fixed_gain`, and the
statistics of closed loops simulated here with a seeded numpy loop.

"Relative" agreement is judged per sample against the largest size the reference series
has had so far, ``|a(k) - b(k)|_inf <= rtol * max_{j <= k} |b(j)|_inf``: rounding in a
recursion scales with what has flowed through it, so a quantity that decays to zero
(``Sc(k)`` for K_S) is held to ``rtol`` of its initial size and a growing one (an unstable
replica) to ``rtol`` of its current size.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from confaudit.errors import LogError, ModelError
from confaudit.maths import riccati
from confaudit.maths.closedloop import ClosedLoop, closed_loop, spectral_radius
from confaudit.maths.estimators.replay import (
    ESTIMATORS,
    EstimatorOptions,
    KalmanTrace,
    ObserverTrace,
    PredictorTrace,
    ReplicaTrace,
    applicable_estimators,
    missing_samples,
    run_estimators,
    run_kalman,
    run_observer,
    run_replica,
)
from confaudit.maths.theory import fixed_gain, observer_gain
from confaudit.model.file import load_model, resolve_model_path
from confaudit.model.records import Controller, Model, Plant

RTOL = 1e-9
MODELS = ("KS", "KU", "KI")
N_SIM = 20_000  # long enough for the statistical checks
N_REF = 1_500  # samples replayed through the slow references


@dataclass(frozen=True)
class Sim:
    model: Model
    cl: ClosedLoop
    y: np.ndarray
    x: np.ndarray
    xc: np.ndarray


def simulate(model: Model, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closed loop of eq. (1)-(2) from ``z(0) ~ N(0, Sigma0)`` (Assumption 3)."""
    rng = np.random.default_rng(seed)
    p, c = model.plant, model.controller
    assert p is not None
    assert c.C is not None
    assert c.D is not None
    cl = closed_loop(model)
    assert cl.Sigma0 is not None
    z0 = rng.multivariate_normal(np.zeros(cl.n_z), cl.Sigma0)
    x, xc = z0[: p.n_x], z0[p.n_x :]
    w = rng.standard_normal((steps, p.n_x)) @ np.linalg.cholesky(p.Sigma_w).T
    v = rng.standard_normal((steps, p.n_y)) @ np.linalg.cholesky(p.Sigma_v).T
    Y, X, XC = np.empty((steps, p.n_y)), np.empty((steps, p.n_x)), np.empty((steps, c.n_c))
    for k in range(steps):
        y = p.C @ x + v[k]
        Y[k], X[k], XC[k] = y, x, xc
        u = c.C @ xc + c.D @ y
        x, xc = p.A @ x + p.B @ u + w[k], c.A @ xc + c.B @ y
    return Y, X, XC


@pytest.fixture(scope="module")
def sims() -> dict[str, Sim]:
    out = {}
    for i, name in enumerate(MODELS):
        model = load_model(resolve_model_path(f"three-tank-{name}.toml"))
        y, x, xc = simulate(model, N_SIM, seed=100 + i)
        out[name] = Sim(model, closed_loop(model), y, x, xc)
    return out


def with_gaps(y: np.ndarray) -> np.ndarray:
    """Missing samples: the first, an isolated one, a partial row, a long run, the last."""
    g = np.array(y[:N_REF])
    g[0] = np.nan
    g[57] = np.nan
    g[90, 1] = np.nan
    g[400:700] = np.nan
    g[1100:1103] = np.inf
    g[-1] = np.nan
    return g


def assert_rel(a: np.ndarray, b: np.ndarray, rtol: float = RTOL) -> None:
    """``|a(k) - b(k)|_inf <= rtol * max_{j <= k} |b(j)|_inf`` for every sample ``k``, and
    NaN in the same places (see the module docstring)."""
    a2 = np.asarray(a).reshape(len(a), -1)
    b2 = np.asarray(b).reshape(len(b), -1)
    assert a2.shape == b2.shape
    same_nan = np.isnan(a2) == np.isnan(b2)
    assert same_nan.all(), f"NaN patterns differ at rows {np.flatnonzero(~same_nan.all(1))[:5]}"
    if not a2.size:
        return
    size = np.fmax.accumulate(np.nanmax(np.abs(b2), axis=1, initial=0.0))
    err = np.nanmax(np.abs(a2 - b2), axis=1, initial=0.0)
    worst = float(np.max(err / np.where(size > 0, size, 1.0)))
    assert worst <= rtol, f"relative difference {worst:.3g} > {rtol:g}"


def filterpy_predictor(
    cl: ClosedLoop, y: np.ndarray, offset: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """The paper's one-step predictor with filterpy (priors read before each update)."""
    assert cl.Sigma0 is not None
    kf = KalmanFilter(dim_x=cl.n_z, dim_z=cl.n_y, dim_u=cl.n_y)
    kf.F, kf.B, kf.H = np.array(cl.Az), np.array(cl.SRinv), np.array(cl.Cz)
    kf.Q, kf.R, kf.P = np.array(cl.Q), np.array(cl.R), np.array(cl.Sigma0)
    kf.x = np.zeros((cl.n_z, 1))
    N = len(y)
    out = {
        "z": np.empty((N, cl.n_z)),
        "diag": np.empty((N, cl.n_c)),
        "r": np.full((N, cl.n_y), np.nan),
        "Sy": np.empty((N, cl.n_y, cl.n_y)),
        "nis": np.full(N, np.nan),
    }
    blk = cl.controller_block
    for k in range(N):
        out["z"][k] = kf.x[:, 0]
        out["diag"][k] = np.diag(kf.P)[blk]
        out["Sy"][k] = cl.Cz @ kf.P @ cl.Cz.T + cl.R
        yk = y[k] - (0.0 if offset is None else offset)
        if not np.isfinite(yk).all():
            kf.update(None)
            kf.predict(F=np.array(cl.Az_prime), Q=np.array(cl.Q_prime))
            continue
        kf.update(yk)
        out["r"][k] = kf.y[:, 0]
        out["nis"][k] = float(kf.y[:, 0] @ np.linalg.solve(kf.S, kf.y[:, 0]))
        kf.predict(u=yk.reshape(-1, 1))
    return out


def correlated_predictor(cl: ClosedLoop, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Kalman predictor of the *correlated* system eq. (3), no decorrelation::

    K' = (Az' S Cz^T + S_cross) (Cz S Cz^T + R)^-1,  z^ <- Az' z^ + K' (y - Cz z^),
    S <- Az' S Az'^T + Q' - K' (Cz S Cz^T + R) K'^T;   a missing y: K' = 0.
    """
    assert cl.Sigma0 is not None
    S, z = np.array(cl.Sigma0), np.zeros(cl.n_z)
    Z, D = np.empty((len(y), cl.n_z)), np.empty((len(y), cl.n_c))
    for k in range(len(y)):
        Z[k], D[k] = z, np.diag(S)[cl.controller_block]
        Sy = cl.Cz @ S @ cl.Cz.T + cl.R
        if np.isfinite(y[k]).all():
            K = np.linalg.solve(Sy, (cl.Az_prime @ S @ cl.Cz.T + cl.S).T).T
            z = cl.Az_prime @ z + K @ (y[k] - cl.Cz @ z)
            S = cl.Az_prime @ S @ cl.Az_prime.T + cl.Q_prime - K @ Sy @ K.T
        else:
            z = cl.Az_prime @ z
            S = cl.Az_prime @ S @ cl.Az_prime.T + cl.Q_prime
        S = 0.5 * (S + S.T)
    return Z, D


# --- agreement with the references -------------------------------------------------------


@pytest.mark.parametrize("name", MODELS)
def test_kalman_matches_filterpy_with_gaps(sims: dict[str, Sim], name: str) -> None:
    s = sims[name]
    y = with_gaps(s.y)
    k = run_kalman(s.model, y, closed=s.cl)
    ref = filterpy_predictor(s.cl, y)
    assert_rel(k.xc_hat, ref["z"][:, s.cl.controller_block])
    assert_rel(k.x_hat, ref["z"][:, : s.cl.n_x])
    assert_rel(k.sigma_c_diag, ref["diag"])
    assert_rel(k.innovation, ref["r"])
    assert_rel(k.innovation_cov, ref["Sy"])
    assert_rel(k.nis, ref["nis"])


@pytest.mark.parametrize("name", MODELS)
def test_kalman_matches_correlated_form(sims: dict[str, Sim], name: str) -> None:
    """The decorrelated predictor and its gap step equal the correlated-form filter."""
    s = sims[name]
    y = with_gaps(s.y)
    k = run_kalman(s.model, y, closed=s.cl)
    Z, D = correlated_predictor(s.cl, y)
    assert_rel(k.xc_hat, Z[:, s.cl.controller_block])
    assert_rel(k.x_hat, Z[:, : s.cl.n_x])
    assert_rel(k.sigma_c_diag, D)


def _finite_prefix(*traces: Any) -> int:
    """Samples before the first estimate overflows (an unstable ``Ac`` in observer/replica)."""
    ends = [t.diverged_at for t in traces if t.diverged_at is not None]
    return min(ends) - 5 if ends else len(traces[0].xc_hat)


def _lasting_toggles(frozen: np.ndarray, shortest: int = 20) -> np.ndarray:
    """Where ``frozen`` changes, freezes shorter than ``shortest`` samples left out."""
    f = np.asarray(frozen, dtype=bool).copy()
    edges = np.flatnonzero(np.diff(np.concatenate([[False], f, [False]]).astype(np.int8)))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if stop - start < shortest and stop < f.size:  # a brief freeze, ended within the run
            f[start:stop] = False
    return np.flatnonzero(np.diff(f))


@pytest.mark.parametrize("name", MODELS)
def test_numba_matches_numpy(sims: dict[str, Sim], name: str) -> None:
    s = sims[name]
    y = with_gaps(s.y)
    fast = run_estimators(s.model, y, backend="numba", closed=s.cl)
    slow = run_estimators(s.model, y, backend="numpy", closed=s.cl)
    assert tuple(fast) == tuple(slow) == ESTIMATORS
    for est in ESTIMATORS:
        a, b = fast[est], slow[est]
        assert type(a) is type(b)
        end = _finite_prefix(a, b)
        assert_rel(a.xc_hat[:end], b.xc_hat[:end])
        np.testing.assert_array_equal(a.missing, b.missing)
        if a.diverged_at is not None or b.diverged_at is not None:
            assert a.diverged_at is not None
            assert b.diverged_at is not None
            assert abs(a.diverged_at - b.diverged_at) <= 5
        if isinstance(a, PredictorTrace):
            assert isinstance(b, PredictorTrace)
            # a diverging error covariance (K_U observer) turns ill-conditioned, then
            # overflows; the NIS carries cond(Sy) * eps of rounding, so compare where
            # cond(Sy) <= 1e6 in both
            for t in (a, b):
                with np.errstate(invalid="ignore"):
                    cond = np.linalg.cond(np.nan_to_num(t.innovation_cov, nan=np.inf))
                bad = np.flatnonzero(~(cond <= 1e6))
                end = min(end, int(bad[0])) if bad.size else end
            if est == "kalman":
                assert end == len(a.nis)
            for field in ("x_hat", "innovation", "innovation_cov", "nis", "sigma_c_diag"):
                assert_rel(getattr(a, field)[:end], getattr(b, field)[:end])
            # the freeze happens inside a one-ulp cycle: its step depends on rounding, so the
            # two engines may freeze a few samples apart, and one may freeze for a few
            # samples where the other does not (the values agree regardless): compare the
            # freezes that last, each to within 10 samples
            ta, tb = (_lasting_toggles(t.gain_constant[:end]) for t in (a, b))
            assert ta.size == tb.size, (ta, tb)
            assert np.all(np.abs(ta - tb) <= 10), (ta, tb)
            assert (a.converged_at is None) == (b.converged_at is None)


@pytest.mark.parametrize("name", MODELS)
def test_observer_controller_block_is_the_replica(sims: dict[str, Sim], name: str) -> None:
    """Theorem 2's observer with ``Lz = [Lbar; 0]`` updates ``xc^`` exactly as the replica."""
    s = sims[name]
    y = s.y[:N_REF]
    out = run_estimators(s.model, y, ("observer", "replica"), closed=s.cl)
    end = _finite_prefix(out["observer"], out["replica"])
    assert_rel(out["observer"].xc_hat[:end], out["replica"].xc_hat[:end])
    Lz = observer_gain(s.cl)
    assert Lz is not None
    np.testing.assert_array_equal(out["observer"].gain, Lz)


@pytest.mark.parametrize("name", MODELS)
def test_kalman_covariance_is_the_riccati_sequence(sims: dict[str, Sim], name: str) -> None:
    """Without gaps the kalman's covariance is :func:`riccati.recursion`, same freeze rule."""
    s = sims[name]
    assert s.cl.Sigma0 is not None
    k = run_kalman(s.model, s.y[:N_REF], closed=s.cl)
    seq = riccati.recursion(
        s.cl.Az, s.cl.Cz, s.cl.Q, s.cl.R, s.cl.Sigma0, N_REF - 1, s.cl.controller_block,
        store_diag=True,
    )  # fmt: skip
    assert seq.diag_c is not None
    np.testing.assert_allclose(k.sigma_c_diag, seq.diag_c, rtol=1e-12, atol=1e-15)
    assert k.converged_at == seq.converged_at
    if seq.converged_at is not None:
        assert not k.gain_constant[: seq.converged_at].any()
        assert k.gain_constant[seq.converged_at :].all()
        np.testing.assert_allclose(k.gain, seq.gain, rtol=1e-12, atol=1e-15)


def test_observer_covariance_is_theorem_2(sims: dict[str, Sim]) -> None:
    s = sims["KS"]
    obs = run_observer(s.model, s.y[:N_REF], closed=s.cl)
    Lz = observer_gain(s.cl)
    assert Lz is not None
    theory = fixed_gain(s.cl, Lz)
    assert theory.perfect
    assert theory.Sigma is not None
    np.testing.assert_allclose(obs.final_covariance, theory.Sigma, rtol=1e-9, atol=1e-14)
    assert obs.converged_at is not None


# --- what the paper predicts ----------------------------------------------------------------


def test_stable_controller_errors_reach_rounding(sims: dict[str, Sim]) -> None:
    """K_S: every estimator's xc error falls to rounding (Theorems 1-2, Corollary 1)."""
    s = sims["KS"]
    out = run_estimators(s.model, s.y, closed=s.cl)
    size = np.max(np.abs(s.xc))
    for est in ESTIMATORS:
        early = np.max(np.abs(s.xc - out[est].xc_hat)[:5])
        late = np.max(np.abs(s.xc - out[est].xc_hat)[200:])
        assert early > 1e-3 * size  # started from z^(0) = 0, not at the answer
        assert late <= 1e-13 * size, (est, late / size)
    kal = out["kalman"]
    assert isinstance(kal, KalmanTrace)
    assert np.max(kal.sigma_c_diag[200:]) <= 1e-17 * np.max(kal.sigma_c_diag[0])


def test_unstable_controller_error_is_the_riccati_limit(sims: dict[str, Sim]) -> None:
    """K_U: the empirical mean |xc - xc^|^2 over the second half equals tr Sc_inf.

    Tolerance: 5 standard deviations of the sample mean of ``q(k) = |e_c(k)|^2`` for the
    stationary Gaussian error ``e(k+1) = F e(k) + noise``, ``F = Az - L_inf Cz``:
    ``Cov(q(k+j), q(k)) = 2 |[F^j Sinf]_cc|_F^2``, so
    ``Var(mean) ~ (2/M) (|Sinf_cc|^2 + 2 sum_{j>=1} |[F^j Sinf]_cc|^2)``.
    """
    s = sims["KU"]
    k = run_kalman(s.model, s.y, closed=s.cl)
    blk = s.cl.controller_block
    Sinf = np.array(k.final_covariance)
    assert k.converged_at is not None
    assert k.converged_at < 200
    q = np.sum((s.xc - k.xc_hat) ** 2, axis=1)[N_SIM // 2 :]
    F = s.cl.Az - k.gain @ s.cl.Cz
    assert spectral_radius(F) < 1.0
    G, acc = Sinf, float(np.sum(Sinf[blk, blk] ** 2))
    for _ in range(2000):
        G = F @ G
        acc += 2.0 * float(np.sum(G[blk, blk] ** 2))
    sd = np.sqrt(2.0 * acc / q.size)
    limit = float(np.trace(Sinf[blk, blk]))
    assert limit > 1.0  # confidential: the attacker's error does not vanish
    assert abs(q.mean() - limit) <= 5.0 * sd, (q.mean(), limit, sd)
    # the +-sqrt(diag) band holds the error as often as a Gaussian says (2 sigma: 95.4 %)
    inside = np.abs(s.xc - k.xc_hat) <= 2.0 * np.sqrt(k.sigma_c_diag)
    assert 0.94 <= inside[N_SIM // 2 :].mean() <= 0.97


def test_unstable_controller_breaks_the_observer_and_replica(sims: dict[str, Sim]) -> None:
    """Theorem 2: the fixed gain estimates xc only if rho(Ac) < 1; with K_U it diverges."""
    s = sims["KU"]
    out = run_estimators(s.model, s.y[:4000], ("observer", "replica"), closed=s.cl)
    for est in ("observer", "replica"):
        trace = out[est]
        assert trace.diverged_at is not None
        err = np.linalg.norm(s.xc[:500] - trace.xc_hat[:500], axis=1)
        # error grows like rho(Ac)^k = 1.5^k
        growth = np.log(err[400] / err[300]) / 100
        assert growth == pytest.approx(np.log(1.5), rel=1e-3)
    obs = out["observer"]
    assert isinstance(obs, ObserverTrace)
    assert obs.converged_at is None
    assert np.isnan(obs.final_covariance).all()


@pytest.mark.parametrize("name", MODELS)
def test_kalman_nis_is_chi_squared(sims: dict[str, Sim], name: str) -> None:
    """NIS of white N(0, Sy) innovations: mean n_y, sd of the mean sqrt(2 n_y / N)."""
    s = sims[name]
    k = run_kalman(s.model, s.y, closed=s.cl)
    m = s.cl.n_y
    assert abs(np.mean(k.nis) - m) <= 5.0 * np.sqrt(2.0 * m / N_SIM)
    # whiteness: lag-1 autocorrelation of each innovation channel ~ N(0, 1/N)
    r = k.innovation / np.sqrt(np.diagonal(k.innovation_cov, axis1=1, axis2=2))
    for i in range(m):
        rho1 = np.mean(r[1:, i] * r[:-1, i])
        assert abs(rho1) <= 5.0 / np.sqrt(N_SIM)


def test_nis_flags_a_wrong_model(sims: dict[str, Sim]) -> None:
    """Data from a loop with 4x the sensor noise of the model: NIS mean far above n_y."""
    s = sims["KS"]
    assert s.model.plant is not None
    p = s.model.plant
    noisy = Model(
        s.model.sample_time, s.model.controller, Plant(p.A, p.B, p.C, p.Sigma_w, 4 * p.Sigma_v)
    )
    y, _, _ = simulate(noisy, 4000, seed=9)
    k = run_kalman(s.model, y, closed=s.cl)
    m = s.cl.n_y
    assert np.mean(k.nis) > m + 10.0 * np.sqrt(2.0 * m / len(y))


# --- missing samples ------------------------------------------------------------------------


def test_long_gap_predicts_then_reconverges(sims: dict[str, Sim]) -> None:
    s = sims["KS"]
    assert s.cl.Sigma0 is not None
    y = np.array(s.y[:3000])
    gap = slice(1000, 1300)
    y[gap] = np.nan
    out = run_estimators(s.model, y, closed=s.cl, options=EstimatorOptions(store_covariance=True))
    k = out["kalman"]
    assert isinstance(k, KalmanTrace)
    assert k.covariance is not None
    assert k.missing[gap].all()
    assert k.missing.sum() == 300
    assert np.isnan(k.innovation[gap]).all()
    assert np.isnan(k.nis[gap]).all()
    assert np.isfinite(k.nis[:1000]).all()
    assert np.isfinite(k.nis[1300:]).all()
    # 300 prediction-only steps forget everything: Sigma returns to Sigma0 (rho(Az')^600 ~ 0)
    np.testing.assert_allclose(k.covariance[1300], s.cl.Sigma0, rtol=1e-12, atol=1e-14)
    # the gain is converged before, not during nor just after the gap, converged again later
    assert k.converged_at is not None
    assert k.gain_constant[k.converged_at : 1000].all()
    assert not k.gain_constant[1001:1320].any()
    again = 1300 + int(np.argmax(k.gain_constant[1300:]))
    assert 1300 + 10 < again < 1300 + 60
    assert k.gain_constant[again:].all()
    assert again - 1300 == k.converged_at  # the same recursion from Sigma0 again
    size = np.max(np.abs(s.xc))
    for est in ESTIMATORS:
        err = np.max(np.abs(s.xc[:3000] - out[est].xc_hat), axis=1)
        assert err[800:1000].max() <= 1e-13 * size
        assert err[1300] > 1e-3 * size, est  # the gap cost the attacker its estimate
        assert err[1600:].max() <= 1e-13 * size, est  # ... until the loop's memory fades


def test_replica_gap_uses_zero_deviation(sims: dict[str, Sim]) -> None:
    s = sims["KS"]
    c = s.model.controller
    y = np.array(s.y[:200])
    y[50:53] = np.nan
    rep = run_replica(s.model, y)
    x = np.zeros(c.n_c)
    for k in range(200):
        np.testing.assert_allclose(rep.xc_hat[k], x, rtol=1e-12, atol=1e-15)
        x = c.A @ x + (0.0 if k in (50, 51, 52) else c.B @ y[k])
    assert rep.missing.sum() == 3


def test_missing_samples_mask() -> None:
    y = np.array([[1.0, 2.0], [np.nan, 1.0], [np.inf, 0.0], [0.0, -np.inf], [3.0, 4.0]])
    np.testing.assert_array_equal(missing_samples(y), [False, True, True, True, False])


# --- offsets, models without a plant, bad input ---------------------------------------------


def test_y_offset_is_subtracted(sims: dict[str, Sim]) -> None:
    s = sims["KS"]
    c = s.model.controller
    off = np.array([2.5, -1.25])
    shifted = s.model.with_controller(Controller(c.A, c.B, c.C, c.D, c.Sigma_nu, off))
    y = s.y[:500]
    base = run_estimators(s.model, y, closed=s.cl)
    moved = run_estimators(shifted, y + off)
    for est in ESTIMATORS:
        assert_rel(moved[est].xc_hat, base[est].xc_hat, 1e-12)
    ref = filterpy_predictor(s.cl, y + off, offset=off)
    assert_rel(moved["kalman"].xc_hat, ref["z"][:, s.cl.controller_block])


def test_controller_only_model(sims: dict[str, Sim]) -> None:
    s = sims["KS"]
    c = s.model.controller
    bare = Model(s.model.sample_time, Controller(c.A, c.B))
    assert applicable_estimators(bare) == ("replica",)
    out = run_estimators(bare, s.y[:300])
    assert tuple(out) == ("replica",)
    assert isinstance(out["replica"], ReplicaTrace)
    full = run_replica(s.model, s.y[:300])
    np.testing.assert_array_equal(out["replica"].xc_hat, full.xc_hat)
    with pytest.raises(ModelError, match="plant"):
        run_estimators(bare, s.y[:300], ("kalman",))
    no_map = Model(s.model.sample_time, Controller(c.A, c.B), s.model.plant)
    with pytest.raises(ModelError, match="actuator map"):
        run_observer(no_map, s.y[:300])


def test_unstable_closed_loop_allows_only_the_replica(sims: dict[str, Sim]) -> None:
    s = sims["KS"]
    c = s.model.controller
    assert c.C is not None
    wild = s.model.with_controller(Controller(c.A, c.B, 40.0 * c.C, c.D))
    assert closed_loop(wild).Sigma0 is None
    assert applicable_estimators(wild) == ("replica",)
    with pytest.raises(ModelError, match="unstable"):
        run_kalman(wild, s.y[:10])


def test_bad_measurements(sims: dict[str, Sim]) -> None:
    s = sims["KS"]
    with pytest.raises(LogError, match="N x 2"):
        run_estimators(s.model, np.zeros((10, 3)))
    with pytest.raises(LogError, match="N x 2"):
        run_estimators(s.model, np.zeros(10))
    with pytest.raises(LogError, match="numbers"):
        run_estimators(s.model, [["a", "b"]])
    with pytest.raises(ValueError, match="unknown estimator"):
        run_estimators(s.model, np.zeros((10, 2)), ["kalman", "smoother"])  # type: ignore[list-item]


def test_bad_options() -> None:
    with pytest.raises(ValueError, match="patience"):
        EstimatorOptions(patience=0)
    with pytest.raises(ValueError, match="rtol"):
        EstimatorOptions(rtol=float("nan"))


def test_empty_and_read_only_input(sims: dict[str, Sim]) -> None:
    s = sims["KS"]
    out = run_estimators(s.model, np.empty((0, 2)), closed=s.cl)
    assert all(t.xc_hat.shape == (0, 3) for t in out.values())
    y = np.array(s.y[:100])
    y.setflags(write=False)
    again = run_estimators(s.model, y, closed=s.cl)
    assert_rel(again["kalman"].xc_hat, run_kalman(s.model, s.y[:100]).xc_hat, 0.0)
    assert not again["kalman"].xc_hat.flags.writeable
    assert not again["replica"].missing.flags.writeable


# --- random stable loops -------------------------------------------------------------------


@st.composite
def random_loops(draw: st.DrawFn) -> tuple[Model, np.ndarray]:
    """A plant, an observer-based controller from two DAREs (closed loop stable by the
    separation principle, ``Ac`` stable or not), optionally a feedthrough ``Dc`` and
    defence noise, and measurements with random gaps."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n_x, n_u, n_y = draw(st.integers(1, 3)), draw(st.integers(1, 2)), draw(st.integers(1, 2))
    A = rng.normal(size=(n_x, n_x)) * draw(st.floats(0.3, 1.5)) / np.sqrt(n_x)
    B, C = rng.normal(size=(n_x, n_u)), rng.normal(size=(n_y, n_x))
    G = rng.normal(size=(n_x, n_x))
    Sw = G @ G.T * draw(st.sampled_from([0.0, 0.1, 1.0])) + draw(st.floats(0.0, 1.0)) * np.eye(n_x)
    H = rng.normal(size=(n_y, n_y))
    Sv = H @ H.T * 0.1 + 0.05 * np.eye(n_y)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an ill-posed draw: scipy warns, we reject it
            X = scipy.linalg.solve_discrete_are(A, B, np.eye(n_x), np.eye(n_u))
            Y = scipy.linalg.solve_discrete_are(A.T, C.T, np.eye(n_x), np.eye(n_y))
    except (np.linalg.LinAlgError, ValueError, RuntimeWarning):
        assume(False)
    K = np.linalg.solve(B.T @ X @ B + np.eye(n_u), B.T @ X @ A)
    L = A @ Y @ C.T @ np.linalg.inv(C @ Y @ C.T + np.eye(n_y))
    Dc = draw(st.sampled_from([0.0, 0.05, 0.2])) * rng.normal(size=(n_u, n_y))
    Snu = None if draw(st.booleans()) else 0.01 * np.eye(n_x)
    ctrl = Controller(A - B @ K - L @ C, L, -K, Dc, Snu)
    model = Model(1.0, ctrl, Plant(A, B, C, Sw, Sv))
    with warnings.catch_warnings():
        # scipy's DARE warns (invalid cast) on some singular Sigma_w draws; reject those
        warnings.simplefilter("error")
        try:
            cl = closed_loop(model)
        except RuntimeWarning:
            assume(False)
    assume(cl.Sigma0 is not None and cl.Lbar is not None)
    assume(cl.closed_loop_spectral_radius < 0.98)
    assume(spectral_radius(ctrl.A) < 1.3)  # keep the observer/replica finite for 60 steps
    y = rng.normal(size=(60, n_y)) * 2.0
    y[rng.random(60) < draw(st.sampled_from([0.0, 0.1, 0.4]))] = np.nan
    return model, y


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(random_loops())
def test_random_loops_numba_numpy_filterpy(case: tuple[Model, np.ndarray]) -> None:
    model, y = case
    opt = EstimatorOptions(store_covariance=True)
    fast = run_estimators(model, y, backend="numba", options=opt)
    slow = run_estimators(model, y, backend="numpy", options=opt)
    for est in ESTIMATORS:
        assert_rel(fast[est].xc_hat, slow[est].xc_hat)
    cl = closed_loop(model)
    ref = filterpy_predictor(cl, y)
    kal = fast["kalman"]
    assert isinstance(kal, KalmanTrace)
    assert_rel(kal.xc_hat, ref["z"][:, cl.controller_block])
    assert_rel(kal.x_hat, ref["z"][:, : cl.n_x])
    assert_rel(kal.nis, ref["nis"])
    for est in ("kalman", "observer"):
        a, b = fast[est], slow[est]
        assert isinstance(a, PredictorTrace)
        assert isinstance(b, PredictorTrace)
        assert a.covariance is not None
        assert b.covariance is not None
        assert_rel(a.covariance, b.covariance)
        assert_rel(a.innovation_cov, b.innovation_cov)
        # Sigma(k) symmetric PSD, innovation covariance symmetric PD, at every sample
        np.testing.assert_array_equal(a.covariance, np.swapaxes(a.covariance, 1, 2))
        top = np.max(np.abs(a.covariance), axis=(1, 2))
        assert (np.linalg.eigvalsh(a.covariance)[:, 0] >= -1e-12 * top).all()
        assert (np.linalg.eigvalsh(a.innovation_cov)[:, 0] > 0).all()
        assert (a.sigma_c_diag >= 0).all()
