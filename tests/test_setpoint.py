"""A setpoint known to the attacker or not: the error of both attackers against one
Gaussian conditioning on the stacked data (no Riccati recursion, no decorrelation)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg

from confaudit.cli import main
from confaudit.maths.reference import hold_last, judge_setpoint
from confaudit.maths.theory import TheoryOptions, Verdict, analyse
from confaudit.model.file import loads_model
from readlog_fixtures import write_log

PID_LOOP = """name = "PID tracking a setpoint"
sample_time = 0.1
[plant]
A = [[0.9]]
B = [[0.1]]
C = [[1.0]]
Sigma_w = [[0.01]]
Sigma_v = [[0.01]]
[pid]
Kp = 2.0
Ki = 0.5
Kd = 0.1
Tf = 0.2
discretisation = "tustin"
[reference]
"""
WALK = "Sigma = 0.01\nSigma0 = 1.0\n"
STATIONARY = "A = 0.95\nSigma = 0.02\n"


def _conditioned_errors(model, n: int, stationary_r: bool) -> tuple[float, float]:
    """``tr Cov(xc(n) | y(0..n-1))`` and ``tr Cov(xc(n) | y(0..n-1), r(0..n-1))`` from the
    joint Gaussian of the loop's primitives, stacked over ``n`` steps."""
    p, c, ref = model.plant, model.controller, model.reference
    A, B, C, Sw, Sv = p.A, p.B, p.C, p.Sigma_w, p.Sigma_v
    Ac, Bc, Cc, Dc = c.A, c.B, c.C, c.D
    Er, Fr, Ar = ref.E, ref.F, ref.A
    nx, nc, nr, ny = A.shape[0], Ac.shape[0], Ar.shape[0], C.shape[0]
    # the loop as it runs: x+ = A x + B u + w, u = Cc xc + Dc y + Fr r, y = C x + v,
    # xc+ = Ac xc + Bc y + Er r, r+ = Ar r + q
    F = np.block(
        [
            [A + B @ Dc @ C, B @ Cc, B @ Fr],
            [Bc @ C, Ac, Er],
            [np.zeros((nr, nx + nc)), Ar],
        ]
    )
    na = nx + nc + nr
    Gw = np.vstack([np.eye(nx), np.zeros((nc + nr, nx))])
    Gv = np.vstack([B @ Dc, Bc, np.zeros((nr, ny))])
    Gq = np.vstack([np.zeros((nx + nc, nr)), np.eye(nr)])
    H = np.hstack([C, np.zeros((ny, nc + nr))])
    # the prior of [x; xc; r] at k = 0
    Fz = F[: nx + nc, : nx + nc]
    Qz = Gw[: nx + nc] @ Sw @ Gw[: nx + nc].T + Gv[: nx + nc] @ Sv @ Gv[: nx + nc].T
    # settled at r(0): z(0) solves z = Fz z + Gr r(0), plus the loop's stationary spread;
    # r(0) has the stated Sigma0, or r's stationary covariance
    S0r = ref.Sigma0 if not stationary_r else scipy.linalg.solve_discrete_lyapunov(Ar, ref.Sigma)
    Gr = F[: nx + nc, nx + nc :]
    M = np.linalg.solve(np.eye(nx + nc) - Fz, Gr)
    T = np.block([[np.eye(nx + nc), M], [np.zeros((nr, nx + nc)), np.eye(nr)]])
    S0 = scipy.linalg.solve_discrete_lyapunov(Fz, Qz)
    P0 = T @ scipy.linalg.block_diag(S0, S0r) @ T.T
    # primitives: s(0), then w(k), v(k), q(k) for k < n
    dims = [na] + [nx, ny, nr] * n
    cov = scipy.linalg.block_diag(P0, *([Sw, Sv, ref.Sigma] * n))
    total = sum(dims)
    offsets = np.cumsum([0, *dims])
    s = np.zeros((na, total))
    s[:, :na] = np.eye(na)
    ys, rs = [], []
    for k in range(n):
        w_at, v_at, q_at = (offsets[1 + 3 * k + i] for i in range(3))
        y = H @ s
        y[:, v_at : v_at + ny] += np.eye(ny)
        ys.append(y)
        rs.append(s[nx + nc :].copy())
        nxt = F @ s
        nxt[:, w_at : w_at + nx] += Gw
        nxt[:, v_at : v_at + ny] += Gv
        nxt[:, q_at : q_at + nr] += Gq
        s = nxt
    target = s[nx : nx + nc]

    def conditioned(data: np.ndarray) -> float:
        Sxx = target @ cov @ target.T
        Sxy = target @ cov @ data.T
        Syy = data @ cov @ data.T
        return float(np.trace(Sxx - Sxy @ np.linalg.solve(Syy, Sxy.T)))

    Y = np.vstack(ys)
    return conditioned(Y), conditioned(np.vstack([Y, *rs]))


