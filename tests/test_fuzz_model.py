"""Fuzz: the model parser and the theory behind ``check``.

Three generators: whole TOML documents built by hypothesis (the real keys and junk ones,
values of every TOML type nested at any depth, numbers at and beyond float64's range,
strings with control characters); mutations of the bundled K_S file's text (lines cut,
doubled or replaced by hostile snippets, bytes flipped); and well-formed models of random
small dimensions with extreme magnitudes. The contract: a :class:`Model` or one one-line
:class:`ModelError`; for a model, a verdict or a :class:`ConfauditError`; through the
command line, exit 0 or exit 2 with one clean line, never a traceback or a hang.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from hypothesis import given
from hypothesis import strategies as st

from confaudit.errors import ConfauditError, ModelError
from confaudit.maths.theory import TheoryOptions, analyse
from confaudit.model.file import loads_model
from confaudit.model.records import Model
from hostile_fixtures import KS_TEXT, case_deadline, cases, fuzz_settings, rng, run_cli

KEYS = ["name", "sample_time", "plant", "controller", "A", "B", "C", "D", "K", "L"]
KEYS += ["Sigma_w", "Sigma_v", "Sigma_nu", "y_offset", "continuous", "x", "sigma_w", ""]

numbers = st.one_of(
    st.integers(-(10**30), 10**30),
    st.integers(min_value=10**300, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 1e100, 1e101, 1e-9, 0.5, 1.0]),
)
scalars = st.one_of(
    numbers,
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(["\x1b]0;x\x07\x1b[2J", "nan", "1e999", "\x00"]),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(KEYS), inner, max_size=4)
    ),
    max_leaves=24,
)
documents = st.dictionaries(st.sampled_from(KEYS), values, max_size=6)

SNIPPETS = [
    "x = " + "[" * 3000 + "]" * 3000,
    "sample_time = 1" + "0" * 400,
    "sample_time = 1e-300",
    "sample_time = 1e300",
    "sample_time = nan",
    "sample_time = -0.5",
    "sample_time = true",
    'name = "\\u001b]0;pwned\\u0007"',
    "A = [[1e308, 0], [0, 1e308]]",
    "A = [[nan]]",
    "A = []",
    "A = [[1, 2], [3]]",
    "A = [[[1]]]",
    "[plant]",
    "[controller]",
    "continuous = 1",
    "K = 5",
    "Sigma_nu = [[1e99]]",
    "y_offset = [1e308, -1e308]",
    "\x00",
    "\ufeff",
    "'''",
]


def check_model(model: Model) -> None:
    """A verdict, or a ConfauditError (warnings of the numerics are allowed here)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            result = analyse(model, TheoryOptions(horizon=2000))
        except ConfauditError as exc:
            assert "\n" not in str(exc)  # noqa: PT017 (any input: only the type is fixed)
            return
    assert result.verdict is not None


def parse(text: str) -> Model | None:
    try:
        with case_deadline(30, "loads_model"):
            model = loads_model(text)
    except ModelError as exc:
        assert "\n" not in str(exc), str(exc)  # noqa: PT017 (any input: only the type is fixed)
        return None
    return model


def _toml(doc: dict[str, Any]) -> str | None:
    try:
        return tomli_w.dumps(doc)
    except (TypeError, ValueError):
        return None  # tomli_w cannot write it (e.g. an empty key in a table): no case


@fuzz_settings(500)
@given(documents)
def test_generated_documents_give_a_model_or_one_model_error(doc: dict[str, Any]) -> None:
    text = _toml(doc)
    if text is None:
        return
    model = parse(text)
    if model is not None:
        check_model(model)


