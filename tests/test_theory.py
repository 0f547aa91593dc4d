"""The verdict (docs/json.md) against the paper's Section 5 and Theorems 1-2."""

from __future__ import annotations

import re

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from confaudit.maths.closedloop import closed_loop
from confaudit.maths.theory import (
    Convergence,
    TheoryOptions,
    Verdict,
    analyse,
    fixed_gain,
    observer_gain,
    replica_leak_time,
)
from confaudit.model import threetank
from confaudit.model.file import bundled_model_path
from confaudit.model.records import Controller, Model, Plant

VERDICT_KEYS = {
    "verdict",
    "perfectly_estimable",
    "convergence",
    "controller_spectral_radius",
    "closed_loop_spectral_radius",
    "attacker_error_trace",
    "prior_trace",
    "residual_ratio",
    "leak_time",
    "assumptions",
}


def test_paper_verdicts(model_ks, model_ku, model_ki) -> None:
    ks, ku, ki = analyse(model_ks), analyse(model_ku), analyse(model_ki)
    assert ks.verdict is Verdict.LEAKS and ks.convergence is Convergence.EXPONENTIAL
    assert ku.verdict is Verdict.CONFIDENTIAL and ku.convergence is Convergence.NONE
    assert ki.verdict is Verdict.LEAKS_SLOWLY and ki.convergence is Convergence.SUB_EXPONENTIAL
    assert ks.perfectly_estimable and ki.perfectly_estimable and not ku.perfectly_estimable
    for r in (ks, ku, ki):
        assert set(r.to_json()) >= VERDICT_KEYS
        assert all(r.assumptions.values())


def test_paper_spectral_radii(model_ks, model_ku, model_ki) -> None:
    assert round(analyse(model_ks).controller_spectral_radius, 4) == 0.4167
    assert round(analyse(model_ku).controller_spectral_radius, 4) == 1.5
    assert abs(analyse(model_ki).controller_spectral_radius - 1.0) < 1e-12


def _sorted_real(M) -> list[float]:
    ev = np.linalg.eigvals(M)
    assert np.max(np.abs(ev.imag)) < 1e-9
    return sorted(np.round(ev.real, 4).tolist())


def test_paper_spectra_to_printed_digits(model_ks, model_ku, model_ki) -> None:
    p = model_ku.plant
    L = model_ku.controller.B
    assert _sorted_real(p.A - L @ p.C) == [0.1, 0.2, 0.3]
    assert _sorted_real(model_ku.controller.A) == sorted([1.5, -0.5175, -0.1066])
    assert _sorted_real(model_ki.controller.A) == sorted([1.0, -0.2227, -0.3693])
    # A - B K for K_U and K_I as printed: 0.6275, 0.4272 +- 0.6456j; -0.2669, 0.6405 +- 0.5942j.
    # These depend on K alone, printed to 4 decimals, so they agree to about one unit of the
    # last digit (the printed K_U gives 0.62755, which the paper shows as 0.6275).
    for m, want in (
        (model_ku, [0.6275, complex(0.4272, 0.6456), complex(0.4272, -0.6456)]),
        (model_ki, [-0.2669, complex(0.6405, 0.5942), complex(0.6405, -0.5942)]),
    ):
        K = -m.controller.C
        got = np.linalg.eigvals(m.plant.A - m.plant.B @ K)
        for w in want:
            assert np.min(np.abs(got - w)) < 1.2e-4
    K_S = -model_ks.controller.C
    assert _sorted_real(p.A - p.B @ K_S) == [0.4, 0.5, 0.6]


_NUMBER = re.compile(r"-?\d+\.\d+(?:e[-+]?\d+)?")


