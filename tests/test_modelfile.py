"""Model files: parsing, validation messages naming the key, canonical round trip."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit.errors import ModelError
from confaudit.model.file import (
    bundled_model_path,
    dumps_model,
    load_model,
    loads_model,
    resolve_model_path,
    same_model,
    save_model,
)

PLANT = """
[plant]
A = [[0.9, 0.1], [0.0, 0.8]]
B = [[0.0], [1.0]]
C = [[1.0, 0.0]]
Sigma_w = [[0.1, 0.0], [0.0, 0.1]]
Sigma_v = [[0.01]]
"""
CONTROLLER = """
[controller]
A = [[0.5]]
B = [[0.2]]
C = [[-1.0]]
D = [[0.0]]
"""
GOOD = "sample_time = 0.1\n" + PLANT + CONTROLLER


def test_good_file_parses() -> None:
    m = loads_model(GOOD)
    assert m.sample_time == 0.1
    assert m.plant is not None
    assert m.plant.A.shape == (2, 2)
    assert m.controller.n_c == 1
    assert not m.plant.A.flags.writeable


def test_round_trip_is_bit_exact(model_ks, tmp_path) -> None:
    text = dumps_model(model_ks)
    again = loads_model(text)
    assert same_model(model_ks, again)
    save_model(model_ks, tmp_path / "m.toml")
    assert same_model(model_ks, load_model(tmp_path / "m.toml"))


def test_observer_based_shorthand() -> None:
    text = "sample_time = 1.0\n" + PLANT + "[controller]\nK = [[0.1, 0.2]]\nL = [[0.3], [0.4]]\n"
    m = loads_model(text)
    p = m.plant
    K = np.array([[0.1, 0.2]])
    L = np.array([[0.3], [0.4]])
    np.testing.assert_array_equal(m.controller.A, p.A - p.B @ K - L @ p.C)
    np.testing.assert_array_equal(m.controller.B, L)
    np.testing.assert_array_equal(m.controller.C, -K)
    np.testing.assert_array_equal(m.controller.D, np.zeros((1, 1)))


def test_continuous_plant_is_discretised_by_zoh() -> None:
    text = GOOD.replace("[plant]", "[plant]\ncontinuous = true").replace(
        "A = [[0.9, 0.1], [0.0, 0.8]]", "A = [[-1.0, 2.0], [0.0, -3.0]]"
    )
    m = loads_model(text)
    # independent reference: the exponential of the augmented matrix
    M = np.zeros((3, 3))
    M[:2, :2] = [[-1.0, 2.0], [0.0, -3.0]]
    M[:2, 2:] = [[0.0], [1.0]]
    E = scipy.linalg.expm(M * 0.1)
    np.testing.assert_allclose(m.plant.A, E[:2, :2], rtol=1e-13)
    np.testing.assert_allclose(m.plant.B, E[:2, 2:], rtol=1e-13, atol=1e-15)


def test_controller_only_model_and_offset() -> None:
    m = loads_model(
        "sample_time = 1\n[controller]\nA = [[0.5, 0.0], [0.1, 0.2]]\nB = [1.0, 2.0]\n"
        "y_offset = 40.0\n"
    )
    assert m.plant is None
    assert m.controller.B.shape == (2, 1)
    assert m.controller.C is None
    np.testing.assert_array_equal(m.controller.y_offset, [40.0])


def test_scalar_system_with_bare_numbers() -> None:
    m = loads_model(
        "sample_time = 1\n[plant]\nA = 0.9\nB = 1\nC = 1\nSigma_w = 1\nSigma_v = 0.5\n"
        "[controller]\nA = 0.3\nB = 0.1\nC = -0.5\nD = 0\n"
    )
    assert m.plant.A.shape == (1, 1)
    assert m.controller.D.shape == (1, 1)


def test_flat_list_row_for_output_matrix() -> None:
    m = loads_model(GOOD.replace("C = [[1.0, 0.0]]", "C = [1.0, 0.0]"))
    assert m.plant.C.shape == (1, 2)


def test_sigma_nu_is_read(model_ks) -> None:
    text = dumps_model(model_ks) + "Sigma_nu = [[1.0, 0, 0], [0, 0, 0], [0, 0, 0]]\n"
    m = loads_model(text)
    assert m.controller.defended
    np.testing.assert_array_equal(m.controller.Sigma_nu[0], [1.0, 0.0, 0.0])


def test_bundled_names_resolve(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert resolve_model_path("three-tank-KU.toml") == bundled_model_path("three-tank-KU.toml")
    assert resolve_model_path("three-tank-KU") == bundled_model_path("three-tank-KU.toml")
    (tmp_path / "three-tank-KU.toml").write_text(GOOD)  # a local file wins over the bundled one
    assert resolve_model_path("three-tank-KU.toml").resolve() == tmp_path / "three-tank-KU.toml"


# --- malformed files: each message must name the offending key -----------------------------

MALFORMED = [
    ("missing sample_time", PLANT + CONTROLLER, "sample_time"),
    ("negative sample_time", "sample_time = -1\n" + PLANT + CONTROLLER, "sample_time"),
    ("string sample_time", 'sample_time = "0.1"\n' + PLANT + CONTROLLER, "sample_time"),
    ("unknown top key", "sampletime = 1\nsample_time = 1\n" + PLANT + CONTROLLER, "sampletime"),
    ("typo in plant key", GOOD.replace("Sigma_w", "Sigma_ww"), "plant.Sigma_ww"),
    ("typo in controller key", GOOD.replace("D = [[0.0]]", "DD = [[0.0]]"), "controller.DD"),
    ("non-square A", GOOD.replace("A = [[0.9, 0.1], [0.0, 0.8]]", "A = [[0.9, 0.1]]"), "plant.A"),
    ("ragged A", GOOD.replace("[0.0, 0.8]]", "[0.0]]"), "plant.A"),
    ("string entry", GOOD.replace("B = [[0.0], [1.0]]", 'B = [["x"], [1.0]]'), "plant.B"),
    ("nan entry", GOOD.replace("B = [[0.0], [1.0]]", "B = [[nan], [1.0]]"), "plant.B"),
    ("inf entry", GOOD.replace("C = [[1.0, 0.0]]", "C = [[inf, 0.0]]"), "plant.C"),
    ("wrong B rows", GOOD.replace("B = [[0.0], [1.0]]", "B = [[0.0], [1.0], [2.0]]"), "plant.B"),
    ("wrong C cols", GOOD.replace("C = [[1.0, 0.0]]", "C = [[1.0, 0.0, 3.0]]"), "plant.C"),
    (
        "asymmetric Sigma_w",
        GOOD.replace("Sigma_w = [[0.1, 0.0], [0.0, 0.1]]", "Sigma_w = [[0.1, 0.05], [0.0, 0.1]]"),
        "plant.Sigma_w",
    ),
    (
        "indefinite Sigma_w",
        GOOD.replace("Sigma_w = [[0.1, 0.0], [0.0, 0.1]]", "Sigma_w = [[0.1, 0.0], [0.0, -0.1]]"),
        "plant.Sigma_w",
    ),
    ("singular Sigma_v", GOOD.replace("Sigma_v = [[0.01]]", "Sigma_v = [[0.0]]"), "plant.Sigma_v"),
    ("negative Sigma_v", GOOD.replace("Sigma_v = [[0.01]]", "Sigma_v = [[-1.0]]"), "plant.Sigma_v"),
    ("missing controller", "sample_time = 1\n" + PLANT, "controller"),
    ("missing controller B", GOOD.replace("B = [[0.2]]\n", ""), "controller.B"),
    ("C without D", GOOD.replace("D = [[0.0]]\n", ""), "controller.D"),
    (
        "controller B columns disagree with plant outputs",
        GOOD.replace("B = [[0.2]]", "B = [[0.2, 0.1]]"),
        "controller.B",
    ),
    ("controller C rows", GOOD.replace("C = [[-1.0]]", "C = [[-1.0], [2.0]]"), "controller.C"),
    (
        "K and A both",
        GOOD.replace("[controller]", "[controller]\nK = [[1.0, 2.0]]"),
        "controller.K",
    ),
    (
        "K without plant",
        "sample_time = 1\n[controller]\nK = [[1.0]]\nL = [[1.0]]\n",
        "controller.K",
    ),
    (
        "K without L",
        "sample_time = 1\n" + PLANT + "[controller]\nK = [[1.0, 2.0]]\n",
        "controller.L",
    ),
    ("wrong y_offset length", GOOD + "y_offset = [1.0, 2.0]\n", "controller.y_offset"),
    ("negative Sigma_nu", GOOD + "Sigma_nu = -1.0\n", "controller.Sigma_nu"),
    ("plant not a table", "sample_time = 1\nplant = 3\n" + CONTROLLER, "plant"),
    (
        "continuous not bool",
        GOOD.replace("[plant]", '[plant]\ncontinuous = "yes"'),
        "plant.continuous",
    ),
    ("boolean entry", GOOD.replace("Sigma_v = [[0.01]]", "Sigma_v = [[true]]"), "plant.Sigma_v"),
    ("empty matrix", GOOD.replace("C = [[1.0, 0.0]]", "C = []"), "plant.C"),
    ("name not a string", "name = 3\n" + GOOD, "name"),
    (
        "covariance as flat list",
        GOOD.replace("Sigma_w = [[0.1, 0.0], [0.0, 0.1]]", "Sigma_w = [0.1, 0.1]"),
        "plant.Sigma_w",
    ),
    ("invalid toml", GOOD.replace("[plant]", "[plant"), "invalid TOML"),
]


@pytest.mark.parametrize(("what", "text", "key"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_file_names_the_key(what: str, text: str, key: str) -> None:
    with pytest.raises(ModelError) as info:
        loads_model(text)
    message = str(info.value)
    assert key in message, f"{what}: {message!r} does not name {key!r}"
    assert "\n" not in message


def test_at_least_twenty_malformed_cases() -> None:
    assert len(MALFORMED) >= 20


def test_missing_and_binary_files(tmp_path) -> None:
    with pytest.raises(ModelError, match="not found"):
        load_model(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ModelError, match="not UTF-8"):
        load_model(tmp_path / "bin.toml")


def test_symmetry_is_judged_relative_to_scale() -> None:
    big = GOOD.replace("Sigma_w = [[0.1, 0.0], [0.0, 0.1]]", "Sigma_w = [[1e6, 1e-5], [0.0, 1e6]]")
    m = loads_model(big)  # 1e-5 against 1e6 is rounding, not asymmetry
    np.testing.assert_array_equal(m.plant.Sigma_w, m.plant.Sigma_w.T)
    small = GOOD.replace(
        "Sigma_w = [[0.1, 0.0], [0.0, 0.1]]", "Sigma_w = [[1e-6, 1e-7], [0.0, 1e-6]]"
    )
    with pytest.raises(ModelError, match="plant.Sigma_w"):
        loads_model(small)


def _toml_matrix(M: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in M) + "]"


finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 4).flatmap(
        lambda n: st.tuples(
            st.just(n),
            st.lists(finite, min_size=n * n, max_size=n * n),
            st.lists(finite, min_size=n, max_size=n),
        )
    )
)
def test_round_trip_property(data) -> None:
    n, a, b = data
    A = np.array(a).reshape(n, n)
    text = (
        "sample_time = 0.25\n[controller]\n"
        f"A = {_toml_matrix(A)}\n"
        f"B = {_toml_matrix(np.array(b).reshape(n, 1))}\n"
    )
    m = loads_model(text)
    again = loads_model(dumps_model(m))
    assert same_model(m, again)
    np.testing.assert_array_equal(again.controller.A, A)


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=200))
def test_arbitrary_text_never_crashes(text: str) -> None:
    with contextlib.suppress(ModelError):
        loads_model(text)


def test_zoh_equals_scipy_cont2discrete() -> None:
    import scipy.signal

    from confaudit.model.records import zoh
    from confaudit.model.threetank import A_CONT, B_CONT

    Ad, Bd = zoh(A_CONT, B_CONT, 0.5)
    ref = scipy.signal.cont2discrete(
        (A_CONT, B_CONT, np.eye(3), np.zeros((3, 2))), 0.5, method="zoh"
    )
    np.testing.assert_allclose(Ad, ref[0], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(Bd, ref[1], rtol=1e-14, atol=1e-15)
