"""A mismatched attacker with taps and estimates of its own (predictor, filter).

References: the paper's attacker through both routes (the time-varying recursion's limit
and the tapped route's Lyapunov solution), the exact attacker (today's verdict for the
tap set, number for number), a plain numpy iteration in ``[z; z^]`` coordinates with gains
computed in the test, a seeded Monte Carlo simulation, and a recorded log.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from confaudit.cli import main
from confaudit.errors import ModelError
from confaudit.maths.access import Access, Estimate, tap_model
from confaudit.maths.attackers import Attackers
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.mismatch_access import analyse_tapped_mismatch
from confaudit.maths.mismatch_verdict import analyse_mismatch
from confaudit.maths.theory import TheoryOptions
from confaudit.model.file import save_model
from confaudit.model.records import Model
from mismatch_refs import perturbed

FAST = TheoryOptions(horizon=20_000)


@pytest.mark.parametrize("name", ["ks", "ku"])
def test_the_papers_attacker_by_both_routes(name: str, request: pytest.FixtureRequest) -> None:
    truth: Model = request.getfixturevalue(f"model_{name}")
    attacker = perturbed(truth, 0.01, seed=3, what="controller")
    paper = analyse_mismatch(truth, attacker, FAST)
    tapped = analyse_tapped_mismatch(truth, attacker, Access((0, 1)), FAST)
    assert paper.attacker is not None and tapped.attacker_error_trace is not None
    assert tapped.attacker_error_trace == pytest.approx(
        paper.attacker.stationary["kalman"]["xc"], rel=1e-10
    )
    assert tapped.verdict == paper.verdict


@pytest.mark.parametrize(
    "access",
    [
        Access((0,), ()),
        Access((0, 1), (0,)),
        Access((0, 1), (), Estimate.FILTER),
        Access((), (0, 1)),
    ],
    ids=lambda a: a.label(),
)
def test_the_exact_attacker_is_todays_verdict_for_the_tap_set(
    model_ks: Model, access: Access
) -> None:
    today = Attackers(model_ks, FAST).judge(access)
    got = analyse_tapped_mismatch(model_ks, model_ks, access, FAST)
    doc, ref = got.to_json(), today.to_json()
    for key, value in ref.items():
        if key != "assumptions":
            assert doc[key] == value, key
    assert doc["attacker_model"]["identical"] is True


def _ginv(Om: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Written here: eigenvalues below 1e-12 of the prior-scaled innovation covariance dropped."""
    D = 1.0 / np.sqrt(scale)
    w, V = np.linalg.eigh(D[:, None] * Om * D[None, :])
    keep = w > 1e-12
    return D[:, None] * ((V[:, keep] / w[keep]) @ V[:, keep].T) * D[None, :]


def _reference(truth: Model, attacker: Model, access: Access, steps: int = 3000) -> float:
    """Stationary tr Cov(xc - xc^) by iterating the attacker's own Riccati (plain form), then
    the joint covariance of [z; z^] with its limiting gains, in the test's own coordinates."""
    ta, tt = (
        tap_model(attacker, closed_loop(attacker), access),
        tap_model(truth, closed_loop(truth), access),
    )
    P = np.array(ta.Sigma0)
    for _ in range(steps):
        Om = ta.H @ P @ ta.H.T + ta.R
        K = (ta.Az_prime @ P @ ta.H.T + ta.S) @ _ginv(Om, ta.scale)
        P = ta.Az_prime @ P @ ta.Az_prime.T + ta.L_xi @ ta.L_xi.T - K @ Om @ K.T
        P = 0.5 * (P + P.T)
    Om = ta.H @ P @ ta.H.T + ta.R
    inv = _ginv(Om, ta.scale)
    K = (ta.Az_prime @ P @ ta.H.T + ta.S) @ inv
    Kf = P @ ta.H.T @ inv if access.estimate is Estimate.FILTER else np.zeros_like(K)
    nz, nh, nc = tt.n_z, ta.n_z, tt.n_c
    A = np.block([[tt.Az_prime, np.zeros((nz, nh))], [K @ tt.H, ta.Az_prime - K @ ta.H]])
    E = np.vstack([tt.L_xi, K @ tt.L_v])
    Pi = scipy.linalg.solve_discrete_lyapunov(A, E @ E.T, method="direct")
    # xc - xc^(k|k), xc^(k|k) = S_h z^ + Kf_c (H z + L_v eps - H^ z^)
    Mz = np.zeros((nc, nz + nh))
    Mz[:, nz - nc : nz] = np.eye(nc)
    Sh = np.zeros((nc, nz + nh))
    Sh[:, nz + nh - nc :] = np.eye(nc)
    Kc = Kf[-nc:]
    Hz = np.hstack([tt.H, np.zeros((tt.H.shape[0], nh))])
    Hh = np.hstack([np.zeros((ta.H.shape[0], nz)), ta.H])
    Mw = Mz - Sh - Kc @ (Hz - Hh)
    Mn = -Kc @ tt.L_v
    return float(np.trace(Mw @ Pi @ Mw.T) + np.trace(Mn @ Mn.T))


@pytest.mark.parametrize(
    "access",
    [
        Access((0,), ()),
        Access((0, 1), (), Estimate.FILTER),
        Access((1,), (1,), Estimate.FILTER),
        Access((), (0, 1)),
    ],
    ids=lambda a: a.label(),
)
def test_the_tapped_error_is_the_independent_iteration(model_ks: Model, access: Access) -> None:
    attacker = perturbed(model_ks, 0.02, seed=5)
    got = analyse_tapped_mismatch(model_ks, attacker, access, FAST)
    assert got.attacker_error_trace is not None
    assert got.attacker_error_trace == pytest.approx(
        _reference(model_ks, attacker, access), rel=1e-7
    )


