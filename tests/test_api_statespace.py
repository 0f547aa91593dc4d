"""``Model.from_statespace``: python-control ``StateSpace`` objects (the ``control`` extra),
scipy's, and plain arrays give the models of the bundled files, and the same verdicts.

The references are independent of confaudit's own ZOH and observer-based form: the plant is
discretised by scipy's ``signal.cont2discrete`` and the controller ``Ac = A - B K - L C``,
``Bc = L``, ``Cc = -K`` is built here from the ``K`` and ``L`` printed in the bundled TOML.
"""

from __future__ import annotations

import importlib
import os
import sys
import tomllib

import numpy as np
import pytest
import scipy.signal

import confaudit
from confaudit.errors import MissingDependencyError, ModelError
from confaudit.model.file import bundled_model_path, same_model

#: The ``control`` extra: `make` installs it, so CI must have it; elsewhere it may be missing.
control = (
    importlib.import_module("control") if os.environ.get("CI") else pytest.importorskip("control")
)

#: The continuous three-tank plant of the paper's Section 5.
A_CONT = np.array([[-2.0, 2.0, 0.0], [2.0, -4.0, 2.0], [0.0, 2.0, -3.0]])
B_CONT = np.array([[0.5, 0.0], [0.0, 0.0], [0.0, 0.5]])
C = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
TS = 0.5
NOISE = {"Sigma_w": np.eye(3), "Sigma_v": 0.1 * np.eye(2)}
H = 20_000
WHICH = ["KS", "KU", "KI"]


def _gains(which: str) -> tuple[np.ndarray, np.ndarray]:
    doc = tomllib.loads(bundled_model_path(f"three-tank-{which}.toml").read_text())
    return np.array(doc["controller"]["K"]), np.array(doc["controller"]["L"])


def _reference_controller(which: str):
    """The bundled controller as a discrete python-control system, built independently."""
    K, L = _gains(which)
    Ad, Bd, *_ = scipy.signal.cont2discrete((A_CONT, B_CONT, C, np.zeros((2, 2))), TS, "zoh")
    return control.ss(Ad - Bd @ K - L @ C, L, -K, np.zeros((2, 2)), TS)


def _same_verdict(a, b) -> None:
    ja, jb = a.to_json(), b.to_json()
    for key in ("verdict", "perfectly_estimable", "convergence", "leak_time", "assumptions"):
        assert ja[key] == jb[key], key
    for key in ("attacker_error_trace", "prior_trace", "controller_spectral_radius"):
        assert ja[key] == pytest.approx(jb[key], rel=1e-9, abs=1e-15), key


@pytest.mark.parametrize("which", WHICH)
def test_a_continuous_plant_and_its_controller_give_the_bundled_verdict(which) -> None:
    plant = control.ss(A_CONT, B_CONT, C, 0)  # dt = 0: continuous, discretised by ZOH
    model = confaudit.Model.from_statespace(
        plant, _reference_controller(which), sample_time=TS, **NOISE
    )
    bundled = confaudit.load_model(f"three-tank-{which}")
    assert model.sample_time == TS
    np.testing.assert_allclose(model.plant.A, bundled.plant.A, rtol=0, atol=1e-14)
    np.testing.assert_allclose(model.plant.B, bundled.plant.B, rtol=0, atol=1e-14)
    np.testing.assert_allclose(model.controller.A, bundled.controller.A, rtol=0, atol=1e-13)
    _same_verdict(confaudit.check(model, horizon=H), confaudit.check(bundled, horizon=H))


@pytest.mark.parametrize("which", WHICH)
def test_to_statespace_and_back_is_the_bundled_model_bit_for_bit(which) -> None:
    bundled = confaudit.load_model(f"three-tank-{which}")
    plant, controller = bundled.to_statespace()
    assert isinstance(plant, control.StateSpace) and plant.dt == TS
    assert controller.dt == TS and np.all(plant.D == 0)
    back = confaudit.Model.from_statespace(plant, controller, name=bundled.name, **NOISE)
    assert same_model(back, bundled)
    assert (
        confaudit.check(back, horizon=H).to_json() == confaudit.check(bundled, horizon=H).to_json()
    )


def test_the_continuous_plant_is_discretised_as_a_model_file_does() -> None:
    """``dt = 0`` and ``continuous = true`` in a file are one ZOH: the very same bits."""
    bundled = confaudit.load_model("three-tank-KS")
    c = bundled.controller
    model = confaudit.Model.from_statespace(
        control.ss(A_CONT, B_CONT, C, 0),
        control.ss(c.A, c.B, c.C, c.D, True),  # discrete, period left open
        sample_time=TS,
        name=bundled.name,
        **NOISE,
    )
    assert same_model(model, bundled)


def test_a_discrete_plant_states_the_sample_time() -> None:
    plant = control.c2d(control.ss(A_CONT, B_CONT, C, 0), TS, "zoh")
    model = confaudit.Model.from_statespace(plant, _reference_controller("KU"), **NOISE)
    assert model.sample_time == TS
    _same_verdict(confaudit.check(model, horizon=H), confaudit.check("three-tank-KU", horizon=H))


