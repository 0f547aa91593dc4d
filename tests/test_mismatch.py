"""The mismatched attacker: its true error from the augmented system [z; z^].

References: a plain numpy recursion in the ``[z; z^]`` coordinates written for the tests
(:mod:`mismatch_refs`), a seeded Monte Carlo simulation of the loop with the attacker
listening (tolerance: 5 standard deviations of the sample mean, from the theory), the
paper's Riccati recursion when the attacker's model is the truth, the Lyapunov residual,
the optimality of the Kalman filter (no linear predictor does better than the exact one),
and a recorded log audited with a perturbed model (4 standard deviations of a mean of
correlated squared Gaussian errors).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit.cli import main
from confaudit.errors import ModelError
from confaudit.maths import mismatch as mm
from confaudit.maths import riccati
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.estimators import registry
from confaudit.maths.estimators.registry import EstimatorName
from confaudit.maths.mismatch_verdict import analyse_mismatch
from confaudit.maths.theory import TheoryOptions
from confaudit.model.file import save_model
from confaudit.model.records import Controller, Model, Plant
from mismatch_refs import joint_recursion, monte_carlo, perturbed

FAST = TheoryOptions(horizon=20_000)


def _sequence(truth: Model, attacker: Model, kind: EstimatorName, steps: int) -> mm.Sequence:
    cl = closed_loop(truth)
    acl = closed_loop(attacker) if kind != "replica" else None
    pred = registry.attacker_estimator(kind, attacker, acl)
    ro = mm.readouts(truth, cl, attacker, pred.n_x)
    return mm.sequence(
        mm.truth_system(truth, cl),
        pred,
        ro,
        mm.initial_covariance(cl, pred.n_x),
        np.zeros(steps, dtype=np.bool_),
        rtol=riccati.DEFAULT_RTOL,
        patience=riccati.DEFAULT_PATIENCE,
    )


def _bigger_plant(model: Model) -> Model:
    """The model with a fourth plant state the attacker believes in: decoupled, stable,
    unmeasured (its plant order differs from the truth's)."""
    p = model.plant
    assert p is not None
    A = np.block([[p.A, np.zeros((3, 1))], [np.zeros((1, 3)), np.array([[0.5]])]])
    B = np.vstack([p.B, np.zeros((1, p.n_u))])
    C = np.hstack([p.C, np.zeros((p.n_y, 1))])
    Sw = np.diag([*np.diag(p.Sigma_w), 0.3])
    return Model(model.sample_time, model.controller, Plant(A, B, C, Sw, p.Sigma_v), "4 states")


@pytest.mark.parametrize("kind", ["kalman", "observer", "replica"])
@pytest.mark.parametrize("name", ["ks", "ku", "ki"])
def test_the_augmented_recursion_is_the_independent_one(
    kind: EstimatorName, name: str, request: pytest.FixtureRequest
) -> None:
    truth: Model = request.getfixturevalue(f"model_{name}")
    attacker = perturbed(truth, 0.02, seed=7)
    if kind != "replica" and closed_loop(attacker).Sigma0 is None:
        pytest.skip("the perturbation destabilised the attacker's loop")
    steps = 150
    ref = np.trace(joint_recursion(truth, attacker, kind, steps), axis1=1, axis2=2)
    got = _sequence(truth, attacker, kind, steps).values[:, 0]
    finite = np.isfinite(got)
    # an unstable replica or observer (K_U, K_I) stops at its first step: inf from there
    assert np.all(finite) or not np.all(np.isfinite(ref[-1:])) or ref[-1] > 1e3 * ref[0]
    k = int(np.count_nonzero(finite))
    np.testing.assert_allclose(got[:k], ref[:k], rtol=1e-9, atol=1e-12 * ref[0])


def test_a_different_plant_order_is_handled(model_ks: Model) -> None:
    attacker = _bigger_plant(perturbed(model_ks, 0.01, seed=3))
    ref = np.trace(joint_recursion(model_ks, attacker, "kalman", 120), axis1=1, axis2=2)
    got = _sequence(model_ks, attacker, "kalman", 120).values[:, 0]
    np.testing.assert_allclose(got, ref, rtol=1e-9)


@pytest.mark.parametrize("kind", ["kalman", "observer", "replica"])
def test_monte_carlo_agrees_with_the_augmented_recursion(
    model_ks: Model, kind: EstimatorName
) -> None:
    attacker = perturbed(model_ks, 0.05, seed=11)
    steps, runs = 40, 20_000
    cov = joint_recursion(model_ks, attacker, kind, steps)
    theory = _sequence(model_ks, attacker, kind, steps).values[:, 0]
    sim = monte_carlo(model_ks, attacker, kind, steps, runs, seed=2024)
    # mean of ||e||^2 over independent Gaussian runs: variance 2 ||Cov||_F^2 / runs
    sd = np.sqrt(2.0 * np.sum(cov**2, axis=(1, 2)) / runs)
    assert np.all(np.abs(sim - theory) <= 5.0 * sd), np.max(np.abs(sim - theory) / sd)
    assert theory[-1] > 1e-4 * theory[0]  # the perturbation is visible: not a trivial test


@pytest.mark.parametrize("name", ["ks", "ku", "ki"])
def test_the_exact_attacker_is_the_papers(name: str, request: pytest.FixtureRequest) -> None:
    model: Model = request.getfixturevalue(f"model_{name}")
    steps = 3000
    cl = closed_loop(model)
    assert cl.Sigma0 is not None
    ref = riccati.recursion(
        cl.Az, cl.Cz, cl.Q, cl.R, cl.Sigma0, steps, cl.controller_block, backend="numpy"
    )
    seq = _sequence(model, model, "kalman", steps)
    prior = float(np.trace(cl.Sigma0[cl.controller_block, cl.controller_block]))
    assert np.max(np.abs(seq.values[:, 0] - ref.trace_c)) <= 1e-12 * prior
    assert np.max(np.abs(seq.belief - ref.trace_c)) <= 1e-12 * prior


@pytest.mark.parametrize("name", ["ks", "ku", "ki"])
def test_with_other_equal_to_model_every_number_is_todays(
    name: str, request: pytest.FixtureRequest, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model: Model = request.getfixturevalue(f"model_{name}")
    copy = tmp_path / "copy.toml"
    save_model(replace(model, name="a copy"), copy)
    bundled = f"three-tank-K{name[1].upper()}.toml"
    args = ["check", bundled, "--json", "--horizon", "20000"]
    assert main(args) == 0
    today = json.loads(capsys.readouterr().out)
    assert main([*args, "--attacker-model", str(copy)]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key, value in today.items():
        if key == "assumptions":
            assert {k: doc[key][k] for k in value} == value
        else:
            assert doc[key] == value, key
    assert doc["attacker_model"]["identical"] is True
    assert doc["attacker_belief_trace"] == today["attacker_error_trace"]
    assert doc["assumptions"]["attacker_model_exact"] is True


def test_a_perturbed_attacker_believes_more_than_it_gets(model_ks: Model) -> None:
    attacker = perturbed(model_ks, 0.01, seed=3, what="controller")
    r = analyse_mismatch(model_ks, attacker, FAST)
    assert r.verdict == "partial" and not r.perfectly_estimable
    assert r.attacker is not None and r.attacker.belief.verdict == "leaks"
    assert r.attacker.belief_trace is not None and r.attacker_error_trace is not None
    assert r.attacker.belief_trace < 1e-12 < r.attacker_error_trace
    # the stationary table's kalman (Lyapunov with the limiting gain) is the recursion's limit
    st_kalman = r.attacker.stationary["kalman"]["xc"]
    assert st_kalman == pytest.approx(r.attacker_error_trace, rel=1e-8)
    assert r.assumptions["attacker_model_exact"] is False
    assert r.assumptions["attacker_error_bounded"] is True
    json.dumps(r.to_json(), allow_nan=False)


def test_a_plant_error_alone_does_not_hide_a_stable_controller(model_ks: Model) -> None:
    """Theorem 2's observer never uses the plant model in its controller rows ([Lbar; 0])."""
    attacker = perturbed(model_ks, 0.05, seed=5, what="plant")
    r = analyse_mismatch(model_ks, attacker, FAST)
    assert r.verdict == "leaks"
    assert r.attacker is not None
    assert r.attacker.stationary["replica"]["xc"] == 0.0
    assert r.attacker.stationary["observer"]["xc"] < 1e-20


def test_the_stationary_solution_solves_the_lyapunov_equation(model_ks: Model) -> None:
    attacker = perturbed(model_ks, 0.03, seed=9)
    cl, acl = closed_loop(model_ks), closed_loop(attacker)
    t = mm.truth_system(model_ks, cl)
    pred = registry.attacker_estimator("observer", attacker, acl)
    st = mm.stationary(t, pred, mm.readouts(model_ks, cl, attacker, pred.n_x))
    assert st.Pi is not None and st.values is not None
    from confaudit.maths._mismatch_kernels import augmented

    A, E = augmented(t, pred.F, pred.G, pred.n_x)
    res = st.Pi - A @ st.Pi @ A.T - E @ t.W @ E.T
    assert np.linalg.norm(res) <= 1e-10 * np.linalg.norm(st.Pi)
    assert np.all(np.linalg.eigvalsh(st.Pi) > -1e-10 * np.linalg.norm(st.Pi))
    seq = _sequence(model_ks, attacker, "observer", 5000)
    assert seq.values[-1, 0] == pytest.approx(st.values[0], rel=1e-9)


def _no_nan(text: str) -> Any:
    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in the JSON")

    return json.loads(text, parse_constant=refuse)


def test_an_unstable_augmented_system_is_said_and_nothing_overflows(
    model_ks: Model, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    c = model_ks.controller
    wild = Model(model_ks.sample_time, Controller(c.A * 3.0, c.B, c.C, c.D), None, "Ac x 3")
    r = analyse_mismatch(model_ks, wild, FAST)
    assert r.verdict == "confidential" and r.attacker_error_trace is None
    assert r.assumptions["attacker_error_bounded"] is False
    assert any("grows without bound" in n for n in r.notes)
    json.dumps(r.to_json(), allow_nan=False)
    path = tmp_path / "wild.toml"
    save_model(wild, path)
    assert main(["check", "three-tank-KS.toml", "--attacker-model", str(path), "--json"]) == 0
    doc = _no_nan(capsys.readouterr().out)
    assert doc["attacker_model"]["error_bounded"] is False
    assert doc["attacker_model"]["stationary"]["replica"]["xc"] is None


def test_an_attacker_without_a_stationary_sigma0_gets_no_leak(model_ks: Model) -> None:
    p = model_ks.plant
    assert p is not None
    # a plant the attacker believes unstable enough that its own loop is unstable
    wrong = Model(model_ks.sample_time, model_ks.controller, replace(p, A=p.A * 2.5), "bad")
    assert closed_loop(wrong).Sigma0 is None
    r = analyse_mismatch(model_ks, wrong, FAST)
    assert r.verdict == "unknown" and r.attacker_error_trace is None
    assert r.assumptions["attacker_closed_loop_stable"] is False
    assert "cannot start its Kalman filter" in r.notes[0]
    json.dumps(r.to_json(), allow_nan=False)


def test_dimensions_must_agree(
    model_ks: Model, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    c = model_ks.controller
    small = Model(0.5, Controller(c.A[:2, :2], c.B[:2], c.C[:, :2], c.D), None, "2 states")
    with pytest.raises(ModelError, match="controller states.*must agree"):
        analyse_mismatch(model_ks, small, FAST)
    path = tmp_path / "small.toml"
    save_model(small, path)
    assert main(["check", "three-tank-KS.toml", "--attacker-model", str(path)]) == 2
    assert "2 controller states, the true model 3" in capsys.readouterr().err
    slow = replace(model_ks, sample_time=1.0)
    with pytest.raises(ModelError, match="sample_time"):
        analyse_mismatch(model_ks, slow, FAST)


@settings(max_examples=15, deadline=None)
@given(eps=st.floats(1e-3, 0.1), seed=st.integers(0, 10_000))
def test_no_linear_predictor_beats_the_exact_kalman(eps: float, seed: int) -> None:
    """The Kalman predictor is optimal among linear functions of y(0..k-1), at every k."""
    from confaudit.model.file import open_model

    truth, _ = open_model("three-tank-KU.toml")
    attacker = perturbed(truth, eps, seed)
    if closed_loop(attacker).Sigma0 is None:
        return
    exact = _sequence(truth, truth, "kalman", 200).values[:, 0]
    got = _sequence(truth, attacker, "kalman", 200).values[:, 0]
    assert np.all(got >= exact * (1 - 1e-9) - 1e-12)


# --- a recorded log audited with a perturbed copy -----------------------------------------


def _mean_sq_sd(truth: Model, attacker: Model, kind: EstimatorName, n: int) -> float:
    """Standard deviation of the mean of ||e_k||^2 over n consecutive stationary samples:
    ``Var sum ||e_k||^2 = 2 sum_{k,l} ||M Aw^|k-l| Pi M^T||_F^2`` for Gaussian ``e``."""
    cl = closed_loop(truth)
    acl = None if kind == "replica" else closed_loop(attacker)
    # the stationary form: the kalman at its limiting gain (unit-circle tolerance 1e-9)
    pred = registry.attacker_form(kind, attacker, acl, 1e-9)
    assert pred is not None
    t = mm.truth_system(truth, cl)
    ro = mm.readouts(truth, cl, attacker, pred.n_x, ("xc",))
    st = mm.stationary(t, pred, ro)
    assert st.Pi is not None
    from confaudit.maths._mismatch_kernels import augmented

    A, _ = augmented(t, pred.F, pred.G, pred.n_x)
    M = ro.M[0]
    total = 0.0
    X = st.Pi.copy()
    for tau in range(n):
        C = M @ X @ M.T
        c2 = float(np.sum(C**2))
        total += (n if tau == 0 else 2 * (n - tau)) * c2
        if c2 < 1e-18 * float(np.sum((M @ st.Pi @ M.T) ** 2)):
            break
        X = A @ X
    return float(np.sqrt(2.0 * total) / n)


def test_a_recorded_log_audited_with_a_perturbed_copy(
    model_ks: Model, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from confaudit.workflows.record import record

    log = tmp_path / "ks.mcap"
    record(model_ks, log, steps=20_000, seed=31)
    attacker = perturbed(model_ks, 0.01, seed=3, what="controller", name="K_S off by 1 %")
    path = tmp_path / "off.toml"
    save_model(attacker, path)
    out = tmp_path / "a.json"
    args = [
        "audit",
        str(log),
        "--attacker-model",
        str(path),
        "--json",
        str(out),
        "--horizon",
        "20000",
    ]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "computed (true) error rms" in text and "it believes: leaks" in text
    doc = _no_nan(out.read_text())
    assert doc["verdict"] == "partial" and doc["attacker_model_source"] == str(path)
    assert doc["model_matches_log"] is True  # the truth's test, not the attacker's
    n = doc["estimators"]["kalman"]["tail_samples"]
    for kind in ("kalman", "observer", "replica"):
        e = doc["estimators"][kind]
        measured, computed = e["final_error_rms"] ** 2, e["computed_final_error_rms"] ** 2
        sd = _mean_sq_sd(model_ks, attacker, kind, n)  # type: ignore[arg-type]
        assert abs(measured - computed) <= 4.0 * sd, (kind, measured, computed, sd)
        assert e["error_bounded"] is True
    assert doc["attacker_error_trace"] == pytest.approx(
        doc["estimators"]["kalman"]["computed_final_error_rms"] ** 2, rel=1e-6
    )


def test_a_log_audited_with_an_unstable_attacker_reports_it(
    model_ks: Model, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from confaudit.workflows.record import record

    log = tmp_path / "ks.mcap"
    record(model_ks, log, steps=2000, seed=1)
    c = model_ks.controller
    # Ac scaled (rho 1.04): the attacker's own loop stays stable, its observer and replica do not
    wild = Model(0.5, replace(c, A=c.A * 2.5), model_ks.plant, "Ac x 2.5")
    assert closed_loop(wild).Sigma0 is not None
    path = tmp_path / "wild.toml"
    save_model(wild, path)
    out = tmp_path / "w.json"
    rep = tmp_path / "w.md"
    assert (
        main(
            [
                "audit",
                str(log),
                "--attacker-model",
                str(path),
                "--json",
                str(out),
                "--report",
                str(rep),
                "--horizon",
                "5000",
            ]
        )
        == 0
    )
    capsys.readouterr()
    doc = _no_nan(out.read_text())
    assert doc["estimators"]["replica"]["error_bounded"] is False
    assert doc["estimators"]["replica"]["computed_final_error_rms"] is None
    assert "## The attacker's own model" in rep.read_text()


def test_an_audit_with_an_identical_attacker_model_is_todays(
    model_ks: Model, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from pathlib import Path as _P

    from confaudit.workflows.batch.inputs import attached_model

    log = _P(__file__).resolve().parents[1] / "sample_logs" / "three-tank-KS.mcap"
    # the model the log carries (the bundled file, discretised again here, can differ from
    # it in the last bits of the ZOH on another machine: then it is not the same model)
    carried = attached_model(log)
    assert carried is not None and carried.name == model_ks.name
    copy = tmp_path / "copy.toml"
    save_model(replace(carried, name="a copy"), copy)
    base = ["audit", str(log), "--horizon", "20000", "--json"]
    assert main([*base, str(tmp_path / "a.json")]) == 0
    assert main([*base, str(tmp_path / "b.json"), "--attacker-model", str(copy)]) == 0
    capsys.readouterr()
    today = json.loads((tmp_path / "a.json").read_text())
    doc = json.loads((tmp_path / "b.json").read_text())
    for key, value in today.items():
        if key == "assumptions":
            assert {k: doc[key][k] for k in value} == value
        elif key == "estimators":
            for name, e in value.items():
                assert {k: doc[key][name][k] for k in e} == e, name
        else:
            assert doc[key] == value, key
    assert doc["attacker_model"]["identical"] is True
