"""The closed-loop simulation (paper eqs. 1-2): kernel vs reference, equations, statistics."""

from __future__ import annotations

import numpy as np
import pytest

from confaudit.errors import ModelError, RecordError
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.simulate import (
    Block,
    loop_matrices,
    psd_factor,
    simulate,
    simulate_blocks,
)
from confaudit.model.file import bundled_model_path, load_model
from confaudit.model.records import Controller, Model, Plant

BUNDLED = ("three-tank-KS", "three-tank-KU", "three-tank-KI")


def bundled(name: str) -> Model:
    return load_model(bundled_model_path(name))


def defended_model() -> Model:
    """K_S with a direct feedthrough Dc, defence noise Sigma_nu, an operating point and a
    singular Sigma_w: every branch of eqs. (1)-(2) at once."""
    base = bundled("three-tank-KS")
    c, p = base.controller, base.plant
    assert p is not None
    assert c.C is not None
    plant = Plant(p.A, p.B, p.C, np.diag([1.0, 0.0, 0.5]), p.Sigma_v)
    ctrl = Controller(
        c.A,
        c.B,
        c.C,
        np.array([[0.05, -0.02], [0.01, 0.04]]),
        Sigma_nu=np.array([[0.2, 0.05, 0.0], [0.05, 0.1, 0.0], [0.0, 0.0, 0.0]]),
        y_offset=np.array([3.0, -1.5]),
    )
    model = Model(base.sample_time, ctrl, plant, "defended test loop")
    assert closed_loop(model).closed_loop_spectral_radius < 1.0
    return model


def models() -> list[Model]:
    return [*(bundled(n) for n in BUNDLED), defended_model()]


def assert_same_block(a: Block, b: Block) -> None:
    for attr in ("y", "u", "x", "xc"):
        np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr), err_msg=attr)


@pytest.mark.parametrize("model", models(), ids=[*BUNDLED, "defended"])
def test_numba_kernel_matches_numpy_reference(model: Model) -> None:
    fast = simulate(model, 3000, seed=11, backend="numba")
    ref = simulate(model, 3000, seed=11, backend="numpy")
    for attr in ("y", "u", "x", "xc"):
        a, b = getattr(fast, attr), getattr(ref, attr)
        scale = float(np.max(np.abs(b)))
        # Same noise, same recursion; only the summation order of the products differs.
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * scale, err_msg=attr)


def test_result_does_not_depend_on_block_size() -> None:
    model = defended_model()
    whole = simulate(model, 5000, seed=3)
    for block_size in (1, 7, 1000, 5000, 1 << 16):
        parts = list(simulate_blocks(model, 5000, 3, block_size=block_size))
        assert [p.start for p in parts] == list(range(0, 5000, block_size))
        joined = Block(
            0,
            np.concatenate([p.y for p in parts]),
            np.concatenate([p.u for p in parts]),
            np.concatenate([p.x for p in parts]),
            np.concatenate([p.xc for p in parts]),
        )
        assert_same_block(whole, joined)


def test_same_seed_same_samples_other_seed_other_samples() -> None:
    model = bundled("three-tank-KU")
    assert_same_block(simulate(model, 2000, seed=5), simulate(model, 2000, seed=5))
    assert not np.array_equal(simulate(model, 2000, seed=5).y, simulate(model, 2000, seed=6).y)


def test_noise_order_is_pinned() -> None:
    """z(0) takes the first n_z normals, then [w(k); v(k); nu(k)] row by row."""
    model = defended_model()
    m = loop_matrices(model)
    rng = np.random.default_rng(8)
    z0 = m.F_0 @ rng.standard_normal(m.n_x + m.n_c)
    e = rng.standard_normal((2, m.n_noise))
    out = simulate(model, 2, seed=8)
    np.testing.assert_array_equal(out.x[0], z0[: m.n_x])
    np.testing.assert_array_equal(out.xc[0], z0[m.n_x :])
    v0 = m.F_v @ e[0, m.n_x : m.n_x + m.n_y]
    np.testing.assert_allclose(out.y[0], m.C @ z0[: m.n_x] + v0 + m.y_offset, rtol=1e-14)
    assert m.n_noise == m.n_x + m.n_y + m.n_c


@pytest.mark.parametrize("model", models(), ids=[*BUNDLED, "defended"])
def test_trajectory_satisfies_eqs_1_and_2(model: Model) -> None:
    """Residuals of eqs. (1)-(2) recovered from the samples: zero where no noise enters,
    otherwise distributed as the model's noise covariances."""
    n = 40_000
    out = simulate(model, n, seed=21)
    p, c = model.plant, model.controller
    assert p is not None
    assert c.C is not None
    assert c.D is not None
    off = np.zeros(p.n_y) if c.y_offset is None else c.y_offset
    yd = out.y - off
    # u = Cc xc + Dc (y - y_offset), per sample, to rounding.
    u = out.xc @ c.C.T + yd @ c.D.T
    np.testing.assert_allclose(out.u, u, rtol=0, atol=1e-12 * np.max(np.abs(out.u)))
    w = out.x[1:] - out.x[:-1] @ p.A.T - out.u[:-1] @ p.B.T
    v = yd - out.x @ p.C.T
    nu = out.xc[1:] - out.xc[:-1] @ c.A.T - yd[:-1] @ c.B.T
    tol = 6.0 * np.sqrt(2.0 / n)  # ~6 standard errors of a unit-variance sample variance
    for name, r, S in (("w", w, p.Sigma_w), ("v", v, p.Sigma_v)):
        _assert_white_with_covariance(name, r, S, tol)
    if c.Sigma_nu is None:
        assert np.max(np.abs(nu)) < 1e-12 * np.max(np.abs(out.xc))
    else:
        _assert_white_with_covariance("nu", nu, c.Sigma_nu, tol)


