"""The noise-injection defence (Section 4.1, Proposition 5, Remark 4) and ``confaudit defend``.

References are independent of the code under test: scipy's DARE and Lyapunov solvers for
``Sigma~_inf`` and ``dSigma0``, a plain seeded numpy simulation of the defended closed loop
with the attacker's time-invariant Kalman filter, and the numbers of the paper's K_S
experiment found by this design (stated below with their tolerances).
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from confaudit.cli import main
from confaudit.errors import DefenceError
from confaudit.maths import riccati
from confaudit.maths.closedloop import closed_loop, spectral_radius
from confaudit.maths.defence.design import (
    DefenceOptions,
    DefenceResult,
    ExistingNoise,
    design,
    psd_clip,
    sweep,
)
from confaudit.maths.defence.expect import expected_log_statistics, log_expectations, mean_square_sd
from confaudit.maths.defence.sdp import Objective, budget_weight, minimal_degradation, solve_sdp
from confaudit.maths.theory import TheoryOptions, Verdict, analyse
from confaudit.model.file import dumps_model, load_model, resolve_model_path, same_model, save_model
from confaudit.model.records import Controller, Model, Plant

THEORY = TheoryOptions(horizon=20_000)


@pytest.fixture(scope="module")
def ks() -> Model:
    return load_model(resolve_model_path("three-tank-KS.toml"))


@pytest.fixture(scope="module")
def designs(ks: Model) -> dict[tuple[float, str], DefenceResult]:
    out = {}
    for g in (0.1, 10.0):
        for obj in (Objective.WHOLE, Objective.CONTROLLER):
            out[(g, str(obj))] = design(ks, DefenceOptions(g, obj, theory=THEORY))
    return out


def _filter_are(model: Model) -> np.ndarray:
    """The attacker's steady-state error by scipy's DARE on the decorrelated loop."""
    cl = closed_loop(model)
    X = scipy.linalg.solve_discrete_are(cl.Az.T, cl.Cz.T, cl.Q, cl.R)
    return np.asarray(0.5 * (X + X.T))


def _delta_sigma0(model: Model, nu: np.ndarray) -> np.ndarray:
    cl = closed_loop(model)
    dQ = np.zeros((cl.n_z, cl.n_z))
    dQ[cl.n_x :, cl.n_x :] = nu
    return np.asarray(scipy.linalg.solve_discrete_lyapunov(cl.Az_prime, dQ))


# The K_S experiment (Section 5.3) as found by this design, objective "whole":
# gamma_p -> (tr St, tr St_cc, plant part of tr dS0, E|x|^2 after, E|xc|^2 after).
# tr St is sharply determined (rel 1e-6); Sigma_nu's direction is not (the optimum is
# flat): the plant part moves by ~1 % between formulations, hence its 5 % tolerance.
KS_NUMBERS = {
    0.1: (3.6762387, 0.1000692, 5.45e-5, 4.808326, 1.912285),
    10.0: (13.586053, 10.006920, 5.28e-3, 4.813551, 11.80706),
}
# Relative change of E|x|^2 (at most) and of E|xc|^2 (at least): 1.1e-5 / 5.5 % at
# gamma_p = 0.1, 1.1e-3 / 551 % at gamma_p = 10.
KS_CHANGE = {0.1: (2e-5, 0.05), 10.0: (2e-3, 5.0)}
KS_BEFORE = {"tr_P": 3.5761387, "x": 4.8082718, "xc": 1.8123398}


@pytest.mark.parametrize("gamma", [0.1, 10.0])
def test_ks_defence_reproduces_the_paper(
    designs: dict[tuple[float, str], DefenceResult], ks: Model, gamma: float
) -> None:
    r = designs[(gamma, "whole")]
    # SDP optimum vs the Riccati recursion, and both vs scipy's DARE.
    assert r.sdp.status == "optimal"
    assert r.objective_rel_diff <= 1e-5
    X = _filter_are(r.model)
    assert abs(np.trace(X) - r.sdp.objective) <= 1e-5 * np.trace(X)
    assert np.allclose(r.Sigma_inf, X, rtol=0, atol=1e-8 * np.abs(X).max())
    # Budget: tr dS0 <= gamma_p, by the Lyapunov solver here and by scipy.
    dS0 = _delta_sigma0(ks, np.asarray(r.Sigma_nu))
    assert np.trace(dS0) <= gamma * (1 + 1e-12)
    assert r.degradation <= gamma
    assert r.degradation >= gamma * (1 - 1e-6)  # the budget is used up
    assert np.allclose(r.delta_Sigma0, dS0, rtol=0, atol=1e-10 * gamma)
    # Sigma_nu: symmetric, PSD, rank one (the paper's "expect low rank").
    nu = np.asarray(r.Sigma_nu)
    assert np.array_equal(nu, nu.T)
    w = np.linalg.eigvalsh(nu)
    assert w[0] >= -1e-14 * w[-1]
    assert r.rank == 1
    # The numbers.
    tr_St, tr_Sc, plant_part, x_after, xc_after = KS_NUMBERS[gamma]
    assert r.attacker_error("after", False) == pytest.approx(tr_St, rel=1e-6)
    assert r.attacker_error("after", True) == pytest.approx(tr_Sc, rel=1e-5)
    assert r.attacker_error("before", False) == pytest.approx(KS_BEFORE["tr_P"], rel=1e-6)
    assert abs(r.attacker_error("before", True)) <= 1e-12
    assert r.plant_degradation == pytest.approx(plant_part, rel=0.05)
    assert r.controller_degradation == pytest.approx(gamma - plant_part, rel=1e-4)
    assert r.state_trace("before", "plant") == pytest.approx(KS_BEFORE["x"], rel=1e-6)
    assert r.state_trace("before", "controller") == pytest.approx(KS_BEFORE["xc"], rel=1e-6)
    assert r.state_trace("after", "plant") == pytest.approx(x_after, rel=1e-5)
    assert r.state_trace("after", "controller") == pytest.approx(xc_after, rel=1e-5)
    # The paper's point: the plant barely moves, xc gets noisy.
    x_rel = r.state_trace("after", "plant") / KS_BEFORE["x"] - 1
    xc_rel = r.state_trace("after", "controller") / KS_BEFORE["xc"] - 1
    x_max, xc_min = KS_CHANGE[gamma]
    assert 0 < x_rel < x_max
    assert xc_rel > xc_min
    assert r.plant_degradation < 1e-3 * gamma
    # Verdicts: the undefended K_S leaks, the defended one does not.
    assert r.verdict_before.verdict == Verdict.LEAKS
    assert r.verdict_after.verdict == Verdict.CONFIDENTIAL
    assert r.verdict_after.attacker_error_trace == pytest.approx(tr_Sc, rel=1e-5)


def test_attacker_error_grows_with_gamma(ks: Model) -> None:
    gammas = [0.01, 0.1, 1.0, 10.0, 100.0]
    results = sweep(ks, gammas, DefenceOptions(1.0, theory=THEORY))
    err = [r.attacker_error("after", True) for r in results]
    ratio = [r.verdict_after.residual_ratio for r in results]
    plant = [r.plant_degradation for r in results]
    assert all(a < b for a, b in itertools.pairwise(err))
    assert all(a is not None and b is not None and a < b for a, b in itertools.pairwise(ratio))
    assert all(p < 1e-3 * g for p, g in zip(plant, gammas, strict=True))
    # Below gamma_p ~ 0.02 the residual ratio drops under min_residual: "partial".
    assert results[0].verdict_after.verdict == Verdict.PARTIAL
    assert all(r.verdict_after.verdict == Verdict.CONFIDENTIAL for r in results[1:])


def test_controller_objective_protects_xc_at_least_as_well(
    designs: dict[tuple[float, str], DefenceResult],
) -> None:
    for g in (0.1, 10.0):
        whole, ctrl = designs[(g, "whole")], designs[(g, "controller")]
        assert ctrl.objective_rel_diff <= 1e-5
        assert ctrl.sdp.objective == pytest.approx(ctrl.attacker_error("after", True), rel=1e-5)
        assert ctrl.attacker_error("after", True) >= whole.attacker_error("after", True) * (
            1 - 1e-7
        )
        # ... and the whole-state objective is at least as large under "whole".
        assert whole.attacker_error("after", False) >= ctrl.attacker_error("after", False) * (
            1 - 1e-7
        )
        assert ctrl.degradation <= g


def test_floor_feasible_and_infeasible(ks: Model) -> None:
    cl = closed_loop(ks)
    tr_wc = float(np.trace(budget_weight(cl)))
    assert minimal_degradation(cl, 0.1) == pytest.approx(0.1 * tr_wc, rel=1e-12)
    # Sigma_nu = gamma_c I costs exactly gamma_c tr Wc (the least any floored Sigma_nu costs)
    assert np.trace(_delta_sigma0(ks, 0.1 * np.eye(cl.n_c))) == pytest.approx(0.1 * tr_wc)
    g = 1.0
    free = design(ks, DefenceOptions(g, theory=THEORY))
    floor = 0.5 * g / tr_wc
    r = design(ks, DefenceOptions(g, floor=floor, theory=THEORY))
    assert r.objective_rel_diff <= 1e-5
    assert r.Sigma_nu_eigenvalues[0] >= floor * (1 - 1e-5)
    assert r.rank == 3
    assert r.degradation <= g
    assert r.objective <= free.objective * (1 + 1e-8)  # Remark 4: the floor costs
    with pytest.raises(DefenceError, match=r"floor gamma_c=\S+ needs tr dS0 >= 1\.01 > gamma_p=1"):
        design(ks, DefenceOptions(g, floor=1.01 * g / tr_wc, theory=THEORY))


def test_scs_agrees_with_clarabel(
    designs: dict[tuple[float, str], DefenceResult], ks: Model
) -> None:
    ref = designs[(10.0, "whole")]
    r = design(ks, DefenceOptions(10.0, solver="scs", theory=THEORY))
    assert r.sdp.solver == "scs"
    assert r.sdp.fallback is None
    assert r.objective_rel_diff <= 1e-5
    assert r.objective == pytest.approx(ref.objective, rel=1e-5)
    assert r.attacker_error("after", True) == pytest.approx(
        ref.attacker_error("after", True), rel=1e-4
    )
    assert r.degradation <= 10.0
    # SCS is first-order: Sigma_nu along the flat directions of the optimum only to ~1e-3.
    assert np.allclose(r.Sigma_nu, ref.Sigma_nu, atol=1e-2 * float(np.abs(ref.Sigma_nu).max()))
    sdp = solve_sdp(closed_loop(ks), 10.0, solver="scs")
    assert sdp.solver == "scs"
    assert sdp.status == "optimal"


def test_untrusted_optimum_is_rejected(ks: Model) -> None:
    """An agreement no solver can reach: the default and the tightened solve both fail it."""
    with pytest.raises(DefenceError, match="even with tightened CLARABEL tolerances"):
        design(ks, DefenceOptions(10.0, rtol=1e-15, theory=THEORY))


def test_budget_weight_is_the_adjoint_of_eq10(ks: Model) -> None:
    cl = closed_loop(ks)
    Wc = np.asarray(budget_weight(cl))
    rng = np.random.default_rng(7)
    for _ in range(5):
        G = rng.standard_normal((cl.n_c, 2))
        N = G @ G.T
        assert np.sum(Wc * N) == pytest.approx(np.trace(_delta_sigma0(ks, N)), rel=1e-10)


def test_psd_clip() -> None:
    rng = np.random.default_rng(3)
    v = rng.standard_normal(3)
    M = np.outer(v, v) - 1e-9 * np.eye(3) + 1e-12 * rng.standard_normal((3, 3))
    out, w = psd_clip(M)
    assert np.array_equal(out, out.T)
    assert w[0] == 0.0
    assert w[1] == 0.0
    assert np.linalg.eigvalsh(out)[0] >= -1e-15 * w[-1]
    assert np.allclose(out, np.outer(v, v), atol=1e-8)


# --- the defended closed loop, simulated by a plain numpy loop ---------------------------


def _factor(S: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(S)
    return np.asarray(V * np.sqrt(np.clip(w, 0.0, None)))


@pytest.mark.parametrize(("gamma", "seed"), [(0.1, 20240601), (10.0, 20240602)])
def test_simulated_defended_loop_matches_theory(
    designs: dict[tuple[float, str], DefenceResult], gamma: float, seed: int
) -> None:
    """Plant, controller with nu, and the attacker's time-invariant Kalman filter, simulated
    as independent stationary chains; mean squares vs theory within 4.5 standard deviations
    (the SD is the exact one of a stationary Gaussian AR(1) process, checked against the
    spread between chains)."""
    r = designs[(gamma, "whole")]
    expect = log_expectations(r)
    m = r.model
    p, c = m.plant, m.controller
    assert p is not None
    assert c.C is not None
    assert c.D is not None
    assert c.Sigma_nu is not None
    cl = closed_loop(m)
    assert cl.Sigma0 is not None
    Lz = riccati.recursion(cl.Az, cl.Cz, cl.Q, cl.R, cl.Sigma0, 10_000, cl.controller_block).gain
    rng = np.random.default_rng(seed)
    chains, burn, T = 256, 100, 2000
    nx = p.n_x
    z = rng.standard_normal((chains, cl.n_z)) @ _factor(np.asarray(cl.Sigma0)).T
    x, xc = z[:, :nx].copy(), z[:, nx:].copy()
    zh = np.zeros((chains, cl.n_z))  # the attacker starts from 0 (Section 3.1)
    Fw, Fv, Fn = _factor(p.Sigma_w), _factor(p.Sigma_v), _factor(c.Sigma_nu)
    sums = {k: np.zeros(chains) for k in ("err", "x", "xc")}
    outer = {k: np.zeros((3, 3)) for k in ("err", "x", "xc")}
    for k in range(burn + T):
        y = x @ p.C.T + rng.standard_normal((chains, p.n_y)) @ Fv.T
        if k >= burn:
            e = xc - zh[:, nx:]
            for key, val in (("err", e), ("x", x), ("xc", xc)):
                sums[key] += np.sum(val**2, axis=1)
                outer[key] += val.T @ val
        u = xc @ c.C.T + y @ c.D.T
        zh = zh @ cl.Az.T + y @ cl.SRinv.T + (y - zh @ cl.Cz.T) @ Lz.T
        x = x @ p.A.T + u @ p.B.T + rng.standard_normal((chains, nx)) @ Fw.T
        xc = xc @ c.A.T + y @ c.B.T + rng.standard_normal((chains, c.n_c)) @ Fn.T
    rms = math.sqrt(sums["err"].mean() / T)
    assert abs(rms - expect.final_error_rms) <= 4.5 * expect.final_error_rms_sd(T) / math.sqrt(
        chains
    )
    blk = slice(nx, cl.n_z)
    theory = {
        "err": (expect.attacker_error_trace, expect.attacker_error_sd(T), r.Sigma_inf[blk, blk]),
        "x": (
            expect.state_trace("plant"),
            expect.state_sd("plant", T),
            expect.plant_covariance_after,
        ),
        "xc": (
            expect.state_trace("controller"),
            expect.state_sd("controller", T),
            expect.controller_covariance_after,
        ),
    }
    for key, (mean, sd, cov) in theory.items():
        per_chain = sums[key] / T
        z_score = (per_chain.mean() - mean) / (sd / math.sqrt(chains))
        assert abs(z_score) <= 4.5, (key, per_chain.mean(), mean, z_score)
        assert 0.75 <= per_chain.std(ddof=1) / sd <= 1.3, key
        emp = outer[key] / (chains * T)
        cov = np.asarray(cov)
        assert np.linalg.norm(emp - cov) <= 0.03 * np.linalg.norm(cov), key


def test_expected_log_statistics(
    ks: Model, designs: dict[tuple[float, str], DefenceResult]
) -> None:
    out = expected_log_statistics(ks, options=DefenceOptions(1.0, theory=THEORY))
    assert [e.gamma_p for e in out] == [0.1, 10.0]
    for e in out:
        r = designs[(e.gamma_p, "whole")]
        assert e.verdict == "confidential"
        assert e.attacker_error_trace == pytest.approx(r.attacker_error("after", True), rel=1e-9)
        assert e.final_error_rms == pytest.approx(math.sqrt(e.attacker_error_trace))
        assert e.state_trace("plant", "before") == pytest.approx(KS_BEFORE["x"], rel=1e-6)
        doc = e.to_json(samples=10_000)
        assert doc["sd"]["attacker_error_trace"] > 0
        json.dumps(doc)
    small, large = out
    assert large.attacker_error_trace > 50 * small.attacker_error_trace
    assert large.relative_final_error > small.relative_final_error


def test_mean_square_sd_scalar_ar1() -> None:
    a, s, N = 0.8, 2.0, 200_000
    sd = mean_square_sd(np.array([[a]]), np.array([[s]]), slice(0, 1), N)
    # Var of the mean of e^2 for large N: (2 s^2 / N) (1 + a^2) / (1 - a^2)
    assert sd == pytest.approx(math.sqrt(2 * s**2 / N * (1 + a**2) / (1 - a**2)), rel=1e-3)
    assert mean_square_sd(np.array([[0.0]]), np.array([[s]]), slice(0, 1), 1) == pytest.approx(
        math.sqrt(2) * s
    )


# --- property: verification matches the SDP on random small stable loops -----------------


@st.composite
def stable_loops(draw: st.DrawFn) -> Model:
    nx, nc = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    nu, ny = draw(st.integers(1, 2)), draw(st.integers(1, 2))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))

    def scaled(n: int, rho: float) -> np.ndarray:
        M = rng.standard_normal((n, n))
        return M * (rho / max(spectral_radius(M), 1e-3))

    A = scaled(nx, draw(st.floats(0.05, 0.9)))
    Ac = scaled(nc, draw(st.one_of(st.just(0.0), st.floats(0.05, 0.9))))
    gain = draw(st.one_of(st.just(0.0), st.floats(0.05, 0.5)))
    G, H = rng.standard_normal((nx, nx)), rng.standard_normal((ny, ny))
    plant = Plant(
        A,
        rng.standard_normal((nx, nu)),
        rng.standard_normal((ny, nx)),
        G @ G.T + 0.1 * np.eye(nx),
        H @ H.T + 0.1 * np.eye(ny),
    )
    ctrl = Controller(
        Ac,
        gain * rng.standard_normal((nc, ny)),
        gain * rng.standard_normal((nu, nc)),
        gain * rng.standard_normal((nu, ny)),
    )
    model = Model(1.0, ctrl, plant)
    assume(closed_loop(model).closed_loop_spectral_radius < 0.95)
    return model


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    model=stable_loops(),
    log_gamma=st.floats(-2.0, 2.0),
    objective=st.sampled_from(list(Objective)),
)
def test_verification_matches_sdp_on_random_loops(
    model: Model, log_gamma: float, objective: Objective
) -> None:
    gamma = 10.0**log_gamma
    r = design(model, DefenceOptions(gamma, objective, theory=THEORY))
    assert r.objective_rel_diff <= 1e-5
    assert r.degradation <= gamma
    X = _filter_are(r.model)
    blk = slice(r.n_x, r.n_x + r.n_c)
    ref = np.trace(X) if objective is Objective.WHOLE else np.trace(X[blk, blk])
    assert r.objective == pytest.approx(ref, rel=1e-7, abs=1e-12 * np.trace(X))
    assert r.sdp.objective == pytest.approx(ref, rel=1e-5)
    assert np.trace(_delta_sigma0(model, np.asarray(r.Sigma_nu))) <= gamma * (1 + 1e-10)
    assert r.Sigma_nu_eigenvalues[0] >= 0.0
    assert r.verdict_after.verdict in (Verdict.CONFIDENTIAL, Verdict.PARTIAL)


# --- model file, existing noise, bad input ---------------------------------------------


def test_round_trip_keeps_sigma_nu_bits(
    tmp_path: Path, designs: dict[tuple[float, str], DefenceResult]
) -> None:
    r = designs[(10.0, "whole")]
    out = tmp_path / "defended.toml"
    save_model(r.model, out, "header")
    back = load_model(out)
    assert back.controller.Sigma_nu is not None
    assert r.model.controller.Sigma_nu is not None
    assert np.array_equal(back.controller.Sigma_nu, r.model.controller.Sigma_nu)
    assert np.array_equal(back.controller.Sigma_nu, r.Sigma_nu)
    assert same_model(back, r.model)
    assert analyse(back, THEORY).attacker_error_trace == r.verdict_after.attacker_error_trace


def test_existing_sigma_nu(designs: dict[tuple[float, str], DefenceResult]) -> None:
    defended = designs[(10.0, "whole")].model
    with pytest.raises(DefenceError, match=r"already injects noise.*\(set existing\)"):
        design(defended, DefenceOptions(1.0, theory=THEORY))
    rep = design(defended, DefenceOptions(0.1, existing=ExistingNoise.REPLACE, theory=THEORY))
    fresh = designs[(0.1, "whole")]
    assert rep.objective == pytest.approx(fresh.objective, rel=1e-6)
    assert rep.verdict_before.verdict == Verdict.LEAKS
    add = design(defended, DefenceOptions(1.0, existing=ExistingNoise.ADD, theory=THEORY))
    old = np.asarray(defended.controller.Sigma_nu)
    assert add.model.controller.Sigma_nu is not None
    assert np.allclose(add.model.controller.Sigma_nu, old + add.Sigma_nu, rtol=0, atol=1e-14)
    assert add.degradation <= 1.0
    assert add.attacker_error("before", True) == pytest.approx(
        designs[(10.0, "whole")].attacker_error("after", True), rel=1e-9
    )
    assert add.attacker_error("after", True) > add.attacker_error("before", True)


def test_design_rejects_bad_input(ks: Model) -> None:
    for g in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(DefenceError, match="gamma_p"):
            DefenceOptions(g)
    with pytest.raises(DefenceError, match="floor"):
        DefenceOptions(1.0, floor=-0.1)
    c = ks.controller
    with pytest.raises(DefenceError, match="plant"):
        design(Model(0.5, c), DefenceOptions(1.0))
    with pytest.raises(DefenceError, match="actuator map"):
        design(ks.with_controller(Controller(c.A, c.B)), DefenceOptions(1.0))
    with pytest.raises(DefenceError, match="closed loop unstable"):
        design(_unstable_model(), DefenceOptions(1.0))


def _unstable_model() -> Model:
    plant = Plant(2.0, 1.0, 1.0, 1.0, 1.0)
    return Model(1.0, Controller(0.5, 0.0, 0.0, 0.0), plant)


_TOML = {
    "unstable.toml": dumps_model(_unstable_model()),
    "noplant.toml": "sample_time = 1.0\n[controller]\nA = 0.5\nB = 1.0\n",
    "noactuator.toml": "sample_time = 1.0\n[plant]\nA = 0.5\nB = 1.0\nC = 1.0\n"
    "Sigma_w = 1.0\nSigma_v = 1.0\n[controller]\nA = 0.5\nB = 1.0\n",
}


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = int(exc.code or 0)
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_writes_and_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.toml"
    rc, text, err = _run(["defend", "three-tank-KS.toml", "--gamma", "10", "-o", str(out)], capsys)
    assert rc == 0, err
    assert "leaks -> confidential" in text
    assert "numerical rank 1 of 3" in text
    head = out.read_text().splitlines()[:3]
    assert head[0].startswith("# Defended by `confaudit defend`")
    assert "gamma_p = 10.0" in head[1]
    assert "objective = whole" in head[1]
    assert "solver = CLARABEL" in head[2]
    back = load_model(out)
    assert back.controller.defended
    # refuses to overwrite, then --force; JSON report
    rc, _, err = _run(["defend", "three-tank-KS.toml", "--gamma", "1", "-o", str(out)], capsys)
    assert rc == 2
    assert "exists already" in err
    assert len(err.strip().splitlines()) == 1
    argv = ["defend", "three-tank-KS.toml", "--gamma", "1", "-o", str(out), "--force", "--json"]
    rc, text, err = _run([*argv, "--objective", "controller"], capsys)
    assert rc == 0, err
    doc = json.loads(text)
    assert doc["objective"] == "controller"
    assert doc["verdict"]["verdict"] == "confidential"
    assert doc["degradation"]["trace"] <= 1.0
    assert doc["verification"]["objective_rel_diff"] <= 1e-5
    assert np.array_equal(np.array(doc["Sigma_nu_written"]), load_model(out).controller.Sigma_nu)
    # existing noise: refused, then --add
    rc, _, err = _run(["defend", str(out), "--gamma", "1", "-o", str(tmp_path / "e.toml")], capsys)
    assert rc == 2
    assert "--replace" in err
    rc, text, err = _run(
        ["defend", str(out), "--gamma", "1", "-o", str(tmp_path / "e.toml"), "--add"], capsys
    )
    assert rc == 0
    assert "kept (--add)" in text


def test_cli_sweep_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "sweep.png"
    argv = ["defend", "three-tank-KS.toml", "--sweep", "0.1,1,10", "--plot", str(png), "--json"]
    rc, text, err = _run(argv, capsys)
    assert rc == 0, err
    rows = json.loads(text)["sweep"]
    assert [row["gamma_p"] for row in rows] == [0.1, 1.0, 10.0]
    assert (
        rows[0]["attacker_error_trace"]
        < rows[1]["attacker_error_trace"]
        < rows[2]["attacker_error_trace"]
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rc, text, _ = _run(["defend", "three-tank-KS.toml", "--sweep", "0.1,10"], capsys)
    assert rc == 0
    assert "residual" in text.splitlines()[1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["three-tank-KS.toml", "--gamma", "0"], "gamma_p: the budget must be a finite number > 0"),
        (["three-tank-KS.toml", "--gamma", "-2"], "gamma_p"),
        (["three-tank-KS.toml", "--gamma", "nan"], "gamma_p"),
        (["three-tank-KS.toml", "--gamma", "1", "--floor", "1"], "floor gamma_c=1 needs tr dS0 >="),
        (["unstable.toml", "--gamma", "1"], "closed loop unstable"),
        (["noplant.toml", "--gamma", "1"], "needs the plant model"),
        (["noactuator.toml", "--gamma", "1"], "needs the actuator map"),
        (["three-tank-KS.toml", "--sweep", "1,x"], "--sweep: 'x' is not a number"),
        (["three-tank-KS.toml", "--sweep", "1,0"], "--sweep: every gamma_p"),
        (["three-tank-KS.toml"], "give --gamma G and -o"),
        (["three-tank-KS.toml", "--gamma", "1", "--plot", "p.png"], "--plot: needs --sweep"),
        (["missing.toml", "--gamma", "1"], "model file not found"),
    ],
)
def test_cli_bad_input_exits_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    args: list[str],
    message: str,
) -> None:
    monkeypatch.chdir(tmp_path)
    for name, text in _TOML.items():
        (tmp_path / name).write_text(text)
    needs_output = "--gamma" in args
    argv = ["defend", *args, *(["-o", "out.toml"] if needs_output else [])]
    rc, _out, err = _run(argv, capsys)
    assert rc == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out.toml").exists()


def test_cli_existing_noise_without_flag_exits_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    designs: dict[tuple[float, str], DefenceResult],
) -> None:
    src = tmp_path / "defended.toml"
    save_model(designs[(0.1, "whole")].model, src)
    rc, _, err = _run(["defend", str(src), "--gamma", "1", "-o", str(tmp_path / "o.toml")], capsys)
    assert rc == 2
    assert "controller.Sigma_nu: the model already injects noise" in err
    rc, text, err = _run(
        ["defend", str(src), "--gamma", "1", "-o", str(tmp_path / "o.toml"), "--replace"], capsys
    )
    assert rc == 0, err
    assert "discarded (--replace)" in text
