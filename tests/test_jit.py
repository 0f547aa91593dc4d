"""The kernels compiled ahead of time (confaudit._jit, confaudit._aotbuild).

* a call's key (:func:`confaudit._jit.value_key`) is the type numba gives the value, so an
  export is used exactly where the JIT would have compiled the same signature;
* ``make`` has built the modules, and an audit runs on them without importing numba, with
  the JSON of the JIT to the last bit;
* a call at other types goes to the JIT (a kernel calling kernels included), and a build of
  other sources is retired.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit import _aotbuild, _aotindex, _exactsum, _jit
from confaudit.maths import blockstats

AOT_OFF = os.environ.get(_aotindex.ENV) == "jit"


def _unavailable() -> str | None:
    """Why the build compiled nothing (a machine without a C compiler), if it said so."""
    if not _aotindex.INDEX.is_file():
        return None
    reason: str | None = json.loads(_aotindex.INDEX.read_text()).get("unavailable")
    return reason


UNAVAILABLE = _unavailable()


class Pair(NamedTuple):
    a: Any
    b: Any


def _same(value: object) -> None:
    assert _jit.value_key(value) == _aotbuild._type_key(numba.typeof(value)), value


@pytest.mark.parametrize(
    "value",
    [
        np.zeros(3),
        np.zeros((3, 2)),
        np.zeros((3, 2)).T,
        np.zeros((4, 4))[::2, ::2],
        np.zeros(6, np.uint8)[::2],
        np.frombuffer(b"abcdefgh", np.uint8),
        np.zeros((2, 2), np.bool_),
        np.zeros(0, np.int64),
        np.zeros((1, 3))[:, :2],
        1,
        -(2**63),
        2**63 - 1,
        2**63,
        2**64 - 1,
        0.5,
        True,
        np.float64(1.0),
        np.int64(3),
        np.uint64(3),
        np.float32(1.0),
        np.bool_(False),
        Pair(np.zeros(2), 3),
        Pair(Pair(1.0, 2.0), np.zeros((2, 2))),
        (1, 2.0, np.zeros(1)),
        (1, 2),
    ],
)
def test_a_call_key_is_the_type_numba_gives_the_value(value: object) -> None:
    _same(value)


@settings(max_examples=60, derandomize=True, database=None, deadline=None)
@given(
    st.integers(-(2**63), 2**64 - 1),
    st.sampled_from(["<f8", "<i8", "|u1", "|b1", "<u8"]),
    st.integers(0, 3),
    st.booleans(),
)
def test_call_keys_of_integers_and_array_views(
    number: int, dtype: str, step: int, readonly: bool
) -> None:
    _same(number)
    a = np.zeros((4, 6), dtype)[:: step + 1, 1::2] if step else np.zeros((4, 6), dtype)
    a.flags.writeable = not readonly
    _same(a)
    _same(Pair(a, number))


def test_a_key_outside_numbas_types_leaves_the_call_to_the_jit() -> None:
    assert _jit.value_key(None) is None
    assert _jit.value_key("text") is None
    assert _jit.value_key(2**64) is None
    assert _jit.signature_key((np.zeros(2), [1, 2])) is None


def test_other_types_go_to_the_jit_with_the_same_answer() -> None:
    rng = np.random.default_rng(7)
    x = rng.normal(size=(400, 3))
    strided = x[::2, 1]  # layout "A": no export has it
    acc_jit, acc_c = _exactsum.new_sum(), _exactsum.new_sum()
    _exactsum.add_array(acc_jit, strided)
    _exactsum.add_array(acc_c, np.ascontiguousarray(strided))
    assert _exactsum.value(acc_jit) == _exactsum.value(acc_c) == math.fsum(strided)
    # a kernel that calls kernels (``es.add``), compiled by the JIT at a new type
    acc = _exactsum.new_sum()
    v = x[::3, 0].copy()
    v[5] = np.nan
    assert blockstats._finite_sum(v[::2], acc) == np.isfinite(v[::2]).sum()
    assert _exactsum.value(acc) == math.fsum(t for t in v[::2] if np.isfinite(t))


@pytest.mark.skipif(AOT_OFF, reason="CONFAUDIT_KERNELS=jit: the compiled kernels are off")
@pytest.mark.skipif(UNAVAILABLE is not None, reason=f"the build compiled nothing: {UNAVAILABLE}")
def test_the_build_is_current_and_used() -> None:
    table = _jit.compiled_exports()
    assert table, "no kernels compiled ahead of time for these sources: run make"
    key = _jit.signature_key((_exactsum.new_sum(), np.zeros(3)))
    assert key in table["confaudit._exactsum.add_array"]


@pytest.mark.skipif(AOT_OFF, reason="CONFAUDIT_KERNELS=jit: the compiled kernels are off")
@pytest.mark.skipif(UNAVAILABLE is not None, reason=f"the build compiled nothing: {UNAVAILABLE}")
def test_an_audit_runs_without_numba_and_gives_the_jits_bits(tmp_path: Path) -> None:
    log = tmp_path / "ks.mcap"
    script = (
        "import sys, json; from confaudit.cli import main; "
        "s = main(sys.argv[1:]); print(json.dumps(['numba' in sys.modules, s]))"
    )

    def run(env: dict[str, str], *argv: str) -> list[Any]:
        out = subprocess.run(
            [sys.executable, "-c", script, *argv],
            env={**os.environ, **env},
            capture_output=True,
            text=True,
            check=True,
        )
        result: list[Any] = json.loads(out.stdout.strip().splitlines()[-1])
        return result

    assert run({}, "record", "three-tank-KU.toml", "-o", str(log), "--steps", "3000") == [False, 0]
    for mode, env in (("aot", {}), ("jit", {_aotindex.ENV: "jit"})):
        numba_loaded, status = run(env, "audit", str(log), "--json", str(tmp_path / f"{mode}.json"))
        assert status == 0
        assert numba_loaded is (mode == "jit")
    aot, jit = (json.loads((tmp_path / f"{m}.json").read_text()) for m in ("aot", "jit"))
    for d in (aot, jit):
        d.pop("provenance", None)
    assert aot == jit


def test_a_build_of_other_sources_or_for_another_cpu_is_retired(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    if not _jit.INDEX.is_file():
        pytest.skip("no build to retire")
    index = json.loads(_jit.INDEX.read_text())
    source = tmp_path / "kernel_source.py"
    source.write_text("x = 1\n")
    index["sources"] = {"kernel_source.py": _aotindex.file_digest(source)}
    copy = tmp_path / "_aot.json"
    copy.write_text(json.dumps(index))
    monkeypatch.setattr(_jit, "INDEX", copy)
    monkeypatch.delenv(_aotindex.ENV, raising=False)
    assert _jit.compiled_exports.__wrapped__()  # same sources: the build is used
    copy.write_text(json.dumps({**index, "cpu": "another"}))
    assert _jit.compiled_exports.__wrapped__() == {}  # another processor's build is not
    copy.write_text(json.dumps(index))
    source.write_text("x = 2\n")
    assert _jit.compiled_exports.__wrapped__() == {}  # an edit retires it
    monkeypatch.setenv(_aotindex.ENV, "jit")
    source.write_text("x = 1\n")
    assert _jit.compiled_exports.__wrapped__() == {}  # and the switch turns it off
