"""Hostile arguments to the Python API (docs/api.md): the package's typed errors, never a
raw ``TypeError``/``ValueError``/``MemoryError``, and the command line's rules (the same
checkers: an empty tap list, an unknown clock or estimate, the sample-time and log-time
bounds of docs/commands.md "Limits").
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from confaudit import api
from confaudit.errors import ArrayError, ConfauditError, LogError, ModelError

KS = "three-tank-KS"


@pytest.mark.parametrize("value", [None, 123, b"three-tank-KS", ["three-tank-KS"], 1.5])
def test_load_model_of_no_path_is_a_model_error(value: Any) -> None:
    with pytest.raises(ModelError, match="model: expected a model file or a bundled model"):
        api.load_model(value)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"estimate": "oracle"}, ModelError, "estimate: expected one of predictor"),
        ({"sensors": 5}, ModelError, "sensors: expected a comma-separated string"),
        ({"sensors": b"0"}, ModelError, "sensors: expected a comma-separated string"),
        ({"sensors": [0.5]}, ModelError, "sensors: expected a comma-separated string"),
        ({"sensors": ""}, ModelError, "sensors: an empty list of channels"),
        ({"actuators": "0,,1"}, ModelError, "actuators: an empty item"),
        ({"sensors": [True]}, ModelError, "sensors: expected"),
    ],
)
def test_check_refuses_bad_attacker_arguments(
    kwargs: dict[str, Any], error: type[ConfauditError], match: str
) -> None:
    with pytest.raises(error, match=match):
        api.check(KS, **kwargs)


def test_check_takes_none_and_index_lists() -> None:
    assert api.check(KS, sensors="none").to_json()["access"]["sensors"] == []
    assert api.check(KS, sensors=[1, 0]).to_json()["access"]["sensors"] == [0, 1]


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("api") / "log.mcap"
    api.record(KS, path, 200)
    return path


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"clock": "wall"}, LogError, "clock: expected one of log, publish, header"),
        ({"estimators": "kalman,,"}, ModelError, "estimators: an empty item"),
        ({"estimators": []}, ModelError, "estimators: no estimator named"),
        ({"estimators": ""}, ModelError, "estimators: no estimator named"),
        ({"estimators": ["kalman", "kalman"]}, ModelError, "given twice"),
        ({"estimators": 3}, ModelError, "estimators: expected names"),
        ({"sample_time": 1e-12}, LogError, "sample_time: 1e-12 s does not fit"),
        ({"sensors": ","}, ModelError, "sensors: an empty item"),
        ({"align": "linear"}, LogError, "align: expected one of hold, nearest, got 'linear'"),
        ({"grid": ""}, LogError, "'' is not TOPIC"),
        ({"grid": "/plant/y:"}, LogError, "'/plant/y:' is not TOPIC"),
        ({"grid": 5}, LogError, "grid: expected TOPIC"),
        ({"actuator": ["/plant/u"]}, LogError, "actuator: expected TOPIC"),
        ({"grid": "/nowhere"}, LogError, "/nowhere"),
    ],
)
def test_audit_log_refuses_what_the_command_line_refuses(
    log: Path, kwargs: dict[str, Any], error: type[ConfauditError], match: str
) -> None:
    with pytest.raises(error, match=match):
        api.audit_log(log, KS, **kwargs)


def test_audit_log_takes_the_grid_and_the_alignment(log: Path) -> None:
    """``grid=`` and ``align=`` reach the reader, as ``--grid`` and ``--align`` do."""
    got = api.audit_log(log, KS, grid="/plant/u", align="nearest").to_json()["sources"]
    assert [(s["topic"], s["alignment"]) for s in got] == [
        ("/plant/y", "nearest"),
        ("/controller/xc", "nearest"),
        ("/plant/u", "grid"),
    ]
    assert all(s["missing_samples"] == 0 for s in got)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"sample_time": 1e-12}, ArrayError, "sample_time: 1e-12 s does not fit"),
        ({"t0_ns": 2**70}, ArrayError, "t0_ns: the last sample's log time"),
        ({"t0_ns": 2**64 - 10}, ArrayError, "t0_ns: the last sample's log time"),
        ({"t0_ns": -1}, ArrayError, "t0_ns: must be an integer >= 0"),
        ({"t0_ns": 1.5}, ArrayError, "t0_ns: must be an integer >= 0"),
        ({"estimators": []}, ModelError, "estimators: no estimator named"),
    ],
)
def test_audit_arrays_refuses_out_of_range_arguments(
    kwargs: dict[str, Any], error: type[ConfauditError], match: str
) -> None:
    with pytest.raises(error, match=match):
        api.audit_arrays(np.zeros((20, 2)), KS, **kwargs)


def test_audit_arrays_near_the_top_of_the_clock_is_taken() -> None:
    # the last of 20 samples 0.5 s apart just fits below 2**64 ns
    t0 = 2**64 - 1 - 19 * 500_000_000
    r = api.audit_arrays(np.zeros((20, 2)), KS, t0_ns=t0, estimators="replica")
    assert r.to_json()["t0_ns"] == t0


_BROADCAST = textwrap.dedent(
    """
    import resource, sys
    import numpy as np
    # an address-space bound: an attempt to copy the view would fail here, not swap
    resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30))
    from confaudit import api
    from confaudit.errors import ArrayError
    try:
        api.audit_arrays(np.broadcast_to(np.zeros(2), (10**8, 2)), "three-tank-KS")
    except ArrayError as exc:
        print("ArrayError", exc)
    """
)


def test_a_broadcast_view_beyond_the_bound_is_refused_before_it_is_copied() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", _BROADCAST], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "ArrayError 100000000 rows, more than the 1e+07" in proc.stdout


def _calls() -> list[Callable[[], object]]:
    return [
        lambda: api.simulate(None, 10),  # type: ignore[arg-type]
        lambda: api.check(3),  # type: ignore[arg-type]
        lambda: api.audit_arrays([[1.0, 2.0], [3.0]], KS),
    ]


@pytest.mark.parametrize("call", _calls())
def test_no_raw_builtin_error(call: Callable[[], object]) -> None:
    with pytest.raises(ConfauditError):
        call()