def test_plain_arrays() -> None:
    bundled = confaudit.load_model("three-tank-KI")
    p, c = bundled.plant, bundled.controller
    discrete = confaudit.Model.from_statespace(
        (p.A, p.B, p.C), (c.A, c.B, c.C, c.D), sample_time=TS, name=bundled.name, **NOISE
    )
    assert same_model(discrete, bundled)
    continuous = confaudit.Model.from_statespace(
        (A_CONT, B_CONT, C, 0, 0), (c.A, c.B, c.C, c.D, TS), name=bundled.name, **NOISE
    )
    assert same_model(continuous, bundled)
    nested = confaudit.Model.from_statespace(
        (A_CONT.tolist(), B_CONT.tolist(), C.tolist(), np.zeros((2, 2)), 0),
        [c.A.tolist(), c.B.tolist(), c.C.tolist(), c.D.tolist()],
        sample_time=TS,
        name=bundled.name,
        **NOISE,
    )
    assert same_model(nested, bundled)


def test_scipy_state_space_objects() -> None:
    bundled = confaudit.load_model("three-tank-KS")
    c = bundled.controller
    plant = scipy.signal.StateSpace(A_CONT, B_CONT, C, np.zeros((2, 2)))  # lti: continuous
    controller = scipy.signal.StateSpace(c.A, c.B, c.C, c.D, dt=TS)
    model = confaudit.Model.from_statespace(plant, controller, name=bundled.name, **NOISE)
    assert same_model(model, bundled)


def test_a_controller_alone_and_one_without_actuator_map() -> None:
    c = confaudit.load_model("three-tank-KS").controller
    alone = confaudit.Model.from_statespace(None, control.ss(c.A, c.B, c.C, c.D, TS))
    assert not alone.has_plant and alone.controller.has_actuator_map
    blind = confaudit.Model.from_statespace(None, (c.A, c.B), sample_time=TS)
    assert not blind.controller.has_actuator_map
    result = confaudit.check(blind, horizon=H)
    assert result.verdict == "leaks"  # the replica of a stable controller (no plant needed)
    with pytest.raises(ModelError, match="no actuator map"):
        blind.to_statespace()


def test_noise_and_operating_point_go_to_the_controller() -> None:
    c = _reference_controller("KS")
    model = confaudit.Model.from_statespace(
        control.ss(A_CONT, B_CONT, C, 0),
        c,
        Sigma_nu=0.5 * np.eye(3),
        y_offset=[1.0, 2.0],
        **NOISE,
    )
    assert model.controller.defended
    assert model.controller.y_offset.tolist() == [1.0, 2.0]
    assert confaudit.check(model, horizon=H).verdict != "leaks"  # Proposition 4


def test_refusals_name_what_is_wrong() -> None:
    plant = control.ss(A_CONT, B_CONT, C, 0)
    ctrl = _reference_controller("KS")
    Ac, Bc, Cc, Dc = ctrl.A, ctrl.B, ctrl.C, ctrl.D
    cases = [
        # a plant with feedthrough is not the plant of eq. (1)
        ((control.ss(A_CONT, B_CONT, C, 0.1 * np.ones((2, 2))), ctrl, {}), "plant.D: must be zero"),
        # two sample periods
        ((control.c2d(plant, 0.25), ctrl, {}), "disagrees"),
        ((plant, ctrl, {"sample_time": 0.4}), "controller.dt: 0.5 disagrees with sample_time"),
        # none at all
        ((plant, (Ac, Bc, Cc, Dc), {}), "sample_time: needed"),
        # how to discretise a controller is its designer's choice
        ((plant, control.ss(Ac, Bc, Cc, Dc), {"sample_time": TS}), "c2d"),
        # dimensions
        ((plant, (Ac, np.ones((3, 3)), Cc, np.zeros((2, 3)), TS), {}), "controller.B: has 3"),
        ((plant, (Ac, Bc, np.ones((3, 3)), np.zeros((3, 2)), TS), {}), "controller.C"),
        (((A_CONT, B_CONT, np.ones((2, 2)), 0, 0), ctrl, {}), "plant.C"),
        (((A_CONT, B_CONT, C, np.zeros((3, 3)), 0), ctrl, {}), "plant.D"),
        # not state-space systems
        ((control.tf([1], [1, 1]), ctrl, {"sample_time": TS}), "transfer function"),
        (((A_CONT, B_CONT), ctrl, {}), "a tuple of 2 items"),
        ((plant, ctrl, {"Sigma_w": None}), "plant.Sigma_w: missing"),
        ((plant, control.ss(Ac, Bc, Cc, Dc, None), {}), "dt=None"),
        ((None, ctrl, {"Sigma_w": np.eye(3)}), "there is no plant"),
        ((plant, ctrl, {"Sigma_v": -np.eye(2)}), "plant.Sigma_v"),
    ]
    for (p, c, extra), message in cases:
        kwargs = {**NOISE, **extra} if p is not None else extra
        with pytest.raises(ModelError, match=message):
            confaudit.Model.from_statespace(p, c, **kwargs)


def test_without_python_control_the_conversion_back_says_what_to_install(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "control", None)  # `import control` now fails
    with pytest.raises(MissingDependencyError, match=r"confaudit\[control\]"):
        confaudit.load_model("three-tank-KS").to_statespace()
    # reading needs no python-control: arrays still work
    c = confaudit.load_model("three-tank-KS").controller
    assert confaudit.Model.from_statespace(None, (c.A, c.B), sample_time=TS).sample_time == TS
