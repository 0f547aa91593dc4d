"""Compile the package's kernels ahead of time (``python -m confaudit._aotbuild``).

``make`` runs this after installing. It runs the everyday commands on small logs in a
temporary folder with numba's JIT (``record`` in each encoding and the three bundled
controllers, ``audit`` with its outputs and a tapped attacker, ``check``), takes every
kernel signature they compiled, and compiles the same functions with numba's ``pycc``
into two extension modules beside the package (one per numba error model), each
releasing the GIL like the JIT's ``nogil``. ``_aot.json`` indexes them: which export is
which kernel at which argument types, and the SHA-256 of every source file of the
package, so that an edit retires the build (:func:`confaudit._jit.compiled_exports`)
until this runs again, and the processor's (the code is for the host CPU: a copy of the
environment on another processor runs the JIT). Kernel calls at other types still go to
the JIT.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from confaudit import _aotindex, _jit
from confaudit._atomic import write_text

PACKAGE = Path(__file__).resolve().parent
#: Extension module per numba error model ("python": division by zero raises).
MODULES = {"python": "_aot_python", "numpy": "_aot_numpy"}


def _workload(folder: Path) -> None:
    """The commands whose kernels are compiled ahead of time."""
    from confaudit.cli import main

    def run(*argv: str) -> None:
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            status = main(list(argv))
        if status != 0:
            raise SystemExit(f"confaudit {' '.join(argv)}: exit {status}: {err.getvalue()}")

    logs = []
    for name in ("three-tank-KS.toml", "three-tank-KU.toml", "three-tank-KI.toml"):
        log = folder / f"{name}.mcap"
        run("record", name, "-o", str(log), "--steps", "3000", "--seed", "1")
        logs.append(log)
    for encoding in ("ros2", "json"):
        log = folder / f"ks-{encoding}.mcap"
        run(
            "record",
            "three-tank-KS.toml",
            "-o",
            str(log),
            "--steps",
            "3000",
            "--encoding",
            encoding,
        )
        logs.append(log)
    for i, log in enumerate(logs):
        out = folder / f"a{i}"
        run(
            "audit", str(log), "--json", f"{out}.json", "--report", f"{out}.md",
            "--rrd", f"{out}.rrd",
        )  # fmt: skip
    run(
        "audit",
        str(logs[0]),
        "--json",
        str(folder / "tap.json"),
        "--sensors",
        "0",
        "--actuators",
        "all",
    )
    for est in ("filter", "smoother"):
        run("audit", str(logs[1]), "--json", str(folder / f"{est}.json"), "--estimate", est)
    for name in ("three-tank-KS.toml", "three-tank-KU.toml", "three-tank-KI.toml"):
        run("check", name)


def _kernels() -> Iterator[_jit.Kernel[..., Any]]:
    seen: set[int] = set()
    for name, module in list(sys.modules.items()):
        if not name.startswith("confaudit"):
            continue
        for value in vars(module).values():
            if isinstance(value, _jit.Kernel) and id(value) not in seen:
                seen.add(id(value))
                yield value


@contextlib.contextmanager
def _export_flags(error_model: str) -> Iterator[None]:
    """pycc compiles every export with one ``Flags()``: make it the JIT's (nogil, error model)."""
    compiler: Any = importlib.import_module("numba.pycc.compiler")  # pycc is untyped
    original = compiler.Flags

    class Flags(original):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.release_gil = True
            self.error_model = error_model

    compiler.Flags = Flags
    try:
        yield
    finally:
        compiler.Flags = original


def _type_key(t: Any) -> object:
    """:func:`confaudit._jit.value_key` of the values numba types as ``t``."""
    from numba.core import types
    from numba.np import numpy_support

    if isinstance(t, types.Array):
        return (numpy_support.as_dtype(t.dtype), t.ndim, t.layout, not t.mutable)
    if isinstance(t, types.BaseTuple):
        cls = getattr(t, "instance_class", tuple)
        name = "" if cls is tuple else f"{cls.__module__}.{cls.__qualname__}"
        members: tuple[Any, ...] = t.types  # type: ignore[attr-defined]  # (every tuple type has them)
        return ("tuple", name, tuple(_type_key(m) for m in members))
    if isinstance(t, types.Boolean):
        return "bool"
    if isinstance(t, types.Integer | types.Float):
        return str(t)
    raise TypeError(t)


def _json_key(key: object) -> object:
    """A key as JSON holds it: tuples as lists, a dtype by its ``str``."""
    if isinstance(key, tuple):
        return [_json_key(k) for k in key]
    return key.str if isinstance(key, np.dtype) else key


def sources() -> dict[str, str]:
    """SHA-256 of every source file of the package, by path relative to it."""
    return {
        str(p.relative_to(PACKAGE)): _aotindex.file_digest(p) for p in sorted(PACKAGE.rglob("*.py"))
    }


def build() -> dict[str, Any]:
    """Run the workload, compile its kernel signatures, write the modules and the index."""
    pycc: Any = importlib.import_module("numba.pycc")  # untyped
    _aotindex.INDEX.unlink(missing_ok=True)
    os.environ[_aotindex.ENV] = "jit"
    with tempfile.TemporaryDirectory() as tmp:
        _workload(Path(tmp))
    exports: list[dict[str, Any]] = []
    ccs: dict[str, Any] = {}
    for k in sorted(_kernels(), key=lambda k: k.name):
        d = k._dispatcher
        if d is None:
            continue
        model = k.options.get("error_model", "python")
        cc = ccs.get(model)
        if cc is None:
            cc = ccs[model] = pycc.CC(MODULES[model])
            cc.output_dir = str(PACKAGE)
            cc.target_cpu = "host"
        for args in d.signatures:
            try:
                key = _json_key(tuple(_type_key(a) for a in args))
            except TypeError:
                continue  # an argument the call-time key does not describe: JIT only
            symbol = f"k{len(exports)}"
            cc.export(symbol, d.overloads[args].signature)(k.py_func)
            exports.append(
                {"kernel": k.name, "key": key, "module": MODULES[model], "symbol": symbol}
            )
    index: dict[str, Any] = {"modules": sorted(MODULES[m] for m in ccs), "exports": exports}
    try:
        for model, cc in ccs.items():
            with _export_flags(model), contextlib.redirect_stdout(io.StringIO()):
                cc.compile()
    except Exception as exc:  # no C compiler, say: the JIT runs every kernel, as before
        index = {"modules": [], "exports": [], "unavailable": f"{type(exc).__name__}: {exc}"}
    index["sources"] = sources()
    index["cpu"] = _aotindex.cpu_signature()
    write_text(_aotindex.INDEX, json.dumps(index, indent=1))
    return index


def main() -> None:
    began = time.perf_counter()
    index = build()
    if "unavailable" in index:
        print(
            f"kernels not compiled ahead of time ({index['unavailable']}): numba's JIT runs "
            "them, which costs about 0.4 s of every command's start-up"
        )
        return
    kernels = len({e["kernel"] for e in index["exports"]})
    print(
        f"compiled {len(index['exports'])} signatures of {kernels} kernels ahead of time "
        f"in {time.perf_counter() - began:.0f} s: {', '.join(index['modules'])}"
    )


if __name__ == "__main__":
    main()
