"""``defend --against``: the design against a tapped attacker, its certificate, its options.

The SDP's optimum is held to the tap recursion (the audit's own, independent of the SDP),
to a plain Riccati loop written here over a one-parameter family of ``Sigma_nu`` that it
must never lose to, and to a simulated log audited end to end.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from attacker_refs import measurement
from confaudit.audit.core import AuditOptions
from confaudit.cli import main
from confaudit.maths.access import Access, AccessRequest, Estimate
from confaudit.maths.closedloop import lyapunov
from confaudit.maths.defence.against import NoNoiseHelps, design_against
from confaudit.maths.defence.design import DefenceOptions
from confaudit.maths.defence.sdp import Objective
from confaudit.maths.defence.tapped import Noise, attacker_error, base_tap_model, certificate
from confaudit.maths.theory import TheoryOptions
from confaudit.model.records import Controller, Model, Plant
from confaudit.workflows.audit_file import audit_file
from confaudit.workflows.record import record

FILTER_U1 = Access((0, 1), (1,), Estimate.FILTER)


def _plain_filter_error(model: Model, access: Access, steps: int = 4000) -> float:
    """``tr`` of the stationary filter error on ``xc``: covariance loop, pinv, from Sigma0."""
    ms = measurement(model, access.sensors, access.actuators)
    A, Lx, H, Lv = ms.A, ms.Lx, ms.H, ms.Lv
    Q, S, R = Lx @ Lx.T, Lx @ Lv.T, Lv @ Lv.T
    P = ms.S0.copy()
    for _ in range(steps):
        Om = H @ P @ H.T + R
        Oi = np.linalg.pinv(Om, rcond=1e-12, hermitian=True)
        K = (A @ P @ H.T + S) @ Oi
        P = A @ P @ A.T + Q - K @ (A @ P @ H.T + S).T
        P = 0.5 * (P + P.T)
    Om = H @ P @ H.T + R
    Pf = P - P @ H.T @ np.linalg.pinv(Om, rcond=1e-12, hermitian=True) @ H @ P
    return float(np.trace(Pf[ms.blk, ms.blk]))


def _with_nu(model: Model, nu: np.ndarray) -> Model:
    c = model.controller
    return model.with_controller(Controller(c.A, c.B, c.C, c.D, nu, c.y_offset, c.state_basis))


@pytest.fixture(scope="module")
def ks_filter(model_ks):
    return design_against(model_ks, DefenceOptions(gamma_p=10.0), FILTER_U1)


def test_filter_design_is_reproduced_by_the_tap_recursion(ks_filter, model_ks) -> None:
    r = ks_filter
    assert r.sdp.status == "optimal" and r.sdp.lmi_residual < 1e-6
    assert r.rel_diff <= 1e-5
    assert r.error_after == pytest.approx(r.error_sdp, rel=1e-5)
    assert r.cost <= 10.0 and r.cost == pytest.approx(10.0, rel=1e-6)
    # the paper's design leaves this attacker almost nothing; this one keeps ~10
    assert r.paper_error is not None and r.paper_error < 1e-3
    assert r.error_after > 9.0
    # the written model, judged afresh, and the plain loop agree
    assert _plain_filter_error(r.model, FILTER_U1) == pytest.approx(r.error_after, rel=1e-6)


def test_no_member_of_a_one_parameter_family_beats_the_sdp(ks_filter, model_ks) -> None:
    """Rank-one ``Sigma_nu = c(t) v(t) v(t)^T`` on the budget, ``v`` rotating in the plane
    of two coordinate axes, then two random planes: the plain loop's filter error."""
    from confaudit.maths.closedloop import closed_loop

    cl = closed_loop(model_ks)
    n_c, n_x = cl.n_c, cl.n_x
    Wo = lyapunov(np.asarray(cl.Az_prime).T, np.eye(cl.n_z), "Wo")
    Wc = Wo[n_x:, n_x:]
    rng = np.random.default_rng(5)
    planes = [np.eye(n_c)[:, :2]] + [np.linalg.qr(rng.normal(size=(n_c, 2)))[0] for _ in range(2)]
    best = 0.0
    for E in planes:
        for t in np.linspace(0.0, np.pi, 13):
            v = E @ np.array([np.cos(t), np.sin(t)])
            nu = np.outer(v, v) * (10.0 / float(v @ Wc @ v))
            err = _plain_filter_error(_with_nu(model_ks, nu), FILTER_U1, 1500)
            best = max(best, err)
    assert best <= ks_filter.error_sdp * (1 + 1e-6)
    assert best > 0.1 * ks_filter.error_sdp  # the family is a real competitor