def test_monte_carlo_of_a_mismatched_filter(model_ks: Model) -> None:
    """Seeded simulations of the loop with the attacker's filter on y[0] and u[1] (its
    limiting gains, from the library): the mean squared error at the end, 5 sigma."""
    access = Access((0,), (1,), Estimate.FILTER)
    attacker = perturbed(model_ks, 0.05, seed=8)
    value = analyse_tapped_mismatch(model_ks, attacker, access, FAST).attacker_error_trace
    assert value is not None
    from confaudit.maths.mismatch_access import limiting_gains
    from confaudit.maths.taprecursion import tap_recursion

    ta = tap_model(attacker, closed_loop(attacker), access)
    K, Kf = limiting_gains(ta, tap_recursion(ta, 20_000).final_predictor)
    p, c = model_ks.plant, model_ks.controller
    assert p is not None and c.C is not None and c.D is not None
    cl = closed_loop(model_ks)
    assert cl.Sigma0 is not None
    rng = np.random.default_rng(77)
    runs, steps = 20_000, 120
    z = rng.multivariate_normal(np.zeros(6), cl.Sigma0, size=runs)
    x, xc, zh = z[:, :3], z[:, 3:], np.zeros((runs, 6))
    for k in range(steps + 1):
        v = rng.multivariate_normal(np.zeros(2), p.Sigma_v, size=runs)
        y = x @ p.C.T + v
        u = xc @ c.C.T + y @ c.D.T
        m = np.hstack([y[:, :1], u[:, 1:]])
        innov = m - zh @ ta.H.T
        filt = zh + innov @ Kf.T
        if k == steps:
            sq = np.sum((xc - filt[:, 3:]) ** 2, axis=1)
            break
        zh = zh @ ta.Az_prime.T + innov @ K.T
        w = rng.multivariate_normal(np.zeros(3), p.Sigma_w, size=runs)
        x, xc = x @ p.A.T + u @ p.B.T + w, xc @ c.A.T + y @ c.B.T
    sd = np.std(sq) / np.sqrt(runs)
    assert abs(np.mean(sq) - value) <= 5 * sd, (np.mean(sq), value, sd)


def test_an_overconfident_tapped_attacker_diverges_and_the_log_shows_it(
    model_ku: Model, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """K_U with u[0] tapped: the exact attacker leaks; one with a 1 % wrong controller
    believes it knows xc exactly, stops correcting, and its error grows without bound."""
    attacker = perturbed(model_ku, 0.01, seed=3, what="controller", name="K_U off by 1 %")
    access = Access((0, 1), (0,))
    assert analyse_tapped_mismatch(model_ku, model_ku, access, FAST).verdict == "leaks"
    r = analyse_tapped_mismatch(model_ku, attacker, access, FAST)
    assert r.verdict == "confidential" and r.attacker_error_trace is None
    assert r.assumptions["attacker_error_bounded"] is False
    json.dumps(r.to_json(), allow_nan=False)
    from confaudit.workflows.record import record

    log = tmp_path / "ku.mcap"
    record(model_ku, log, steps=3000, seed=2)
    path = tmp_path / "off.toml"
    save_model(attacker, path)
    out = tmp_path / "a.json"
    args = [
        "audit",
        str(log),
        "--attacker-model",
        str(path),
        "--actuators",
        "0",
        "--json",
        str(out),
    ]
    assert main([*args, "--horizon", "20000"]) == 0
    text = capsys.readouterr().out
    assert "grows without bound" in text
    doc = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(c))
    kal = doc["estimators"]["kalman"]
    assert kal["error_bounded"] is False and kal["computed_final_error_rms"] is None
    assert kal["final_error_rms"] is None or kal["relative_final_error"] > 100


def test_a_filter_audit_measures_what_is_computed(
    model_ks: Model, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from confaudit.workflows.record import record

    log = tmp_path / "ks.mcap"
    record(model_ks, log, steps=20_000, seed=4)
    path = tmp_path / "off.toml"
    save_model(perturbed(model_ks, 0.01, seed=3, what="controller"), path)
    out = tmp_path / "a.json"
    args = [
        "audit",
        str(log),
        "--attacker-model",
        str(path),
        "--estimate",
        "filter",
        "--sensors",
        "0",
    ]
    assert main([*args, "--actuators", "1", "--json", str(out), "--horizon", "20000"]) == 0
    capsys.readouterr()
    kal = json.loads(out.read_text())["estimators"]["kalman"]
    measured, computed = kal["final_error_rms"] ** 2, kal["computed_final_error_rms"] ** 2
    # the mean over 2000 correlated samples: within 15 % (over seeds 4-9 the ratio spread
    # 0.93-1.02, about 3 % standard deviation: this is 5 of them)
    assert abs(measured - computed) <= 0.15 * computed, (measured, computed)


def test_the_smoother_is_refused(
    model_ks: Model, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    attacker = perturbed(model_ks, 0.01, seed=3)
    with pytest.raises(ModelError, match="smoother"):
        analyse_tapped_mismatch(model_ks, attacker, Access((0, 1), (), Estimate.SMOOTHER), FAST)
    path = tmp_path / "off.toml"
    save_model(attacker, path)
    assert (
        main(
            ["check", "three-tank-KS.toml", "--attacker-model", str(path), "--estimate", "smoother"]
        )
        == 2
    )
    assert "--estimate" in capsys.readouterr().err
