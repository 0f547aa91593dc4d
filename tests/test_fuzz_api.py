"""Fuzz: the public Python API (docs/api.md) against hostile argument types and values.

Each case calls one of ``load_model``, ``check``, ``simulate``, ``record``, ``audit_log``
and ``audit_arrays`` with one argument (or several) replaced by a value drawn from a pool
of wrong types, out-of-range numbers, junk strings and malformed arrays. The contract is
the command line's: a result, or one of the package's typed errors
(:class:`~confaudit.errors.ConfauditError`); never a raw
``TypeError``/``ValueError``/``OverflowError``/``MemoryError``, never a hang, never a file
written where a hostile ``record`` was refused.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from confaudit import api
from confaudit.errors import ConfauditError
from hostile_fixtures import case_deadline, fuzz_settings

KS = "three-tank-KS"

#: Values of any parameter: wrong types, edge numbers, junk text, containers of junk.
_ANY: tuple[Any, ...] = (
    None,
    True,
    False,
    0,
    -1,
    1,
    2**63,
    2**70,
    -(2**70),
    0.0,
    -0.0,
    1e-12,
    1e-300,
    1e308,
    math.inf,
    -math.inf,
    math.nan,
    np.float64("nan"),
    np.int64(-5),
    np.uint64(2**64 - 1),
    1 + 2j,
    "",
    ",",
    ",,",
    "none",
    "0,,1",
    "kalman,,",
    "\x00",
    "\x1b[31mred",
    "é" * 3,
    "x" * 5000,
    "-1",
    "1e400",
    b"three-tank-KS",
    b"",
    [],
    [None],
    [0.5],
    [True],
    [-1],
    [2**70],
    ["kalman", "kalman"],
    (0, 0),
    {},
    {"a": 1},
    {1, 2},
    object(),
    np.zeros(0),
    np.zeros((2, 2)),
    Path("/nonexistent/model.toml"),
)
#: Arrays for ``audit_arrays``: wrong shapes, dtypes and values.
_ARRAYS: tuple[Any, ...] = (
    None,
    [],
    [[]],
    [[1.0, 2.0], [3.0]],
    np.zeros(20),
    np.zeros((20, 3)),
    np.zeros((0, 2)),
    np.zeros((20, 2, 1)),
    np.full((20, 2), np.nan),
    np.full((20, 2), np.inf),
    np.full((20, 2), 1e308),
    np.array([["a", "b"]] * 20),
    np.array([[object(), 1]] * 20, dtype=object),
    np.zeros((20, 2), dtype=np.complex128),
    np.zeros((20, 2), dtype=bool),
    np.zeros((20, 2), dtype=np.float16),
    np.zeros((20, 2), dtype=np.uint64) + np.uint64(2**64 - 1),
    "1,2",
    3.0,
)

#: Each function's parameters (keyword names), the hostile pools they draw from, and a
#: call of valid arguments the case then corrupts.
_CALLS: dict[str, tuple[tuple[str, ...], dict[str, Any]]] = {
    "load_model": (("path_or_name",), {"path_or_name": KS}),
    "check": (
        (
            "model",
            "sensors",
            "actuators",
            "estimate",
            "lag",
            "epsilon",
            "min_residual",
            "unit_circle_tol",
            "horizon",
            "backend",
        ),
        {"model": KS, "horizon": 1000},
    ),
    "simulate": (("model", "steps", "seed"), {"model": KS, "steps": 20}),
    "record": (("model", "steps", "seed", "encoding", "force"), {"model": KS, "steps": 20}),
    "audit_log": (
        (
            "model",
            "measurement",
            "controller_state",
            "actuator",
            "start",
            "end",
            "sample_time",
            "clock",
            "estimators",
            "sensors",
            "actuators",
            "estimate",
            "epsilon",
            "horizon",
            "backend",
            "keep_traces",
            "active",
            "inactive",
            "min_active",
            "whole_log",
        ),
        {"model": KS, "horizon": 1000},
    ),
    "audit_arrays": (
        ("y", "xc", "u", "model", "sample_time", "t0_ns", "estimators", "epsilon", "horizon"),
        {"y": np.zeros((20, 2)), "model": KS, "horizon": 1000},
    ),
}


@functools.cache
def _log(root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    path = root / "log.mcap"
    if not path.exists():
        api.record(KS, path, 200)
        # numba compiles its kernels on first use (tens of seconds without an
        # ahead-of-time build): that is outside the cases' deadline
        for estimate in ("predictor", "filter", "smoother"):
            api.audit_log(path, KS, estimate=estimate, horizon=1000)
        api.audit_arrays(np.zeros((20, 2)), KS, horizon=1000)
    return path


def _call(name: str, kwargs: dict[str, Any], root: Path) -> object:
    kw = dict(kwargs)
    if name == "load_model":
        return api.load_model(kw.pop("path_or_name"))
    if name == "check":
        return api.check(kw.pop("model"), **kw)
    if name == "simulate":
        return api.simulate(kw.pop("model"), kw.pop("steps"), **kw)
    if name == "record":
        return api.record(kw.pop("model"), root / "rec.mcap", kw.pop("steps"), **kw)
    if name == "audit_log":
        return api.audit_log(_log(root / "log"), kw.pop("model"), **kw)
    return api.audit_arrays(
        kw.pop("y"), kw.pop("model"), kw.pop("xc", None), kw.pop("u", None), **kw
    )


@given(data=st.data(), name=st.sampled_from(sorted(_CALLS)))
@fuzz_settings(200)
def test_hostile_arguments_give_typed_errors(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject, name: str
) -> None:
    params, valid = _CALLS[name]
    corrupted = data.draw(
        st.lists(st.sampled_from(params), min_size=1, max_size=3, unique=True), label="params"
    )
    kwargs = dict(valid)
    for p in corrupted:
        pool = _ARRAYS if p in ("y", "xc", "u") else _ANY
        kwargs[p] = data.draw(st.sampled_from(pool), label=p)
    root = Path(tmp_path_factory.getbasetemp()) / "fuzz-api"
    _log(root / "log")
    rec = root / "rec.mcap"
    rec.unlink(missing_ok=True)
    shown = f"{name}({', '.join(f'{p}={kwargs[p]!r:.60}' for p in corrupted)})"
    try:
        with case_deadline(60, shown):
            _call(name, kwargs, root)
    except ConfauditError:
        # (the command line makes any message one line; a value's repr may have several)
        if name == "record":
            assert not rec.exists(), f"{shown}: refused, but a file was written"
    assert not [p for p in root.iterdir() if p.name.endswith(".part")], shown


@pytest.mark.parametrize(
    ("name", "kwargs"),
    [
        ("check", {"epsilon": 2**70}),
        ("check", {"min_residual": -(2**70)}),
        ("check", {"backend": np.zeros(2)}),
        ("record", {"encoding": np.zeros(2)}),
        ("audit_log", {"measurement": True}),
        ("audit_log", {"measurement": [None]}),
        ("audit_log", {"controller_state": b"/controller/xc"}),
        ("audit_log", {"actuator": 5}),
        ("audit_log", {"start": "1"}),
        ("audit_log", {"clock": np.zeros(2)}),
        ("audit_log", {"keep_traces": np.zeros(2)}),
        ("audit_log", {"whole_log": "yes"}),
        ("audit_log", {"min_active": None}),
    ],
)
def test_arguments_of_the_wrong_type_are_typed_errors(
    tmp_path_factory: pytest.TempPathFactory, name: str, kwargs: dict[str, Any]
) -> None:
    root = Path(tmp_path_factory.getbasetemp()) / "fuzz-api"
    _log(root / "log")
    with pytest.raises(ConfauditError):
        _call(name, {**_CALLS[name][1], **kwargs}, root)


@pytest.mark.parametrize(("start", "end"), [(1e308, None), (None, 1e308), (-1e308, 1e308)])
def test_a_window_beyond_the_log_is_clipped_or_refused(
    tmp_path_factory: pytest.TempPathFactory, start: float | None, end: float | None
) -> None:
    root = Path(tmp_path_factory.getbasetemp()) / "fuzz-api"
    log = _log(root / "log")
    try:
        r = api.audit_log(log, KS, start=start, end=end, horizon=1000)
    except ConfauditError as exc:
        assert "holds no samples" in str(exc)  # noqa: PT017
    else:
        assert r.to_json()["samples"] == 200