@fuzz_settings(300)
@given(st.data())
def test_mutations_of_the_bundled_model(data: st.DataObject) -> None:
    lines = KS_TEXT.splitlines()
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(lines) - 1))
        what = data.draw(st.sampled_from(["cut", "double", "snippet", "replace-value", "flip"]))
        if what == "cut":
            del lines[i]
        elif what == "double":
            lines.insert(i, lines[i])
        elif what == "snippet":
            lines.insert(i, data.draw(st.sampled_from(SNIPPETS)))
        elif what == "replace-value" and "=" in lines[i]:
            key = lines[i].split("=")[0].strip()
            value = data.draw(st.sampled_from(["1e309", "-1", "[[1e308]]", '"x"', "[]", "0"]))
            lines[i] = f"{key} = {value}"
        elif lines[i]:
            j = data.draw(st.integers(0, len(lines[i]) - 1))
            lines[i] = lines[i][:j] + chr(ord(lines[i][j]) ^ 1) + lines[i][j + 1 :]
    model = parse("\n".join(lines) + "\n")
    if model is not None:
        check_model(model)


def _random_model(g: np.random.Generator) -> dict[str, Any]:
    """A well-formed model document of small random dimensions and extreme magnitudes."""
    n, m, p, nc = (int(g.integers(1, 4)) for _ in range(4))
    scale = 10.0 ** float(g.choice([-300, -30, -3, 0, 3, 30, 99]))

    def mat(r: int, c: int, s: float = 1.0) -> list[list[float]]:
        a = g.standard_normal((r, c)) * s
        if g.random() < 0.15:
            a[:, 0] = 0.0  # singular, uncontrollable, unobservable
        return [[float(v) for v in row] for row in a]

    def cov(k: int, s: float) -> list[list[float]]:
        a = g.standard_normal((k, k))
        c = a @ a.T * s
        if g.random() < 0.1:
            c = np.zeros((k, k))
        return [[float(v) for v in row] for row in c]

    sample_time = float(g.choice([1e-8, 1e-3, 0.5, 1.0, 3600.0, 1e9]))
    doc: dict[str, Any] = {
        "name": "random",
        "sample_time": sample_time,
        "plant": {
            "continuous": bool(g.random() < 0.3),
            "A": mat(n, n, float(g.choice([0.3, 1.0, 3.0]))),
            "B": mat(n, m),
            "C": mat(p, n),
            "Sigma_w": cov(n, scale),
            "Sigma_v": cov(p, scale) if g.random() < 0.9 else np.eye(p).tolist(),
        },
        "controller": {
            "A": mat(nc, nc, float(g.choice([0.3, 0.99, 1.0, 2.0]))),
            "B": mat(nc, p),
        },
    }
    if g.random() < 0.8:
        doc["controller"]["C"] = mat(m, nc)
        doc["controller"]["D"] = mat(m, p, float(g.choice([0.0, 1.0])))
    if g.random() < 0.3:
        doc["controller"]["Sigma_nu"] = cov(nc, scale)
    if g.random() < 0.2:
        del doc["plant"]
        doc["controller"].pop("C", None)
        doc["controller"].pop("D", None)
    return doc


def test_random_well_formed_models_give_a_verdict_or_a_clean_error() -> None:
    g = rng(3)
    for _ in range(cases(200)):
        text = _toml(_random_model(g))
        assert text is not None
        model = parse(text)
        if model is not None:
            check_model(model)


def test_check_on_hostile_files_keeps_the_contract(tmp_path: Path) -> None:
    """Through the command line: exit 0 or one clean line, never a traceback."""
    g = rng(4)
    path = tmp_path / "m.toml"
    texts = [KS_TEXT.replace("sample_time = 0.5", s) for s in SNIPPETS if "sample_time" in s]
    texts += [KS_TEXT + "\n" + s + "\n" for s in SNIPPETS]
    texts += [_toml(_random_model(g)) or "" for _ in range(cases(12))]
    for text in texts:
        path.write_text(text, encoding="utf-8", errors="surrogateescape")
        run_cli(["check", path, "--horizon", "5000"], [path])
        if math.isfinite(len(text)) and "nan" not in text:
            run_cli(["check", path, "--json", "--horizon", "300"], [path])