def test_partial_predictor_and_smoother_designs_are_verified(model_ks) -> None:
    opts = DefenceOptions(gamma_p=1.0)
    pred = design_against(model_ks, opts, Access((0,), (0, 1)), compare_paper=False)
    assert pred.rel_diff <= 1e-5 and pred.error_after > pred.error_before
    sm = design_against(
        model_ks, opts, Access((0, 1), (1,), Estimate.SMOOTHER, 12), compare_paper=False
    )
    # lag 12 relaxed to the SDP's lag: the gap is bounded and small
    assert sm.sdp.lag is not None and sm.sdp.lag < 12
    assert sm.gap_bound is not None and 0.0 <= sm.gap_bound <= 1e-3 * sm.error_after
    ref, _ = attacker_error(base_tap_model(sm.model, sm.access), sm.objective, 10**5)
    assert ref == pytest.approx(sm.error_after, rel=1e-9)


def _certified_loop() -> Model:
    """Two states, two inputs, ``Cc = -K`` invertible and ``Dc = 0``: both actuator rows
    reveal ``xc``; the controller already injects some noise."""
    A = np.array([[0.9, 0.2], [0.0, 0.7]])
    B = np.eye(2)
    C = np.array([[1.0, 0.0], [0.5, 1.0]])
    plant = Plant(A, B, C, 0.1 * np.eye(2), 0.05 * np.eye(2))
    K = np.array([[0.4, 0.1], [0.0, 0.3]])
    L = np.array([[0.3, 0.0], [0.1, 0.2]])
    Ac = A - B @ K - L @ C
    ctrl = Controller(Ac, L, -K, np.zeros((2, 2)), 0.2 * np.eye(2))
    return Model(1.0, ctrl, plant, name="certified")


def test_certificate_refuses_and_the_rank_argument_is_true() -> None:
    m = _certified_loop()
    access = Access((0,), (0, 1), Estimate.FILTER)
    cert = certificate(base_tap_model(m, access))
    assert cert.applies and cert.actuators == (0, 1) and cert.controller_rank == 2
    with pytest.raises(NoNoiseHelps):
        design_against(m, DefenceOptions(gamma_p=5.0, existing="add"), access)
    # independently: a large Sigma_nu leaves the plain filter loop at zero error on xc
    assert _plain_filter_error(_with_nu(m, 50.0 * np.eye(2)), access) < 1e-9
    # one actuator row does not determine xc: no certificate
    assert not certificate(base_tap_model(m, Access((0,), (0,), Estimate.FILTER))).applies


def test_actuator_noise_option_is_verified() -> None:
    m = _certified_loop()
    access = Access((0,), (0, 1), Estimate.FILTER)
    r = design_against(m, DefenceOptions(gamma_p=1.0), access, Noise.ACTUATOR)
    assert r.rel_diff <= 1e-5 and r.error_before < 1e-9 < 1e-2 < r.error_after
    assert r.cost == pytest.approx(1.0, rel=1e-6)  # the plant's E|x|^2 grows by gamma
    assert r.plant_state_trace[1] - r.plant_state_trace[0] == pytest.approx(r.cost, rel=1e-6)


