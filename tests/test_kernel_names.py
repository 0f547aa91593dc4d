"""Kernel modules and their numpy twins follow one naming pattern.

A module of numba kernels is ``_<topic>_kernels.py``; its plain-numpy twin, when it is a
module of its own, is ``_<topic>_numpy.py`` in the same folder. Checked on the file names
of the package, so that a module named another way (``kernels.py``, ``_topickernel.py``,
a twin without its kernels beside it) fails here.
"""

from __future__ import annotations

import re
from pathlib import Path

import confaudit

SRC = Path(confaudit.__file__).parent
KERNELS = re.compile(r"_[a-z0-9]+(?:_[a-z0-9]+)*_kernels\.py")
TWIN = re.compile(r"_([a-z0-9]+(?:_[a-z0-9]+)*)_numpy\.py")


def modules() -> list[Path]:
    return sorted(p for p in SRC.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_module_named_for_kernels_follows_the_pattern() -> None:
    # a name that ends in kernel(s) claims to hold kernels; cli/ modules are named after
    # their commands (``confaudit kernels``) and the build step holds none
    kernelish = [
        p for p in modules() if p.stem.endswith(("kernel", "kernels")) and p.parent.name != "cli"
    ]
    assert kernelish, "no kernel modules found: the pattern checks nothing"
    bad = [str(p.relative_to(SRC)) for p in kernelish if not KERNELS.fullmatch(p.name)]
    assert not bad, f"kernel modules not named _<topic>_kernels.py: {bad}"


def test_every_numpy_twin_sits_beside_its_kernels() -> None:
    twins = [p for p in modules() if p.name.endswith("_numpy.py")]
    assert twins, "no numpy twins found: the pattern checks nothing"
    bad = []
    for p in twins:
        m = TWIN.fullmatch(p.name)
        if m is None or not (p.parent / f"_{m.group(1)}_kernels.py").is_file():
            bad.append(str(p.relative_to(SRC)))
    assert not bad, f"numpy twins without _<topic>_kernels.py beside them: {bad}"


def test_the_pattern_rejects_the_other_spellings() -> None:
    for name in ("kernels.py", "tapkernels.py", "_placekernel.py", "_writekernels.py"):
        assert not KERNELS.fullmatch(name), name
    for name in ("reference.py", "tapreference.py", "_numpy.py"):
        assert not TWIN.fullmatch(name), name
    assert KERNELS.fullmatch("_tap_replay_kernels.py")
    assert TWIN.fullmatch("_tap_replay_numpy.py")
