"""``confaudit robustness``: how much model knowledge the leak needs.

References: the perturbation rebuilt from its documented definition (the seeded normals
in their documented order), the independent ``[z; z^]`` recursion of :mod:`mismatch_refs`
run to convergence, the stationary table of ``check --attacker-model``, and the facts the
paper proves (a stable controller's replica never uses the plant model; an unstable
controller is confidential even to the exact attacker).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from confaudit.cli import main
from confaudit.maths import listening, robustness
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.estimators import registry
from confaudit.maths.mismatch_verdict import analyse_mismatch
from confaudit.maths.theory import TheoryOptions
from confaudit.model.records import Model
from mismatch_refs import joint_recursion

FAST = TheoryOptions(horizon=20_000)


def _no_nan(text: str) -> Any:
    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in the JSON")

    return json.loads(text, parse_constant=refuse)


def test_the_perturbation_is_the_documented_one(model_ks: Model) -> None:
    seed, draw, eps = 7, 3, 0.02
    rng = np.random.default_rng([seed, draw])
    p, c = model_ks.plant, model_ks.controller
    assert p is not None and c.C is not None and c.D is not None
    order = [p.A, p.B, p.C, c.A, c.B, c.C, c.D]
    expected = [M * (1.0 + eps * rng.standard_normal(M.shape)) for M in order]
    d = robustness.deltas(model_ks, seed, draw)
    got = robustness.perturbed(model_ks, eps, d, "all")
    assert got.plant is not None
    for want, have in zip(
        expected,
        [got.plant.A, got.plant.B, got.plant.C, *(getattr(got.controller, k) for k in "ABCD")],
        strict=True,
    ):
        assert np.array_equal(want, have)
    only_c = robustness.perturbed(model_ks, eps, d, "controller")
    assert only_c.plant is not None and np.array_equal(only_c.plant.A, p.A)
    assert np.array_equal(only_c.controller.A, got.controller.A)
    assert np.array_equal(only_c.controller.D, c.D)  # zeros stay zeros
    only_p = robustness.perturbed(model_ks, eps, d, "plant")
    assert np.array_equal(only_p.controller.A, c.A)
    assert only_p.plant is not None and np.array_equal(only_p.plant.A, got.plant.A)


def test_stationary_ratios_are_the_converged_independent_recursion(model_ks: Model) -> None:
    d = robustness.deltas(model_ks, 1, 0)
    attacker = robustness.perturbed(model_ks, 0.02, d, "all")
    cl = closed_loop(model_ks)
    got = robustness.stationary_ratios(model_ks, cl, attacker, 1e-9)
    assert cl.Sigma0 is not None
    prior = float(np.trace(cl.Sigma0[3:, 3:]))
    for kind in ("observer", "replica"):
        ref = np.trace(joint_recursion(model_ks, attacker, kind, 400)[-1]) / prior
        assert got[kind] == pytest.approx(ref, rel=1e-8)
    r = analyse_mismatch(model_ks, attacker, FAST)
    assert r.attacker is not None
    table = r.attacker.stationary
    for kind in ("kalman", "observer", "replica"):
        assert got[kind] == pytest.approx(table[kind]["xc"] / prior, rel=1e-12)
    # the time-varying kalman converges to the stationary one (its limiting gain)
    assert r.residual_ratio == pytest.approx(got["kalman"], rel=1e-8)


def test_order_statistics_keep_infinity_and_the_tolerance_rule(model_ks: Model) -> None:
    x = np.array([[1.0, np.inf, 2.0, 3.0], [np.inf, np.inf, np.inf, 1.0]])
    med = robustness.order_statistic(x, 0.5)
    assert med.tolist() == [2.0, np.inf]
    assert not np.any(np.isnan(robustness.order_statistic(x, 0.9)))
    levels = np.array([1e-3, 1e-2, 0.1, 0.3])
    ratios = np.array([[1e-6] * 3, [5e-4] * 3, [2e-3] * 3, [1e-4] * 3])  # dips again at 0.3
    sw = robustness.Sweep(
        model_ks, "all", levels, 3, 0, dict.fromkeys(robustness.estimators(), ratios), {}
    )
    assert sw.tolerance("kalman") == 1e-2  # the first failure ends it
    bad = robustness.Sweep(
        model_ks, "all", levels, 3, 0, dict.fromkeys(robustness.estimators(), ratios + 1), {}
    )
    assert bad.tolerance("kalman") is None


@pytest.fixture(scope="module")
def sweeps(model_ks: Model, model_ku: Model) -> dict[str, robustness.Sweep]:
    levels = (1e-3, 1e-2, 0.1)
    return {
        "ks-all": robustness.sweep(model_ks, "all", levels, 12, 0, FAST),
        "ks-plant": robustness.sweep(model_ks, "plant", levels, 12, 0, FAST),
        "ku-all": robustness.sweep(model_ku, "all", levels, 12, 0, FAST),
    }


def test_the_bundled_models_tolerances(sweeps: dict[str, robustness.Sweep]) -> None:
    ks = sweeps["ks-all"]
    for name in robustness.estimators():
        assert ks.tolerance(name) == 1e-2
        med = ks.median(name)
        # the error grows like eps^2: a factor of about 100 per decade
        assert 30 < med[1] / med[0] < 300
    plant = sweeps["ks-plant"]
    for name in ("observer", "replica"):
        assert plant.tolerance(name) == 0.1  # the controller rows never use the plant
        assert np.all(plant.ratios[name] < 1e-20)
    ku = sweeps["ku-all"]
    assert all(ku.tolerance(n) is None for n in robustness.estimators())
    assert ku.exact["kalman"] == pytest.approx(0.1188, abs=1e-3)
    assert ku.unbounded("replica") == [12, 12, 12]  # rho(Ac) > 1: Theorem 2


def test_listening_is_refused_below_the_minimum_and_exact_above(model_ks: Model) -> None:
    few = listening.listen(model_ks, 50, seed=0, draw=0)
    assert few.order is None and all(v == 1.0 for v in few.ratios.values())
    many = listening.listen(model_ks, 150, seed=0, draw=0)
    assert many.order == 3
    exact = listening.listen_exact(model_ks, seed=0, draw=0)
    for name in registry.names():
        assert many.ratios[name] < 1e-20 and exact[name] < 1e-20


def test_cli_json_and_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.json"
    args = ["robustness", "three-tank-KS.toml", "three-tank-KU.toml", "--draws", "4"]
    args += ["--levels", "0.1,1e-3,0.01", "--identify", "50,200", "--horizon", "20000"]
    assert main([*args, "--json", str(out), "--report", str(tmp_path / "r.md")]) == 0
    text = capsys.readouterr().out
    assert "tolerance eps*" in text and "report:" in text
    doc = _no_nan(out.read_text())
    assert doc["levels"] == [1e-3, 0.01, 0.1] and doc["identify_samples"] == [50, 200]
    ks, ku = doc["models"]
    assert ks["estimators"]["kalman"]["tolerance"] == 0.01
    assert ku["estimators"]["replica"]["median"] == [None, None, None]
    assert ks["identify"]["refused"] == [4, 0]
    assert ks["identify"]["estimators"]["replica"]["median"][0] == 1.0
    assert ks["identify"]["estimators"]["replica"]["median"][1] < 1e-20
    md = (tmp_path / "r.md").read_text()
    for k in (0, 1):
        for tag in ("levels", "identify"):
            png = tmp_path / f"r-{k}-{tag}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            assert f"]({png.name})" in md
    assert "**eps***" in md and "## three-tank, stable controller K_S" in md
    assert main([*args, "--report", str(tmp_path / "r.html")]) == 0
    capsys.readouterr()
    html = (tmp_path / "r.html").read_text()
    assert html.count("data:image/png;base64,") == 4


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--levels", "0,0.1"], "level must be in (0, 1]"),
        (["--levels", "2"], "level must be in (0, 1]"),
        (["--draws", "0"], "at least 1"),
        (["--identify", "0"], "whole numbers >= 1"),
        (["--identify", "2.5"], "whole numbers >= 1"),
        (["--seed", "-1"], ">= 0"),
        (["--report", "r.pdf"], ".md"),
    ],
)
def test_bad_options_are_exit_2(
    extra: list[str],
    message: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["robustness", "three-tank-KS.toml", *extra]) == 2
    assert message in capsys.readouterr().err


def test_a_model_without_a_plant_is_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "c.toml").write_text("sample_time = 1.0\n[controller]\nA = [[0.5]]\nB = [[1.0]]\n")
    assert main(["robustness", str(tmp_path / "c.toml"), "--draws", "1"]) == 2
    assert "plant" in capsys.readouterr().err