def test_cli_prints_the_certificate_with_exit_7(tmp_path, capsys) -> None:
    from confaudit.model.file import save_model

    path = tmp_path / "certified.toml"
    save_model(_certified_loop(), path)
    args = ["defend", str(path), "--against", "filter", "--actuators", "all", "--gamma", "1"]
    assert main([*args, "--add", "--json"]) == 7
    doc = json.loads(capsys.readouterr().out)
    assert doc["impossible"] is True and doc["certificate"]["noise_free_actuators"] == [0, 1]
    assert doc["options"]["protect"]  # the minimal protect sets of exposure
    eta = doc["options"]["actuator_noise"]
    assert eta["verification"]["objective_rel_diff"] <= 1e-5
    assert main([*args, "--add"]) == 7
    assert "no controller-state noise can protect xc" in capsys.readouterr().out


def test_defended_log_audited_end_to_end(ks_filter, tmp_path) -> None:
    log = tmp_path / "ks-filter.mcap"
    record(ks_filter.model, log, steps=30_000, seed=23)
    res = audit_file(
        log,
        options=AuditOptions(
            theory=TheoryOptions(horizon=20_000), access=AccessRequest("all", "1", "filter")
        ),
        keep_traces=True,
    )
    limit = res.theory.attacker_error_trace
    assert limit == pytest.approx(ks_filter.error_after, rel=1e-6)
    err = res.estimators["kalman"].error
    sq = np.sum(err**2, axis=1)[500:]
    sq = sq[np.isfinite(sq)]
    n = sq.size // 50 * 50
    se = float(sq[:n].reshape(50, -1).mean(axis=1).std(ddof=1) / np.sqrt(50))
    assert abs(float(sq.mean()) - limit) <= 4 * se + 0.02 * limit
    assert res.consistency.passed is True


