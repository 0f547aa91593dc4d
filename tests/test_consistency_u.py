"""A controller-only audit whose model does not reproduce the logged ``u`` does not fit.

The log is one of the bundled K_S loop's, written without ``xc`` (so no controller
equation can be tested) and audited with controller-only models: the right one (its
replica reproduces ``u`` exactly, since ``rho(Ac) < 1`` forgets the initial state), and
one with ``Bc`` doubled, whose replica is ``2 xc`` with ``Dc = 0`` from a zero initial
state, so ``u - u^ = -u`` and the relative error is 1, computed here by hand. The
streaming and the in-memory audits must give the same JSON, and a replica whose error
outgrows the signal by ``GROWTH_FACTOR`` is diverged before it overflows.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from confaudit.audit.core import AuditOptions, analyser, audit_theory
from confaudit.cli import main
from confaudit.logs.write import write_arrays
from confaudit.maths.blockstats import GROWTH_FACTOR, Growth
from confaudit.maths.findings import ACTUATOR_REPLAY_TOL
from confaudit.maths.simulate import simulate
from confaudit.maths.theory import TheoryOptions
from confaudit.model.file import bundled_model_path, load_model, save_model
from confaudit.model.records import Controller, Model
from confaudit.workflows.audit_file import audit_file, load_audit_model

FAST = AuditOptions(theory=TheoryOptions(horizon=20_000))
N = 2000


@pytest.fixture(scope="module")
def ks_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    model = load_model(bundled_model_path("three-tank-KS"))
    run = simulate(model, N, 5)
    path = tmp_path_factory.mktemp("u") / "ks-yu.mcap"
    with open(path, "wb") as fh:
        write_arrays(fh, {"y": run.y, "u": run.u}, sample_time=0.5, model=model)
    return path, run


def _controller_only(path: Path, scale_b: float = 1.0, scale_a: float = 1.0) -> Path:
    c = load_model(bundled_model_path("three-tank-KS")).controller
    a, b = np.array(c.A) * scale_a, np.array(c.B) * scale_b
    save_model(Model(0.5, Controller(a, b, c.C, c.D), name="controller only"), path)
    return path


def _audit(
    log: Path, model: Path, tmp: Path, capsys: pytest.CaptureFixture[str]
) -> tuple[int, dict[str, Any], str]:
    out = tmp / f"{model.stem}.json"
    rc = main(["audit", str(log), "--model", str(model), "--json", str(out), "--fail-on-mismatch"])
    return rc, json.loads(out.read_text()), capsys.readouterr().out


def _same_both_ways(log: Path, model: Path) -> dict[str, Any]:
    m = load_audit_model(model)
    streamed = audit_file(log, model=m, options=FAST).to_json()
    memory = audit_file(log, model=m, options=FAST, keep_traces=True).to_json()
    assert json.dumps(streamed, sort_keys=True) == json.dumps(memory, sort_keys=True)
    return streamed


def test_the_right_controller_reproduces_u_and_fits(
    ks_log: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, _ = ks_log
    rc, doc, text = _audit(log, _controller_only(tmp_path / "right.toml"), tmp_path, capsys)
    assert rc == 0
    assert doc["model_matches_log"] is True
    rep = doc["consistency"]["actuator_replay"]
    assert rep["passed"] is True and rep["relative_error"] < 1e-9
    assert rep["threshold"] == ACTUATOR_REPLAY_TOL and rep["samples"] == N // 10
    assert all(f > 99.999 for f in rep["fit_percent"])
    assert "NOT TRUSTED" not in text and "reproduces the logged u" in text
    _same_both_ways(log, tmp_path / "right.toml")


def test_a_wrong_controller_does_not_fit_and_exits_4(
    ks_log: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, run = ks_log
    wrong = _controller_only(tmp_path / "wrong.toml", scale_b=2.0)
    rc, doc, text = _audit(log, wrong, tmp_path, capsys)
    assert rc == 4
    assert doc["model_matches_log"] is False
    assert doc["verdict"] == "leaks"  # the model's own verdict, but marked untrusted
    c = doc["consistency"]
    assert c["method"] == "actuator-replay"
    # the independent reference: with Dc = 0 and xc^(0) = 0 the replica is 2 xc, u^ = 2 u
    u = np.asarray(run.u)[N - N // 10 :]
    want = float(np.sqrt(np.sum((u - 2.0 * u) ** 2) / np.sum(u**2)))
    assert c["actuator_replay"]["relative_error"] == pytest.approx(want, rel=1e-9)
    assert c["statistic"] == c["actuator_replay"]["relative_error"]
    # and its fit in %, per channel, as identify reports it: 100 (1 - |u - 2u| / |u - mean u|)
    fits = [
        100.0 * (1.0 - np.linalg.norm(u[:, j]) / np.linalg.norm(u[:, j] - u[:, j].mean()))
        for j in range(u.shape[1])
    ]
    assert c["actuator_replay"]["fit_percent"] == pytest.approx(fits, rel=1e-9)
    (line,) = [ln for ln in text.splitlines() if ln.startswith("verdict:")]
    assert line.startswith(
        "verdict: leaks (NOT TRUSTED: the model does not reproduce the logged u: relative error 1, fit "
    )
    assert "does NOT reproduce the logged u" in text
    streamed = _same_both_ways(log, wrong)
    assert streamed["model_matches_log"] is False
    # without --fail-on-mismatch the audit still answers (exit 0)
    assert main(["audit", str(log), "--model", str(wrong)]) == 0


def test_with_the_plant_a_wrong_controller_fails_on_u_too(
    ks_log: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, _ = ks_log
    full = load_model(bundled_model_path("three-tank-KS"))
    c = full.controller
    bad = tmp_path / "full-wrong.toml"
    save_model(Model(0.5, Controller(c.A, np.array(c.B) * 2.0, c.C, c.D), plant=full.plant), bad)
    rc, doc, _ = _audit(log, bad, tmp_path, capsys)
    assert rc == 4 and doc["model_matches_log"] is False
    assert doc["consistency"]["actuator_replay"]["passed"] is False


def test_a_replica_that_outgrows_the_signal_is_diverged_before_overflow(
    ks_log: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, _ = ks_log
    # Ac scaled to rho = 2.4: the replica's error doubles and more each step, from an
    # initial error of the size of u it passes 1e6 |u| within a few tens of samples
    fast = _controller_only(tmp_path / "unstable.toml", scale_a=2.4 / 0.4167)
    rc, doc, _ = _audit(log, fast, tmp_path, capsys)
    k = doc["estimators"]["replica"]["diverged_at"]
    assert k is not None and k < 100
    rep = doc["consistency"]["actuator_replay"]
    assert rep["diverged"] is True and rep["passed"] is None  # rho(Ac) >= 1: not judged
    assert rep["fit_percent"] == [None, None]
    assert rc == 0 and doc["model_matches_log"] is None
    _same_both_ways(log, fast)


def test_growth_is_the_same_for_any_cut_of_the_rows() -> None:
    rng = np.random.default_rng(3)
    sig = np.abs(rng.standard_normal(500)) + 0.1
    err = 1e-3 * 1.05 ** np.arange(500)
    sig[40] = np.nan
    # the reference, sample by sample: the first row above 1e6 times the largest so far
    run = np.fmax.accumulate(np.where(np.isnan(sig), 0.0, sig))
    want = int(np.flatnonzero(err > GROWTH_FACTOR * run)[0])
    assert want < 500
    for cut in (1, 7, 64, 500):
        g, got = Growth(), -1
        for s in range(0, 500, cut):
            hit = g.add(err[s : s + cut], sig[s : s + cut])
            if hit >= 0 and got < 0:
                got = s + hit
        assert got == want, cut


def test_the_api_trace_says_diverged_where_the_finding_does(
    ks_log: tuple[Path, Any], tmp_path: Path
) -> None:
    log, _ = ks_log
    fast = _controller_only(tmp_path / "unstable.toml", scale_a=2.4 / 0.4167)
    res = audit_file(log, model=load_audit_model(fast), options=FAST, keep_traces=True)
    f = res.estimators["replica"]
    assert f.trace is not None and f.diverged_at is not None
    assert f.trace.diverged_at == f.diverged_at


@pytest.mark.parametrize("scale_a", [1.0, 2.4 / 0.4167])
@pytest.mark.parametrize("block", [1, 37, 500])
def test_the_replay_and_divergence_do_not_depend_on_the_blocks(
    ks_log: tuple[Path, Any], tmp_path: Path, block: int, scale_a: float
) -> None:
    _, run = ks_log
    model, _ = load_audit_model(_controller_only(tmp_path / "c.toml", scale_b=2.0, scale_a=scale_a))
    th = audit_theory(model, FAST.theory)
    y, u = np.asarray(run.y), np.asarray(run.u)

    def fed(size: int) -> tuple[Any, Any]:
        an = analyser(model, th, FAST, samples=N, has_xc=False, has_u=True)
        for s in range(0, N, size):
            an.add(y[s : s + size], None, u[s : s + size])
        res = an.finish()
        return res.consistency.to_json(), res.estimators["replica"].diverged_at

    assert fed(block) == fed(N)


@pytest.fixture(scope="module")
def ks_xc_log(ks_log: tuple[Path, Any]) -> Path:
    """The same run with the controller state logged as well."""
    log, run = ks_log
    path = log.with_name("ks-yxcu.mcap")
    model = load_model(bundled_model_path("three-tank-KS"))
    with open(path, "wb") as fh:
        write_arrays(fh, {"y": run.y, "xc": run.xc, "u": run.u}, sample_time=0.5, model=model)
    return path


def test_with_xc_logged_a_wrong_output_equation_fails_on_u(
    ks_log: tuple[Path, Any], ks_xc_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The controller equation tests xc's update only: with Cc doubled it holds, and the
    replica's replay of u, 2 Cc x^c against Cc xc (Dc = 0), is what finds the model wrong."""
    _, run = ks_log
    c = load_model(bundled_model_path("three-tank-KS")).controller
    right = tmp_path / "right-xc.toml"
    save_model(Model(0.5, Controller(c.A, c.B, c.C, c.D), name="controller only"), right)
    rc, doc, _ = _audit(ks_xc_log, right, tmp_path, capsys)
    assert rc == 0 and doc["model_matches_log"] is True
    assert doc["consistency"]["method"] == "controller-equation"
    rep = doc["consistency"]["actuator_replay"]
    assert rep["passed"] is True and rep["relative_error"] < 1e-9
    wrong = tmp_path / "wrong-c.toml"
    save_model(Model(0.5, Controller(c.A, c.B, np.array(c.C) * 2.0, c.D), name="c doubled"), wrong)
    rc, doc, text = _audit(ks_xc_log, wrong, tmp_path, capsys)
    assert rc == 4 and doc["model_matches_log"] is False
    con = doc["consistency"]
    assert con["method"] == "controller-equation" and con["statistic"] < 1e-9
    # the reference: the replica forgot its initial error, so u^ = 2 u over the tail
    u = np.asarray(run.u)[N - N // 10 :]
    want = float(np.sqrt(np.sum((u - 2.0 * u) ** 2) / np.sum(u**2)))
    assert con["actuator_replay"]["relative_error"] == pytest.approx(want, rel=1e-6)
    assert "NOT TRUSTED: the model does not reproduce the logged u" in text
    # the replica's state error is still measured against the logged xc
    assert doc["estimators"]["replica"]["final_error_rms"] < 1e-9
    _same_both_ways(ks_xc_log, wrong)


def test_an_attacker_model_audit_tests_the_truth_on_u(
    ks_log: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With ``--attacker-model`` the consistency test is the true model's: its replica's
    replay of u is part of it, as in a plain audit (the same figures)."""
    log, _ = ks_log
    full = load_model(bundled_model_path("three-tank-KS"))
    c = full.controller
    bad = tmp_path / "truth-wrong.toml"
    save_model(Model(0.5, Controller(c.A, np.array(c.B) * 2.0, c.C, c.D), plant=full.plant), bad)
    right = tmp_path / "truth-right.toml"
    save_model(full, right)
    for truth, passed in ((right, True), (bad, False)):
        out = tmp_path / f"att-{truth.stem}.json"
        args = ["audit", str(log), "--model", str(truth), "--attacker-model", "three-tank-KS"]
        rc = main([*args, "--json", str(out), "--fail-on-mismatch", "--horizon", "20000"])
        doc = json.loads(out.read_text())
        rep = doc["consistency"]["actuator_replay"]
        assert rep is not None and rep["passed"] is passed
        assert (rc == 4) is not passed
        if not passed:
            assert doc["model_matches_log"] is False
        plain = tmp_path / f"plain-{truth.stem}.json"
        main(["audit", str(log), "--model", str(truth), "--json", str(plain), "--horizon", "20000"])
        assert rep == json.loads(plain.read_text())["consistency"]["actuator_replay"]
    capsys.readouterr()