def test_bundled_files_are_the_documented_derivation(tmp_path) -> None:
    """The files are what ``python -m confaudit.model.threetank`` writes: the same text, its
    numbers to 1e-6. The derivation fits gains to printed spectra by least squares from
    scipy's ``place_poles`` (K_S: the least-norm correction on a manifold of solutions), so
    another machine's LAPACK moves the last bits of the start and the fit by up to ~1e-7;
    the spectra the gains must have are checked exactly above."""
    threetank.write_models(tmp_path)
    for which in ("KS", "KU", "KI"):
        name = f"three-tank-{which}.toml"
        got, want = (tmp_path / name).read_text(), bundled_model_path(name).read_text()
        assert _NUMBER.sub("#", got) == _NUMBER.sub("#", want), name
        for g, w in zip(_NUMBER.findall(got), _NUMBER.findall(want), strict=True):
            assert abs(float(g) - float(w)) <= 1e-6 * max(1.0, abs(float(w))), (name, g, w)


def test_ki_correction_is_within_printed_rounding() -> None:
    K, _ = threetank.gains()
    np.testing.assert_array_equal(np.round(K["KI"], 4), threetank.K_I_PRINTED)
    assert np.max(np.abs(K["KI"] - threetank.K_I_PRINTED)) < 5e-5


def test_leak_times_and_ratios(model_ks, model_ku, model_ki) -> None:
    ks, ku, ki = analyse(model_ks), analyse(model_ku), analyse(model_ki)
    assert ks.leak_time is not None and ks.leak_time < 30
    assert ks.residual_ratio < 1e-15
    assert ku.leak_time is None
    assert 0.05 < ku.residual_ratio < 0.5  # a noisy plateau, far from zero
    assert ki.attacker_error_trace == 0.0  # Theorem 1: the strong solution blkdiag(P, 0)
    assert ki.attacker_error_trace_at_horizon > 0  # ... but not reached after 10^6 steps
    assert ki.leak_time is not None and ki.leak_time > ks.leak_time
    seq = ks.sequence
    eps = ks.options.epsilon
    assert seq.trace_c[ks.leak_time] <= eps * ks.prior_trace < seq.trace_c[ks.leak_time - 1]


def test_options_are_reported(model_ks) -> None:
    opt = TheoryOptions(epsilon=1e-6, unit_circle_tol=1e-7, horizon=500)
    doc = analyse(model_ks, opt).to_json()
    assert doc["epsilon"] == 1e-6
    assert doc["unit_circle_tolerance"] == 1e-7
    assert doc["horizon"] == 500


def test_unit_circle_tolerance_decides_the_marginal_case(model_ki) -> None:
    c = model_ki.controller
    nudged = model_ki.with_controller(Controller(c.A * (1 + 1e-7), c.B, c.C, c.D))
    assert analyse(nudged, TheoryOptions(horizon=2000)).verdict in {
        Verdict.PARTIAL,
        Verdict.CONFIDENTIAL,
    }
    loose = TheoryOptions(unit_circle_tol=1e-6, horizon=2000)
    assert analyse(nudged, loose).verdict is Verdict.LEAKS_SLOWLY


def test_defence_noise_prevents_perfect_estimation(model_ks) -> None:
    c = model_ks.controller
    defended = model_ks.with_controller(Controller(c.A, c.B, c.C, c.D, Sigma_nu=0.01 * np.eye(3)))
    r = analyse(defended)
    assert not r.perfectly_estimable  # Proposition 4
    assert r.verdict in {Verdict.PARTIAL, Verdict.CONFIDENTIAL}
    assert r.attacker_error_trace > 0.01  # at least the injected noise of one step


def test_controller_only_models(model_ks, model_ku) -> None:
    only = Model(0.5, Controller(model_ks.controller.A, model_ks.controller.B))
    r = analyse(only)
    assert r.verdict is Verdict.LEAKS
    assert r.prior_trace is None and r.closed_loop_spectral_radius is None
    Ac = model_ks.controller.A
    k = r.leak_time
    assert np.linalg.norm(np.linalg.matrix_power(Ac, k), 2) ** 2 <= 1e-3
    assert np.linalg.norm(np.linalg.matrix_power(Ac, k - 1), 2) ** 2 > 1e-3
    unstable = Model(0.5, Controller(model_ku.controller.A, model_ku.controller.B))
    assert analyse(unstable).verdict is Verdict.UNKNOWN
    assert all(v is None for k, v in r.assumptions.items() if k != "controller_minimal")


