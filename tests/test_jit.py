"""The two ways a kernel runs (confaudit._jit): compiled by numba, or interpreted.

* interpreted and compiled give the same bits: the same recorded bytes, the same audit
  JSON for each encoding, attacker and estimate, and a run that switches from one to the
  other midway gives them too;
* ``auto`` after a plain install (nothing compiled) audits a small log without importing
  numba, and says how to compile (``confaudit kernels --build``), never ``make``;
* no deprecated numba API on the default path (warnings as errors);
* ``confaudit kernels --build`` compiles, caches, and stamps, after which ``auto`` runs
  compiled.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from confaudit import _exactsum, _jit
from confaudit.api import audit_arrays
from confaudit.maths import blockstats

SCRIPT = (
    "import sys, json; from confaudit.cli import main; "
    "s = main(sys.argv[1:]); print(json.dumps(['numba' in sys.modules, s]))"
)


def _env(tmp: Path, **extra: str) -> dict[str, str]:
    """The environment of a fresh installation's user: empty caches, ``auto``."""
    env = {k: v for k, v in os.environ.items() if k != _jit.ENV}
    for name in ("XDG_CACHE_HOME", "HOME"):
        (tmp / name).mkdir(exist_ok=True)
        env[name] = str(tmp / name)
    return {**env, **extra}


