"""Compile and cache the kernels the everyday commands use (``confaudit kernels --build``).

Runs those commands on small logs in a temporary folder with every kernel compiled by
numba's JIT (``record`` in each encoding and the three bundled controllers, ``audit``
with its outputs, a tapped attacker and the filter and smoother, ``check``), so that numba
compiles each signature they use and caches it on disk; then writes the stamp
(:func:`confaudit._jit.build_stamp`) that lets the kernels run compiled from the first
call. Signatures no step met are compiled, and cached, when a command first meets them.
"""

from __future__ import annotations

import contextlib
import io
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from tempfile import TemporaryDirectory

from confaudit import _jit
from confaudit._atomic import write_text

MODELS = ("three-tank-KS.toml", "three-tank-KU.toml", "three-tank-KI.toml")
#: Steps of the recorded logs: enough samples for every block path of the replay.
STEPS = "3000"


def steps(folder: Path) -> list[tuple[str, ...]]:
    """The commands whose kernels are compiled, in order (``folder`` holds their files)."""
    runs: list[tuple[str, ...]] = []
    logs = []
    for name in MODELS:
        log = str(folder / f"{name}.mcap")
        runs.append(("record", name, "-o", log, "--steps", STEPS, "--seed", "1"))
        logs.append(log)
    for encoding in ("ros2", "json"):
        log = str(folder / f"ks-{encoding}.mcap")
        runs.append(("record", MODELS[0], "-o", log, "--steps", STEPS, "--encoding", encoding))
        logs.append(log)
    for i, log in enumerate(logs):
        out = folder / f"a{i}"
        runs.append(
            ("audit", log, "--json", f"{out}.json", "--report", f"{out}.md", "--rrd", f"{out}.rrd")
        )
    runs.append(
        (
            "audit",
            logs[0],
            "--json",
            str(folder / "tap.json"),
            "--sensors",
            "0",
            "--actuators",
            "all",
        )
    )
    for est in ("filter", "smoother"):
        runs.append(("audit", logs[1], "--json", str(folder / f"{est}.json"), "--estimate", est))
    runs.extend(("check", name) for name in MODELS)
    return runs


@contextlib.contextmanager
def _compiled() -> Iterator[None]:
    before = os.environ.get(_jit.ENV)
    os.environ[_jit.ENV] = "jit"
    try:
        yield
    finally:
        if before is None:
            del os.environ[_jit.ENV]
        else:
            os.environ[_jit.ENV] = before


def build(
    main: Callable[[Sequence[str]], int],
    progress: Callable[[int, int, str], None] | None = None,
) -> tuple[int, int, float]:
    """Run :func:`steps` through ``main`` (the CLI's), compiled; write the stamp.

    Returns the number of kernels and of signatures compiled or loaded from the cache, and
    the seconds it took. ``progress(done, total, label)`` is called before each step and at
    the end. A step that fails is a bug: :class:`RuntimeError` with its stderr.
    """
    began = time.perf_counter()
    with TemporaryDirectory() as tmp, _compiled():
        runs = steps(Path(tmp))
        for i, argv in enumerate(runs):
            if progress is not None:
                progress(i, len(runs), " ".join(argv[:2]))
            err = io.StringIO()
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
                status = main(list(argv))
            if status != 0:
                raise RuntimeError(f"confaudit {argv[0]}: exit {status}: {err.getvalue().strip()}")
        if progress is not None:
            progress(len(runs), len(runs), "done")
    kernels = _jit.compiled_kernels()
    signatures = sum(len(k.dispatcher().signatures) for k in kernels)
    stamp = _jit.build_stamp()
    stamp.parent.mkdir(parents=True, exist_ok=True)
    write_text(stamp, f"{len(kernels)} kernels, {signatures} signatures\n")
    _jit._built.cache_clear()
    return len(kernels), signatures, time.perf_counter() - began
