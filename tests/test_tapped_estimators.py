"""The tapped attacker's replay estimator (predictor, filter, fixed-lag smoother).

Held to its numpy twin, to filterpy on a regular (sensor-only) tap set, to a plain
covariance-form loop written here, and, for the smoother, to the state-augmented filter
loop; on simulated data from the bundled and random loops, with missing samples.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from attacker_refs import closed_loop_stable, measurement, random_model
from confaudit.errors import LogError
from confaudit.maths.access import Access, Estimate
from confaudit.maths.estimators.tapped import run_tapped, tapped_measurements
from confaudit.maths.simulate import simulate

#: (model, attacker, NIS tolerance). Two noise-free actuator rows that see one uncertain
#: direction of K_I's state (the other row is known to rounding) make the plant estimate
#: rounding-sensitive: the twins agree on xc to 1e-6, on the NIS to 1e-2 only.
CASES = [
    ("KS", Access((0, 1), (0,)), 1e-6),
    ("KU", Access((0, 1), (1,)), 1e-4),
    ("KU", Access((0,), (), Estimate.FILTER), 1e-6),
    ("KI", Access((1,), (0, 1), Estimate.SMOOTHER, 7), 1e-2),
    ("KS", Access((), (0, 1), Estimate.SMOOTHER, 3), 1e-6),
]


@pytest.fixture(scope="module")
def models(model_ks, model_ku, model_ki):
    return {"KS": model_ks, "KU": model_ku, "KI": model_ki}


@pytest.mark.parametrize(("which", "access", "nis_tol"), CASES)
def test_numba_equals_numpy_twin(models, which, access, nis_tol) -> None:
    model = models[which]
    b = simulate(model, 600, 3)
    y, u = np.array(b.y), np.array(b.u)
    y[100:104] = u[100:104] = np.nan  # a gap: prediction steps
    a = run_tapped(model, access, y, u)
    r = run_tapped(model, access, y, u, backend="numpy")
    scale = float(np.sqrt(np.mean(b.xc**2)))
    # the unstable K_U's exactly known directions carry rounding up to ~1e-8 of the scale
    np.testing.assert_allclose(a.xc_hat, r.xc_hat, atol=1e-6 * scale, equal_nan=True)
    np.testing.assert_allclose(a.sigma_c_diag, r.sigma_c_diag, atol=1e-9 * scale**2, equal_nan=True)
    np.testing.assert_allclose(a.nis, r.nis, rtol=nis_tol, atol=nis_tol, equal_nan=True)
    np.testing.assert_array_equal(a.nis_dof, r.nis_dof)
    assert np.all(np.isnan(a.nis[100:104])) and a.missing[100:104].all()
    if access.estimate is Estimate.SMOOTHER:
        assert np.all(np.isnan(a.xc_hat[-access.lag :]))
        assert np.all(np.isfinite(a.xc_hat[: -access.lag]))


def _plain_loop(ms, m, kind):
    """Covariance-form Kalman with correlated noise, pinv of the innovation covariance."""
    A, Lx, H, Lv = ms.A, ms.Lx, ms.H, ms.Lv
    Q, S, R = Lx @ Lx.T, Lx @ Lv.T, Lv @ Lv.T
    n = A.shape[0]
    z, P = np.zeros(n), ms.S0.copy()
    out = []
    for k in range(m.shape[0]):
        Om = H @ P @ H.T + R
        Oi = np.linalg.pinv(Om, rcond=1e-12, hermitian=True)
        e = m[k] - H @ z
        zf = z + P @ H.T @ Oi @ e
        out.append((z if kind == "predictor" else zf)[ms.blk])
        K = (A @ P @ H.T + S) @ Oi
        z = A @ z + K @ e
        P = A @ P @ A.T + Q - K @ (A @ P @ H.T + S).T
        P = 0.5 * (P + P.T)
    return np.array(out)


@pytest.mark.parametrize("kind", ["predictor", "filter"])
@pytest.mark.parametrize("seed", [1, 4, 7, 11])
def test_against_a_plain_loop_on_random_loops(kind, seed) -> None:
    model = random_model(seed, feedthrough=True, defended=seed % 2 == 0)
    if not closed_loop_stable(model):
        pytest.skip("closed loop not stable for this seed")
    p, m_ = model.plant.n_y, model.plant.n_u
    access = Access(tuple(range(p)), tuple(range(m_)), Estimate(kind))
    b = simulate(model, 300, seed)
    tr = run_tapped(model, access, b.y, b.u)
    ms = measurement(model, access.sensors, access.actuators)
    ref = _plain_loop(ms, tapped_measurements(model, access, b.y, b.u), kind)
    scale = float(np.sqrt(np.mean(b.xc**2)))
    np.testing.assert_allclose(tr.xc_hat, ref, atol=1e-7 * scale)


def test_against_filterpy_sensor_taps(model_ks) -> None:
    """filterpy on the decorrelated tapped system: read the prior, update(m), predict(u=m)."""
    access = Access((1,), ())
    ms = measurement(model_ks, (1,), ())
    Q, S, R = ms.Lx @ ms.Lx.T, ms.Lx @ ms.Lv.T, ms.Lv @ ms.Lv.T
    SRi = S @ np.linalg.inv(R)
    kf = KalmanFilter(dim_x=6, dim_z=1, dim_u=1)
    kf.F, kf.B, kf.H = ms.A - SRi @ ms.H, SRi, ms.H
    kf.Q, kf.R, kf.P, kf.x = Q - SRi @ S.T, R, ms.S0.copy(), np.zeros((6, 1))
    b = simulate(model_ks, 200, 9)
    tr = run_tapped(model_ks, access, b.y, b.u)
    m = tapped_measurements(model_ks, access, b.y, b.u)
    prior = []
    for k in range(m.shape[0]):
        prior.append(kf.x[ms.blk, 0].copy())
        kf.update(m[k].reshape(-1, 1))
        kf.predict(u=m[k].reshape(-1, 1))
    np.testing.assert_allclose(tr.xc_hat, np.array(prior), atol=1e-9)


def test_smoother_against_the_augmented_filter_loop() -> None:
    model = next(
        mm
        for s in range(30)
        if closed_loop_stable(mm := random_model(s, feedthrough=True, defended=False))
    )
    lag = 3
    access = Access((0,), (0,), Estimate.SMOOTHER, lag)
    ms = measurement(model, access.sensors, access.actuators)
    n = ms.A.shape[0]
    N = n * (lag + 1)
    A = np.zeros((N, N))
    A[:n, :n] = ms.A
    for j in range(lag):
        A[(j + 1) * n : (j + 2) * n, j * n : (j + 1) * n] = np.eye(n)
    Lx = np.zeros((N, ms.Lx.shape[1]))
    Lx[:n] = ms.Lx
    S0 = np.zeros((N, N))
    for i in range(lag + 1):
        for j in range(i, lag + 1):
            blk = np.linalg.matrix_power(ms.A, j - i) @ ms.S0
            S0[i * n : (i + 1) * n, j * n : (j + 1) * n] = blk
            S0[j * n : (j + 1) * n, i * n : (i + 1) * n] = blk.T
    aug = type(ms)(
        A, Lx, np.hstack([ms.H, np.zeros((ms.H.shape[0], N - n))]), ms.Lv, S0, ms.n_x, ms.n_c
    )
    aug_blk = slice(lag * n + ms.n_x, lag * n + ms.n_x + ms.n_c)
    b = simulate(model, 200, 2)
    m = tapped_measurements(model, access, b.y, b.u)
    filt = _plain_loop_blocks(aug, m, aug_blk)
    tr = run_tapped(model, access, b.y, b.u)
    scale = float(np.sqrt(np.mean(b.xc**2)))
    # the augmented filter at t holds xc(t - lag | m(0..t))
    np.testing.assert_allclose(tr.xc_hat[: 200 - lag], filt[lag:], atol=1e-7 * scale)


def _plain_loop_blocks(ms, m, blk):
    A, Lx, H, Lv = ms.A, ms.Lx, ms.H, ms.Lv
    Q, S, R = Lx @ Lx.T, Lx @ Lv.T, Lv @ Lv.T
    z, P = np.zeros(A.shape[0]), ms.S0.copy()
    out = []
    for k in range(m.shape[0]):
        Oi = np.linalg.pinv(H @ P @ H.T + R, rcond=1e-12, hermitian=True)
        e = m[k] - H @ z
        out.append((z + P @ H.T @ Oi @ e)[blk])
        K = (A @ P @ H.T + S) @ Oi
        z = A @ z + K @ e
        P = A @ P @ A.T + Q - K @ (A @ P @ H.T + S).T
        P = 0.5 * (P + P.T)
    return np.array(out)


def test_actuator_taps_need_u(model_ks) -> None:
    b = simulate(model_ks, 10, 1)
    with pytest.raises(LogError, match="actuator"):
        run_tapped(model_ks, Access((0,), (1,)), b.y, None)


def test_known_rows_on_the_system_found() -> None:
    """``random 271788`` with both actuators tapped (``Dc = 0``: noise-free rows, error
    dynamics unstable along what they make known): the replay's covariance is never
    below one Gaussian conditioning on all the data (it was 0.9 % below), its filter
    reconstructs ``xc`` from ``k = 1``, and the twins agree."""
    from attacker_refs import batch_traces

    model = random_model(271788, feedthrough=False, defended=False, unstable=True)
    ms = measurement(model, (), (0, 1))
    b = simulate(model, 2000, 5)
    scale = float(np.sqrt(np.mean(b.xc**2)))
    refs = batch_traces(ms, 40, 0)
    # the predictor's estimate along the unstable known direction is rounding amplified
    # between corrections (measured 1.1e-3 of the scale between the twins; 2.7 before)
    twin = {"predictor": 1e-2 * scale, "filter": 1e-4 * scale}
    for kind in ("predictor", "filter"):
        access = Access((), (0, 1), Estimate(kind))
        a = run_tapped(model, access, b.y, b.u)
        r = run_tapped(model, access, b.y, b.u, backend="numpy")
        np.testing.assert_allclose(a.xc_hat, r.xc_hat, atol=twin[kind])
        for x in (a, r):
            got = np.sum(x.sigma_c_diag[:41], axis=1)
            assert np.all(got >= refs[kind] * (1 - 1e-7) - 1e-12 * ms.prior)
            np.testing.assert_allclose(got, refs[kind], atol=1e-6 * ms.prior)
    filt = run_tapped(model, Access((), (0, 1), Estimate.FILTER), b.y, b.u)
    assert np.max(np.abs(filt.xc_hat[1:] - b.xc[1:])) <= 1e-4 * scale


@pytest.mark.parametrize(
    ("which", "access"),
    [("KU", Access((0, 1), (1,), Estimate.FILTER)), ("KI", Access((1,), (0, 1), Estimate.FILTER))],
)
def test_known_rows_keep_a_wrong_model_bounded(models, which, access) -> None:
    """Noise-free actuator rows (``Dc = 0``) under an attacker whose ``Ac`` is 0.1 % off:
    the rows known to rounding are set from the measurement by their fixed gain, so the
    estimate's error stays at the model error's size (skipped and re-measured, it grew
    to 1e5 times the state's scale under K_U's and K_I's unstable error dynamics)."""
    from dataclasses import replace

    model = models[which]
    b = simulate(model, 3000, 2)
    scale = float(np.sqrt(np.mean(b.xc**2)))
    c = model.controller
    wrong = replace(model, controller=replace(c, A=c.A * 1.001))
    exact = run_tapped(model, access, b.y, b.u)
    off = run_tapped(wrong, access, b.y, b.u)
    assert np.max(np.abs(exact.xc_hat[-1000:] - b.xc[-1000:])) <= 1e-10 * scale
    assert np.max(np.abs(off.xc_hat[-1000:] - b.xc[-1000:])) <= 0.1 * scale