def _run(env: dict[str, str], *argv: str, flags: tuple[str, ...] = ()) -> tuple[bool, str]:
    out = subprocess.run(
        [sys.executable, *flags, "-c", SCRIPT, *argv],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    numba_loaded, status = json.loads(out.stdout.strip().splitlines()[-1])
    assert status == 0, out.stderr
    return bool(numba_loaded), out.stderr


def _json(path: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(path.read_text())
    doc.pop("provenance", None)
    return doc


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Logs recorded once with the kernels interpreted, once compiled: the same bytes."""
    tmp = tmp_path_factory.mktemp("logs")
    made: dict[str, Path] = {}
    for name, model, encoding in (
        ("ku", "three-tank-KU.toml", "protobuf"),
        ("ks-ros2", "three-tank-KS.toml", "ros2"),
        ("ks-json", "three-tank-KS.toml", "json"),
    ):
        for how in ("python", "jit"):
            path = tmp / f"{name}-{how}.mcap"
            argv = ("record", model, "-o", str(path), "--steps", "1500", "--encoding", encoding)
            _run(_env(tmp, **{_jit.ENV: how}), *argv)
        assert (tmp / f"{name}-python.mcap").read_bytes() == (tmp / f"{name}-jit.mcap").read_bytes()
        made[name] = tmp / f"{name}-jit.mcap"
    return made


@pytest.mark.slow
@pytest.mark.parametrize(
    ("log", "options"),
    [
        ("ku", ("--report", "{out}.md", "--rrd", "{out}.rrd")),
        ("ks-ros2", ()),
        ("ks-json", ()),
        ("ku", ("--sensors", "0", "--actuators", "all")),
        ("ku", ("--estimate", "smoother")),
    ],
)
def test_interpreted_and_compiled_audits_give_the_same_bits(
    logs: dict[str, Path], tmp_path: Path, log: str, options: tuple[str, ...]
) -> None:
    docs = []
    for how in ("python", "jit"):
        out = tmp_path / how
        argv = [a.format(out=out) for a in options]
        numba_loaded, _ = _run(
            _env(tmp_path, **{_jit.ENV: how}),
            "audit",
            str(logs[log]),
            "--json",
            f"{out}.json",
            *argv,
        )
        assert numba_loaded is (how == "jit")
        docs.append(_json(tmp_path / f"{how}.json"))
    assert docs[0] == docs[1]


def test_a_run_that_switches_midway_gives_the_same_bits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(3)
    y = rng.normal(size=(4000, 2))
    monkeypatch.setenv(_jit.ENV, "jit")
    compiled = audit_arrays(y, "three-tank-KS.toml", sample_time=0.5)
    said: list[str] = []
    monkeypatch.setenv(_jit.ENV, "auto")
    monkeypatch.setattr(_jit, "BUDGET_S", 0.05)
    monkeypatch.setattr(_jit._State, "compiled", False)
    monkeypatch.setattr(_jit._State, "spent", 0.0)
    monkeypatch.setattr(_jit._State, "on_compile", lambda: said.append("compiling"))
    monkeypatch.setattr(_jit, "build_stamp", lambda: tmp_path / "none")
    _jit._built.cache_clear()
    try:
        mixed = audit_arrays(y, "three-tank-KS.toml", sample_time=0.5)
    finally:
        _jit._built.cache_clear()
    assert _jit._State.compiled and said == ["compiling"]  # it did switch, and said so once
    assert 0.05 <= _jit._State.spent < 5
    assert json.dumps(mixed.to_json()) == json.dumps(compiled.to_json())


def test_kernels_called_by_an_interpreted_kernel_are_interpreted(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(_jit.ENV, "python")
    v = np.random.default_rng(7).normal(size=301)
    v[5] = np.nan
    acc = _exactsum.new_sum()
    assert blockstats._finite_sum(v[::2], acc) == np.isfinite(v[::2]).sum()
    assert _exactsum.value(acc) == math.fsum(x for x in v[::2] if np.isfinite(x))  # exact
    assert _jit._State.spent > 0


@pytest.mark.slow
def test_a_fresh_install_audits_a_small_log_without_numba_and_says_how_to_compile(
    tmp_path: Path,
) -> None:
    env = _env(tmp_path)
    log = tmp_path / "ks.mcap"
    assert _run(env, "record", "three-tank-KS.toml", "-o", str(log), "--steps", "2000")[0] is False
    numba_loaded, stderr = _run(env, "audit", str(log), "--json", str(tmp_path / "a.json"))
    assert numba_loaded is False and stderr == ""
    version = subprocess.run(
        [sys.executable, "-m", "confaudit", "--version"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    line = version.strip().splitlines()[-1]
    assert line.startswith("kernels not compiled yet") and "confaudit kernels --build" in line
    assert "make" not in version


@pytest.mark.slow
@pytest.mark.parametrize("how", ["auto", "jit"])
def test_no_deprecated_numba_api_on_the_default_path(tmp_path: Path, how: str) -> None:
    env = _env(tmp_path, **{_jit.ENV: how})
    log = tmp_path / "ks.mcap"
    _run(env, "record", "three-tank-KS.toml", "-o", str(log), "--steps", "2000")
    out = subprocess.run(
        [
            sys.executable,
            "-W",
            "error::DeprecationWarning",
            "-W",
            "error::PendingDeprecationWarning",
            "-m",
            "confaudit",
            "audit",
            str(log),
            "--model",
            "three-tank-KS.toml",
            "--json",
            str(tmp_path / "a.json"),
        ],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert "Warning" not in out.stderr
    assert not list(Path(_jit.__file__).parent.glob("_aot*"))  # no ahead-of-time modules


@pytest.mark.slow
def test_kernels_build_compiles_caches_and_stamps(tmp_path: Path) -> None:
    env = _env(tmp_path)
    before = subprocess.run(
        [sys.executable, "-m", "confaudit", "kernels"], env=env, capture_output=True, text=True
    )
    assert before.returncode == 0 and "not compiled yet" in before.stdout
    built = subprocess.run(
        [sys.executable, "-m", "confaudit", "kernels", "--build"],
        env=env,
        capture_output=True,
        text=True,
    )
    assert built.returncode == 0, built.stderr
    assert built.stdout.startswith("compiled and cached ")
    stamps = list((tmp_path / "XDG_CACHE_HOME" / "confaudit").glob("kernels-*.built"))
    assert len(stamps) == 1
    after = subprocess.run(
        [sys.executable, "-m", "confaudit", "kernels"], env=env, capture_output=True, text=True
    )
    assert "cached by `confaudit kernels --build`" in after.stdout
    log = tmp_path / "ks.mcap"
    _run(env, "record", "three-tank-KS.toml", "-o", str(log), "--steps", "500")
    numba_loaded, stderr = _run(env, "audit", str(log), "--json", str(tmp_path / "a.json"))
    assert not numba_loaded and stderr == ""  # a small log: numba's start-up not worth it


def test_after_the_build_a_large_input_runs_compiled_at_once_saying_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    said: list[str] = []
    monkeypatch.setenv(_jit.ENV, "auto")
    monkeypatch.setattr(_jit._State, "compiled", False)
    monkeypatch.setattr(_jit._State, "spent", 0.0)
    monkeypatch.setattr(_jit._State, "on_compile", lambda: said.append("compiling"))
    stamp = tmp_path / "built"
    stamp.touch()
    monkeypatch.setattr(_jit, "build_stamp", lambda: stamp)
    monkeypatch.setattr(_jit._State, "large", False)
    monkeypatch.setattr(_jit, "LARGE", 8 * 1000)
    _jit._built.cache_clear()
    a = np.random.default_rng(5).normal(size=(400, 2))
    try:
        small = np.empty(400)
        blockstats.row_squares(a, small)  # 6.4 kB: interpreted
        _jit.expect_input(_jit.LARGE_INPUT - 1)  # a small log
        blockstats.row_squares(a, small)
        assert not _jit._State.compiled
        big = np.empty(1200)
        blockstats.row_squares(np.vstack([a, a, a]), big)  # 19 kB: compiled
        assert _jit._State.compiled and said == []
        assert blockstats.row_squares.dispatcher().signatures
        monkeypatch.setattr(_jit._State, "compiled", False)
        _jit.expect_input(_jit.LARGE_INPUT)  # a large log: compiled from the next call on
        again = np.empty(400)
        blockstats.row_squares(a, again)
        assert _jit._State.compiled and said == []
    finally:
        _jit._built.cache_clear()
    assert np.array_equal(big, np.concatenate([small, small, small]))
    assert np.array_equal(again, small)


def test_the_mode_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for value, expected in (("jit", "jit"), ("python", "python"), ("auto", "auto"), ("x", "auto")):
        monkeypatch.setenv(_jit.ENV, value)
        assert _jit.mode() == expected
    monkeypatch.delenv(_jit.ENV)
    assert _jit.mode() == "auto"
    assert "CONFAUDIT_KERNELS=jit" in (monkeypatch.setenv(_jit.ENV, "jit") or _jit.status())


def test_every_kernel_is_in_the_registry() -> None:
    import confaudit.logs.fastpath  # noqa: F401 - declares kernels on import

    names = {k.name for k in _jit.REGISTRY}
    assert "confaudit._exactsum.add_array" in names
    assert all(isinstance(k, _jit.Kernel) for k in _jit.REGISTRY)
