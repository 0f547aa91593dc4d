"""numba's cache of a kernel sees an edit of a kernel in another file that it calls.

numba stamps a cached kernel with its own file only, and links a callee's machine code
into the caller's: editing the callee's file alone would leave the caller's cached code
(and the callee's old arithmetic inside it) in use. ``confaudit._jit`` keys the cache on
every file the kernel's module reaches; here a caller in one file and its callee in
another, each process a fresh one with the same numba cache.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from confaudit import _jit

CALLER = """
from confaudit._jit import kernel
from pkgk import callee
from pkgk.callee import offset


@kernel()
def through_module(x):
    return callee.scale(x) + 0.5


@kernel()
def through_name(x):
    return offset(x) * 2.0
"""

CALLEE = """
from confaudit._jit import kernel


@kernel()
def scale(x):
    return x * {factor}


@kernel()
def offset(x):
    return x + {shift}
"""

SCRIPT = (
    "import sys, numba; from pkgk import caller; "
    "print(caller.through_module(1.0), caller.through_name(1.0))"
)


def _call(tmp: Path) -> tuple[float, float]:
    env = {
        **os.environ,
        _jit.ENV: "jit",
        "NUMBA_CACHE_DIR": str(tmp / "numba-cache"),
        "PYTHONPATH": os.pathsep.join([str(tmp), os.environ.get("PYTHONPATH", "")]),
        "PYTHONDONTWRITEBYTECODE": "1",
    }
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr
    a, b = out.stdout.split()
    return float(a), float(b)


def test_an_edit_of_a_called_kernel_in_another_file_is_seen(tmp_path: Path) -> None:
    pkg = tmp_path / "pkgk"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "caller.py").write_text(CALLER)
    (pkg / "callee.py").write_text(CALLEE.format(factor="3.0", shift="1.0"))
    assert _call(tmp_path) == (3.5, 4.0)
    assert list((tmp_path / "numba-cache").rglob("caller.through_module-*.nbi"))  # cached
    assert _call(tmp_path) == (3.5, 4.0)  # loaded from the cache
    (pkg / "callee.py").write_text(CALLEE.format(factor="5.0", shift="2.0"))
    assert _call(tmp_path) == (5.5, 6.0)  # the callee's edit reaches both callers


def test_the_files_a_kernel_depends_on() -> None:
    import confaudit.maths.estimators._replay_kernels as rk

    files = {Path(f).name for f in _jit.source_files(rk.__name__)}
    assert {"_replay_kernels.py", "_riccati_kernels.py"} <= files
    assert "_place_kernels.py" not in files
    assert len(_jit.sources_digest(rk.__name__)) == 64
