"""``confaudit exposure``: every tap set, the minimal leaking and protect sets, outputs.

The minimal sets are held to a brute force over all subsets written here; the report's
heat maps are decoded PNGs whose grid is the JSON's rows.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from attacker_refs import closed_loop_stable, random_model
from confaudit.cli import main
from confaudit.errors import ModelError
from confaudit.maths.access import Estimate
from confaudit.maths.exposure import MAX_CHANNELS, exposure
from confaudit.model.file import bundled_model_path, load_model, save_model
from confaudit.model.records import Controller, Model, Plant
from confaudit.outputs.exposure_plot import exposure_grid
from confaudit.outputs.exposure_text import protect_sentence


def _all_sets(p: int, m: int):
    chans = [("s", i) for i in range(p)] + [("a", j) for j in range(m)]
    for k in range(len(chans) + 1):
        for c in itertools.combinations(chans, k):
            yield frozenset(c)


def _key(fs) -> tuple[tuple[int, ...], tuple[int, ...]]:
    return (
        tuple(sorted(i for t, i in fs if t == "s")),
        tuple(sorted(i for t, i in fs if t == "a")),
    )


def _brute(exp):
    """Minimal leaking and protect sets from the rows, by definition (all subsets)."""
    p, m = exp.n_sensors, exp.n_actuators
    leaks = {
        frozenset([("s", i) for i in r.sensors] + [("a", j) for j in r.actuators]): r.leaks
        for r in exp.rows
    }
    full = frozenset([("s", i) for i in range(p)] + [("a", j) for j in range(m)])
    leaking = [s for s, v in leaks.items() if v]
    minimal = {_key(s) for s in leaking if not any(t < s for t in leaking)}
    enough = [P for P in _all_sets(p, m) if not leaks[full - P]]
    protect = {_key(P) for P in enough if not any(Q < P for Q in enough)} if leaking else set()
    return minimal, protect


@pytest.mark.parametrize("which", ["KS", "KU", "KI"])
@pytest.mark.parametrize("estimate", list(Estimate))
def test_minimal_sets_by_brute_force(which, estimate) -> None:
    model = load_model(bundled_model_path(f"three-tank-{which}.toml"))
    exp = exposure(model, estimate, lag=10, workers=1)
    assert len(exp.rows) == 16
    minimal, protect = _brute(exp)
    assert set(exp.minimal_leaking) == minimal
    assert set(exp.minimal_protect) == protect
    assert exp.monotonicity_violations == 0


def test_random_loops_are_monotone_and_consistent() -> None:
    seeds = [
        s
        for s in range(40)
        if closed_loop_stable(random_model(s, feedthrough=s % 2 == 0, defended=s % 3 == 0))
    ][:6]
    for s in seeds:
        model = random_model(s, feedthrough=s % 2 == 0, defended=s % 3 == 0)
        for est in Estimate:
            exp = exposure(model, est, lag=3, workers=2)
            assert exp.monotonicity_violations == 0, (s, est)
            minimal, protect = _brute(exp)
            assert set(exp.minimal_leaking) == minimal and set(exp.minimal_protect) == protect


def test_cli_json_and_reports(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ku.json"
    md, html = tmp_path / "ku.md", tmp_path / "ku.html"
    args = ["exposure", "three-tank-KU.toml", "--estimate", "predictor", "--estimate", "filter"]
    assert main([*args, "--json", str(out), "--report", str(md)]) == 0
    text = capsys.readouterr().out
    assert "minimal leaking tap sets" in text and "protect" in text
    doc = json.loads(out.read_text())
    assert doc["access"] == {"estimate": "predictor", "lag": None}
    assert [a["access"]["estimate"] for a in doc["attackers"]] == ["predictor", "filter"]
    assert len(doc["rows"]) == 16
    assert set(doc["rows"][0]) >= {
        "sensors",
        "actuators",
        "verdict",
        "attacker_error_trace",
        "prior_trace",
        "leak_time",
    }
    # K_U for the predictor: either actuator plus every sensor leaks
    assert doc["minimal_leaking"] == [
        {"sensors": [0, 1], "actuators": [0]},
        {"sensors": [0, 1], "actuators": [1]},
    ]
    assert {"sensors": [0], "actuators": []} in doc["minimal_protect"]
    report = md.read_text()
    for est in ("predictor", "filter"):
        png = tmp_path / f"ku-{est}.png"
        assert f"]({png.name})" in report
        img = matplotlib.image.imread(png)
        assert img.ndim == 3 and img.shape[0] > 100
    assert main([*args, "--report", str(html)]) == 0
    page = html.read_text()
    assert page.count("data:image/png;base64,") == 2
    assert "Minimal sets to protect" in page


def test_heat_map_grid_is_the_rows(model_ku) -> None:
    exp = exposure(model_ku, Estimate.FILTER, workers=1)
    ratio, leaks, ylab, xlab = exposure_grid(exp)
    assert ratio.shape == (4, 4) and ylab[0] == "—" and xlab[-1] == "u0,u1"
    r = exp.row((1,), (0, 1))
    assert ratio[2, 3] == pytest.approx(r.residual_ratio)
    assert leaks.sum() == sum(row.leaks for row in exp.rows)


def test_names_of_channels(tmp_path: Path, model_ks) -> None:
    p = model_ks.plant
    named = Model(
        model_ks.sample_time,
        model_ks.controller,
        Plant(p.A, p.B, p.C, p.Sigma_w, p.Sigma_v, ("level2", "level3"), ("pump1", "pump3")),
        "named K_S",
    )
    path = tmp_path / "named.toml"
    save_model(named, path)
    assert load_model(path).plant.outputs == ("level2", "level3")
    exp = exposure(
        load_model(path), Estimate.PREDICTOR, workers=1, sensor_names=("level2", "level3")
    )
    assert "{level2}" in protect_sentence(exp)
    # the names reach the attacker options
    from confaudit.maths.access import AccessRequest

    access = AccessRequest("level3", "pump1").resolve(load_model(path))
    assert access.sensors == (1,) and access.actuators == (0,)
    with pytest.raises(ModelError, match="no channel 'level9'"):
        AccessRequest("level9").resolve(load_model(path))


def test_too_many_channels_is_refused(tmp_path: Path, capsys) -> None:
    n_y, n_u = 9, 8
    assert n_y + n_u > MAX_CHANNELS
    rng = np.random.default_rng(0)
    A = 0.5 * np.eye(4)
    plant = Plant(
        A, rng.standard_normal((4, n_u)), rng.standard_normal((n_y, 4)), np.eye(4), np.eye(n_y)
    )
    ctrl = Controller(0.1 * np.eye(2), np.zeros((2, n_y)), np.zeros((n_u, 2)), np.zeros((n_u, n_y)))
    path = tmp_path / "wide.toml"
    save_model(Model(1.0, ctrl, plant, "wide"), path)
    assert main(["exposure", str(path), "--search", "enumeration"]) == 2
    err = capsys.readouterr().err
    assert "2^17 = 131,072 tap sets" in err and "16 channels" in err
    assert "the lattice search takes more (use --search)" in err