def _assert_white_with_covariance(name: str, r: np.ndarray, S: np.ndarray, tol: float) -> None:
    scale = float(np.max(np.diag(S)))
    cov = r.T @ r / r.shape[0]
    # Entry (i, j) has sd sqrt(S_ii S_jj + S_ij^2) / sqrt(n) <= sqrt(2) scale / sqrt(n).
    assert np.max(np.abs(cov - S)) < tol * scale, name
    lag1 = r[1:].T @ r[:-1] / (r.shape[0] - 1)
    assert np.max(np.abs(lag1)) < tol * scale, f"{name} is not white"


@pytest.mark.parametrize("model", models(), ids=[*BUNDLED, "defended"])
def test_stationary_covariance_matches_sigma0(model: Model) -> None:
    """Over 10^5 samples the sample covariance of z = [x; xc] matches Sigma0 (Assumption 3).

    The samples are correlated in time, so the standard error of each entry comes from
    batch means: 50 batches of 2000 samples, each much longer than the loop's correlation
    time 1/(1 - rho(Az')) (at most ~8 samples here), give nearly independent batch
    covariances. Tolerance: 5 standard errors per entry (with 21-36 entries, a false alarm
    has probability ~1e-5), and the standard errors must themselves be small (<= 2 % of
    the largest variance) so the check has power (a 5 % error in Sigma0 fails it).
    """
    n, batches = 100_000, 50
    cl = closed_loop(model)
    assert cl.Sigma0 is not None
    assert 1.0 / (1.0 - cl.closed_loop_spectral_radius) < (n // batches) / 100
    out = simulate(model, n, seed=2024)
    z = np.hstack([out.x, out.xc])
    zb = z.reshape(batches, n // batches, -1)
    covs = np.einsum("bki,bkj->bij", zb, zb) / zb.shape[1]
    mean_cov = covs.mean(axis=0)
    se = covs.std(axis=0, ddof=1) / np.sqrt(batches)
    top = float(np.max(np.diag(cl.Sigma0)))
    assert np.max(se) < 0.02 * top
    err = np.abs(mean_cov - cl.Sigma0)
    assert np.all(err <= 5.0 * se + 1e-12), (err / se).max()
    # The mean is zero (no drift from a wrong offset handling): 5 batch standard errors.
    means = zb.mean(axis=1)
    assert np.all(np.abs(means.mean(axis=0)) <= 5.0 * means.std(axis=0, ddof=1) / np.sqrt(batches))


def test_initial_state_is_drawn_from_sigma0() -> None:
    """Across seeds, z(0) ~ N(0, Sigma0): the log starts in steady state."""
    model = bundled("three-tank-KU")
    m = loop_matrices(model)
    cl = closed_loop(model)
    assert cl.Sigma0 is not None
    seeds = 4000
    z0 = np.empty((seeds, m.n_x + m.n_c))
    for s in range(seeds):
        (b,) = simulate_blocks(m, 1, s)
        z0[s] = np.concatenate([b.x[0], b.xc[0]])
    cov = z0.T @ z0 / seeds
    # Independent draws: entry (i, j) has sd sqrt(S_ii S_jj + S_ij^2 / seeds); 5 sd.
    d = np.sqrt(np.diag(cl.Sigma0))
    sd = np.sqrt((np.outer(d, d) ** 2 + cl.Sigma0**2) / seeds)
    assert np.all(np.abs(cov - cl.Sigma0) <= 5.0 * sd)


def test_psd_factor_handles_singular_covariances() -> None:
    rng = np.random.default_rng(0)
    G = rng.standard_normal((4, 2))
    S = G @ G.T  # rank 2
    F = psd_factor(S)
    np.testing.assert_allclose(F @ F.T, S, atol=1e-13)
    assert np.all(np.isfinite(F))
    np.testing.assert_array_equal(psd_factor(np.zeros((3, 3))), np.zeros((3, 3)))
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(S)  # why eigh and not Cholesky


def test_model_without_plant_cannot_be_recorded() -> None:
    base = bundled("three-tank-KS")
    c = base.controller
    with pytest.raises(ModelError, match="plant"):
        loop_matrices(Model(0.5, c))


def test_model_without_actuator_map_cannot_be_recorded() -> None:
    base = bundled("three-tank-KS")
    ctrl = Controller(base.controller.A, base.controller.B)
    with pytest.raises(ModelError, match=r"controller\.C"):
        loop_matrices(base.with_controller(ctrl))


def test_unstable_closed_loop_is_refused() -> None:
    base = bundled("three-tank-KS")
    c = base.controller
    assert c.C is not None
    ctrl = Controller(c.A, c.B, 40.0 * c.C, c.D)
    with pytest.raises(ModelError, match="not stable"):
        loop_matrices(base.with_controller(ctrl))


@pytest.mark.parametrize(
    ("steps", "seed", "match"),
    [(0, 1, "steps"), (-3, 1, "steps"), (2**32 + 1, 1, "steps"), (10, -1, "seed")],
)
def test_bad_steps_and_seed(steps: int, seed: int, match: str) -> None:
    with pytest.raises(RecordError, match=match):
        simulate_blocks(bundled("three-tank-KS"), steps, seed)