@pytest.mark.parametrize("stationary", [False, True])
def test_setpoint_known_vs_unknown_against_gaussian_conditioning(stationary) -> None:
    model = loads_model(PID_LOOP + (STATIONARY if stationary else WALK))
    opt = TheoryOptions(horizon=200, backend="numpy")
    known = analyse(model, opt)
    both = judge_setpoint(model, known, opt)
    assert both.unknown is not None and both.known is known
    for n in (1, 5, 25):
        unknown_err, known_err = _conditioned_errors(model, n, stationary)
        assert known.sequence.trace_c[n] == pytest.approx(known_err, rel=1e-7)
        assert both.unknown.sequence.trace_c[n] == pytest.approx(unknown_err, rel=1e-7)
        # not knowing r costs the attacker: by a factor, not by rounding
        assert unknown_err > 2.0 * known_err
    # an integrator: the attacker that knows r leaks slowly (Proposition 3); the one that
    # does not is left with an error of the size of the setpoint's own uncertainty
    assert known.verdict is Verdict.LEAKS_SLOWLY
    assert both.unknown.verdict in (Verdict.PARTIAL, Verdict.CONFIDENTIAL)
    assert both.unknown.attacker_error_trace > 1e-3
    assert both.hides is True


def test_unknown_setpoint_not_judged_without_its_model_or_plant() -> None:
    opt = TheoryOptions(horizon=100, backend="numpy")
    no_model = loads_model(PID_LOOP)
    both = judge_setpoint(no_model, analyse(no_model, opt), opt)
    assert both.unknown is None and "reference.Sigma" in both.why_not
    only = loads_model(
        PID_LOOP.split("[plant]")[0]
        + "[pid]"
        + PID_LOOP.split("[pid]")[1].split("[reference]")[0]
        + "[reference]\n"
        + WALK
    )
    assert only.plant is None
    both = judge_setpoint(only, analyse(only, opt), opt)
    assert both.unknown is None and "plant" in both.why_not
    assert both.known.verdict is Verdict.LEAKS_SLOWLY