def test_cli_done_when_command(tmp_path, capsys) -> None:
    out, png = tmp_path / "ks-filter.toml", tmp_path / "curve.png"
    args = ["defend", "three-tank-KS.toml", "--against", "filter", "--actuators", "1"]
    args += ["--gamma", "10", "-o", str(out), "--sweep", "1,10", "--plot", str(png), "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    d = doc["design"]
    assert doc["impossible"] is False and d["against"]["actuators"] == [1]
    v = d["verification"]
    assert v["objective_rel_diff"] <= 1e-5 and d["attacker_error"]["after"] > 9.0
    assert [r["gamma_p"] for r in doc["sweep"]] == [1.0, 10.0]
    assert all(r["attacker_error"] > 100 * r["paper_design_error"] for r in doc["sweep"])
    assert png.read_bytes()[:4] == b"\x89PNG"
    from confaudit.model.file import load_model

    written = load_model(out)
    obj = Objective(d["objective"])
    again, _ = attacker_error(base_tap_model(written, FILTER_U1), obj, 10**5)
    assert again == pytest.approx(v["objective_sdp"], rel=1e-5)


def test_past_to_present_on_the_unstable_controller(model_ku) -> None:
    from confaudit.maths.defence.against import past_to_present

    p = past_to_present(model_ku, 1e-9, 10**6, max_lag=60)
    assert p.lag is not None and p.smoother_error is not None and p.present_error is not None
    assert p.smoother_error <= p.threshold
    before, _ = attacker_error(
        base_tap_model(model_ku, Access((0, 1), (), Estimate.SMOOTHER, p.lag - 1)),
        Objective.CONTROLLER,
        10**6,
    )
    assert before > p.threshold  # the least such lag
    assert p.rho > 1 and p.amplification > p.rho ** (2 * p.lag) * 0.01
    # carried to the present, the reconstruction is no better than the real-time filter
    assert p.present_error >= p.filter_error * (1 - 1e-6)


def test_actuator_noise_design_on_a_simulated_run() -> None:
    """The loop simulated here with ``u + eta`` (numpy, seeded), the attacker's filter run
    on its tapped rows (a plain correlated-noise Kalman loop): the measured mean square
    error on ``xc`` is the design's, to 4 standard errors of 40 batch means plus 2 %."""
    m = _certified_loop()
    access = Access((0,), (0, 1), Estimate.FILTER)
    r = design_against(m, DefenceOptions(gamma_p=1.0), access, Noise.ACTUATOR)
    p, c = m.plant, m.controller
    assert p is not None and c.C is not None and c.D is not None and c.Sigma_nu is not None
    nx, nc, nu_ = p.n_x, c.n_c, p.n_u
    rng = np.random.default_rng(3)
    sq = lambda M: np.linalg.cholesky(M + 1e-300 * np.eye(M.shape[0]))  # noqa: E731
    Wh, Vh, Nh = sq(p.Sigma_w), sq(p.Sigma_v), sq(c.Sigma_nu)
    w_, V_ = np.linalg.eigh(np.asarray(r.V))
    Eh = V_ * np.sqrt(np.clip(w_, 0, None))
    steps = 60_000
    x, xc = np.zeros(nx), np.zeros(nc)
    # the attacker's model: z = [x; xc], m = [y_0; u + eta]
    Az = np.block([[p.A + p.B @ c.D @ p.C, p.B @ c.C], [c.B @ p.C, c.A]])
    H = np.vstack([np.hstack([p.C[:1], np.zeros((1, nc))]), np.hstack([c.D @ p.C, c.C])])
    Lxi = np.block(
        [
            [Wh, p.B @ c.D @ Vh, np.zeros((nx, nc)), p.B @ Eh],
            [np.zeros((nc, nx)), c.B @ Vh, Nh, np.zeros((nc, nu_))],
        ]
    )
    Lv = np.vstack(
        [
            np.hstack([np.zeros((1, nx)), Vh[:1], np.zeros((1, nc + nu_))]),
            np.hstack([np.zeros((nu_, nx)), c.D @ Vh, np.zeros((nu_, nc)), Eh]),
        ]
    )
    Q, S, R = Lxi @ Lxi.T, Lxi @ Lv.T, Lv @ Lv.T
    z_hat, P = np.zeros(nx + nc), 10.0 * np.eye(nx + nc)
    errs = []
    for _ in range(steps):
        v = Vh @ rng.standard_normal(p.n_y)
        eta = Eh @ rng.standard_normal(nu_)
        y = p.C @ x + v
        u = c.C @ xc + c.D @ y
        meas = np.concatenate([y[:1], u + eta])
        Om = H @ P @ H.T + R
        Oi = np.linalg.pinv(Om, rcond=1e-12, hermitian=True)
        e = meas - H @ z_hat
        zf = z_hat + P @ H.T @ Oi @ e
        errs.append(float(np.sum((xc - zf[nx:]) ** 2)))
        K = (Az @ P @ H.T + S) @ Oi
        z_hat = Az @ z_hat + K @ e
        P = Az @ P @ Az.T + Q - K @ (Az @ P @ H.T + S).T
        P = 0.5 * (P + P.T)
        x = p.A @ x + p.B @ (u + eta) + Wh @ rng.standard_normal(nx)
        xc = c.A @ xc + c.B @ y + Nh @ rng.standard_normal(nc)
    sqe = np.array(errs[1000:])
    n = sqe.size // 40 * 40
    se = float(sqe[:n].reshape(40, -1).mean(axis=1).std(ddof=1) / np.sqrt(40))
    assert abs(float(sqe.mean()) - r.error_after) <= 4 * se + 0.02 * r.error_after


def test_the_paper_attacker_gives_the_paper_sdp(model_ks) -> None:
    """Against the paper's attacker the tapped formulation (correlated noise, tap model)
    and Proposition 5's SDP (module sdp) are two formulations of one problem."""
    from confaudit.maths.defence.design import design

    opts = DefenceOptions(gamma_p=1.0)
    ours = design_against(model_ks, opts, Access((0, 1)), objective=Objective.WHOLE)
    paper = design(model_ks, opts)
    assert ours.error_after == pytest.approx(paper.objective, rel=1e-5)
    assert ours.paper_error == pytest.approx(paper.objective, rel=1e-5)