def test_violated_assumptions_are_reported_not_raised(model_ks) -> None:
    p = model_ks.plant
    # an unobservable unstable plant mode: (C, A) not detectable
    A = np.diag([1.2, 0.5])
    plant = Plant(A, [[1.0], [1.0]], [[0.0, 1.0]], np.eye(2), [[0.1]])
    m = Model(1.0, Controller([[0.2]], [[1.0]], [[0.1]], [[0.0]]), plant)
    r = analyse(m, TheoryOptions(horizon=100))
    assert r.assumptions["detectable"] is False
    assert r.assumptions["closed_loop_stable"] is False
    assert r.verdict is Verdict.UNKNOWN
    assert p is not None


def test_theorem2_fixed_gain(model_ks, model_ku) -> None:
    cl = closed_loop(model_ks)
    Lz = observer_gain(cl)
    res = fixed_gain(cl, Lz)
    assert res.perfect and res.gain_has_zero_controller_rows
    np.testing.assert_allclose(res.Sigma[:3, :3], cl.P, rtol=1e-9)  # P~ = P for Lbar
    # any stabilising L1 works when rho(Ac) < 1, with P~ >= P
    L1 = cl.Lbar * 0.7
    res2 = fixed_gain(cl, np.vstack([L1, np.zeros((3, 2))]))
    assert res2.perfect
    assert np.min(np.linalg.eigvalsh(res2.Sigma[:3, :3] - cl.P)) > -1e-10
    # a nonzero controller block of the gain can never be perfect (proof of Theorem 2)
    bad = np.vstack([cl.Lbar, 0.01 * np.ones((3, 2))])
    assert not fixed_gain(cl, bad).perfect
    # unstable controller: no fixed gain of the form [L1; 0] converges
    clu = closed_loop(model_ku)
    assert fixed_gain(clu, observer_gain(clu)).Sigma is None


def test_replica_leak_time_bound() -> None:
    Ac = np.array([[0.5, 1.0], [0.0, 0.5]])
    k = replica_leak_time(Ac, 1e-3, 1000)
    assert k is not None
    assert np.linalg.norm(np.linalg.matrix_power(Ac, k), 2) ** 2 <= 1e-3
    assert replica_leak_time(np.eye(2), 1e-3, 100) is None


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6))
@example(144198)  # rho(Ac) = 0.99958: exponential, but slow within the horizon
def test_verdict_agrees_with_controller_spectral_radius(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = Plant(
        np.diag(rng.uniform(-0.9, 0.9, 2)),
        rng.normal(size=(2, 1)),
        rng.normal(size=(1, 2)),
        np.eye(2),
        [[0.1]],
    )
    Ac = np.diag(rng.uniform(-1.5, 1.5, 2))
    m = Model(
        1.0, Controller(Ac, rng.normal(size=(2, 1)), 0.05 * rng.normal(size=(1, 2)), [[0.0]]), p
    )
    r = analyse(m, TheoryOptions(horizon=5000))
    if closed_loop(m).Sigma0 is None:
        assert r.verdict is Verdict.UNKNOWN
        return
    rho = r.controller_spectral_radius
    if rho < 1:
        assert r.verdict is Verdict.LEAKS
        # the controller error decays like rho^(2k): at the horizon of 5000 steps it is at
        # most of that order (near the unit circle that is far from zero)
        assert r.residual_ratio < max(1e-6, 10 * rho ** (2 * 5000))
    else:
        assert r.verdict in {Verdict.PARTIAL, Verdict.CONFIDENTIAL}
        assert r.attacker_error_trace > 0