def test_check_prints_both_setpoint_verdicts(tmp_path, capsys) -> None:
    path = tmp_path / "pid.toml"
    path.write_text(PID_LOOP + WALK)
    argv = ["check", str(path), "--horizon", "2000"]
    assert main([*argv, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    ref = doc["reference"]
    assert doc["verdict"] == ref["known"]["verdict"] == "leaks-slowly"
    assert ref["unknown"]["verdict"] in ("partial", "confidential")
    assert ref["unknown_hides"] is True and ref["random_walk"] is True
    assert ref["unknown"]["attacker_error_trace"] > 0
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "setpoint known to the attacker" in out
    assert "setpoint unknown to the attacker" in out


def _simulate(model, r: np.ndarray, z0: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """The loop driven by the setpoint ``r``, from ``z0 = [x; xc]``, written out here."""
    p, c, ref = model.plant, model.controller, model.reference
    rng = np.random.default_rng(seed)
    n = r.shape[0]
    x, xc = z0[: p.n_x].copy(), z0[p.n_x :].copy()
    out: dict[str, list[np.ndarray]] = {"/plant/y": [], "/plant/u": [], "/controller/xc": []}
    w = rng.multivariate_normal(np.zeros(p.n_x), p.Sigma_w, n)
    v = rng.multivariate_normal(np.zeros(p.n_y), p.Sigma_v, n)
    for k in range(n):
        y = p.C @ x + v[k]
        u = c.C @ xc + c.D @ y + ref.F @ r[k]
        out["/plant/y"].append(y)
        out["/plant/u"].append(u)
        out["/controller/xc"].append(xc.copy())
        x, xc = p.A @ x + p.B @ u + w[k], c.A @ xc + c.B @ y + ref.E @ r[k]
    return {t: np.array(vals) for t, vals in out.items()}


def test_audit_with_a_logged_setpoint_is_the_audit_of_the_loop_without_it(tmp_path) -> None:
    """The loop is linear: auditing the log of a setpoint-tracking loop with --reference
    gives the errors of the same loop, same noise, without the setpoint (its state
    started where the setpoint's settled part leaves it)."""
    model = loads_model(PID_LOOP + WALK)
    (tmp_path / "pid.toml").write_text(PID_LOOP + WALK)
    n = 600
    rng = np.random.default_rng(3)
    r = 20.0 + np.cumsum(rng.normal(0, 0.1, n))[:, None]  # a random-walk setpoint
    r[1::7] = r[0:-1:7]  # that does not change at every sample, and is not sent then
    p, c = model.plant, model.controller
    Az = np.block([[p.A + p.B @ c.D @ p.C, p.B @ c.C], [c.B @ p.C, c.A]])
    Gr = np.vstack([p.B @ model.reference.F, model.reference.E])
    settled = np.linalg.solve(np.eye(Az.shape[0]) - Az, Gr @ r[0])
    z0 = settled + np.array([0.3, -0.2, 0.1])
    tracked = _simulate(model, r, z0, seed=11)
    free = _simulate(model, np.zeros_like(r), z0 - settled, seed=11)
    published = r.copy()
    published[1::7] = np.nan  # held by the audit
    write_log(
        tmp_path / "tracked.mcap", {**tracked, "/setpoint": published}, ts=0.1, attach_model=False
    )
    write_log(tmp_path / "free.mcap", free, ts=0.1, attach_model=False)
    fast = ["--horizon", "2000", "--model", str(tmp_path / "pid.toml")]
    docs = {}
    for name, extra in (("tracked", ["--reference", "/setpoint"]), ("free", []), ("blind", [])):
        log = tmp_path / f"{'free' if name == 'free' else 'tracked'}.mcap"
        out = tmp_path / f"{name}.json"
        assert main(["audit", str(log), "--json", str(out), *fast, *extra]) == 0
        docs[name] = json.loads(out.read_text())
    tracked_doc, free_doc, blind = docs["tracked"], docs["free"], docs["blind"]
    ref = tracked_doc["reference"]
    assert ref["source"] == "/setpoint"
    assert ref["held_samples"] == len(range(1, n, 7))
    assert ref["known"]["verdict"] == tracked_doc["verdict"] == "leaks-slowly"
    assert ref["unknown"]["verdict"] in ("partial", "confidential")
    assert "reference" not in free_doc
    for name, est in free_doc["estimators"].items():
        got = tracked_doc["estimators"][name]
        for key in ("final_error_rms", "final_actuator_error_rms"):
            if est.get(key) is not None:
                assert got[key] == pytest.approx(est[key], rel=1e-6, abs=1e-9), (name, key)
    assert tracked_doc["model_matches_log"] == free_doc["model_matches_log"]
    # an attacker blind to the logged setpoint replays a model that does not fit the log
    assert blind["estimators"]["replica"]["final_error_rms"] > 10 * max(
        free_doc["estimators"]["replica"]["final_error_rms"], 1e-6
    )


def test_audit_reference_needs_a_reference_table(tmp_path, capsys) -> None:
    model_text = PID_LOOP.split("[reference]")[0]
    (tmp_path / "pid.toml").write_text(model_text)
    model = loads_model(model_text)
    data = {
        "/plant/y": np.zeros((20, 1)),
        "/plant/u": np.zeros((20, 1)),
        "/controller/xc": np.zeros((20, model.controller.n_c)),
        "/setpoint": np.ones((20, 1)),
    }
    write_log(tmp_path / "log.mcap", data, ts=0.1, attach_model=False)
    args = ["audit", str(tmp_path / "log.mcap"), "--model", str(tmp_path / "pid.toml")]
    assert main([*args, "--reference", "/setpoint"]) == 2
    err = capsys.readouterr().err
    assert "[reference]" in err and len(err.strip().splitlines()) == 1


def test_hold_last_fills_a_sparse_setpoint() -> None:
    r = np.array([[np.nan], [1.0], [np.nan], [np.nan], [2.0], [np.nan]])
    held, filled = hold_last(r)
    np.testing.assert_array_equal(held[:, 0], [1.0, 1.0, 1.0, 1.0, 2.0, 2.0])
    assert filled == 4


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ("Sigma = 0.01\n", "reference.Sigma0"),  # a random walk has no stationary spread
        ("Sigma0 = 1.0\n", "reference.Sigma0"),  # a spread without a model
        ("A = 1.2\nSigma = 0.01\nSigma0 = [[1, 0], [0, 1]]\n", "reference.Sigma0"),
        ("Sigma = -1\nSigma0 = 1\n", "reference.Sigma"),
        ("Sigmaa = 1\n", "reference.Sigmaa"),
    ],
)
def test_malformed_reference_is_one_message_naming_the_key(table, key) -> None:
    from confaudit.errors import ModelError

    with pytest.raises(ModelError) as info:
        loads_model(PID_LOOP + table)
    assert str(info.value).startswith(key), str(info.value)


def test_explicit_controller_with_reference_gains() -> None:
    """Without [pid], Er and Fr are the table's; the stable Ar needs no Sigma0."""
    text = (
        "sample_time = 0.1\n[controller]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\nD = [[0.0]]\n"
        "[reference]\nE = [[2.0, 0.0]]\nF = [[0.0, 1.0]]\nA = [[0.9, 0], [0, 0.5]]\n"
        "Sigma = [[0.1, 0], [0, 0.1]]\n"
    )
    m = loads_model(text)
    assert m.reference.n_r == 2 and m.reference.stationary
    with pytest.raises(Exception, match=r"^reference.E: has 1 rows but the controller has 2"):
        loads_model(
            text.replace(
                "A = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]",
                "A = [[0.5, 0], [0, 0.5]]\nB = [[1.0], [1.0]]\nC = [[1.0, 0]]",
            )
        )


def test_unknown_setpoint_judged_for_the_paper_attacker_only() -> None:
    model = loads_model(PID_LOOP + WALK)
    opt = TheoryOptions(horizon=100, backend="numpy")
    both = judge_setpoint(model, analyse(model, opt), opt, paper_attacker=False)
    assert both.unknown is None and "paper's" in both.why_not and both.hides is None
