"""The distributions: an sdist from the repository's files, then the wheel from that sdist.

As ``python -m build`` does, but with setuptools' PEP 517 backend called directly (in a
subprocess, from a copy of the tracked files, so nothing is written into the work tree
and nothing is downloaded). The wheel must carry the PEP 639 licence metadata and both
licence texts, the bundled models and ``py.typed``.
"""

from __future__ import annotations

import email.parser
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

from confaudit._version import __version__
from confaudit.model.file import BUNDLED_MODELS

REPO = Path(__file__).resolve().parents[1]
LICENCES = ("LICENSE", "sample_logs/tclab/data/LICENSE.txt")

pytestmark = pytest.mark.slow


def _copy_of_the_repository(dest: Path) -> Path:
    """The files a clone has (tracked, plus new ones not ignored), symlinks as symlinks."""
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        check=True,
    ).stdout
    root = dest / "confaudit-src"
    for name in sorted({n for n in out.decode().split("\0") if n}):
        src = REPO / name
        if not (src.is_file() or src.is_symlink()):
            continue  # deleted in the work tree, not yet in the index
        target = root / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, target, follow_symlinks=False)
    return root


def _backend(hook: str, source: Path, out: Path) -> Path:
    """Call ``setuptools.build_meta.<hook>(out)`` in a fresh interpreter inside ``source``."""
    code = (
        "import sys, setuptools, setuptools.build_meta as b\n"
        "major = int(setuptools.__version__.split('.')[0])\n"
        "assert major >= 77, f'setuptools {setuptools.__version__} < 77 (pyproject pins >= 77)'\n"
        f"print(b.{hook}(sys.argv[1]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, str(out)],
        cwd=source,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return out / done.stdout.strip().splitlines()[-1]


def _metadata(text: str) -> email.message.Message:
    return email.parser.Parser().parsestr(text)


@pytest.fixture(scope="module")
def dists(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("dist")
    source = _copy_of_the_repository(tmp)
    (tmp / "out").mkdir()
    sdist = _backend("build_sdist", source, tmp / "out")
    with tarfile.open(sdist) as tar:
        tar.extractall(tmp / "unpacked", filter="data")
    (unpacked,) = (tmp / "unpacked").iterdir()
    wheel = _backend("build_wheel", unpacked, tmp / "out")
    return {"sdist": sdist, "unpacked": unpacked, "wheel": wheel}


def test_sdist_holds_the_sources_the_contract_and_the_licences(dists: dict[str, Path]) -> None:
    root = dists["unpacked"]
    assert dists["sdist"].name == f"confaudit-{__version__}.tar.gz"
    for name in (
        *LICENCES,
        "CITATION.cff",
        "README.md",
        "pyproject.toml",
        "docs/README.md",
        "docs/json.md",
        "sample_logs/tclab/data/DataOfTCLabForDetectorTuning.mat",
        "sample_logs/tclab/data/README.md",
        "src/confaudit/py.typed",
        *(f"src/confaudit/model/bundled/{m}" for m in BUNDLED_MODELS),
    ):
        assert (root / name).is_file(), name
    meta = _metadata((root / "PKG-INFO").read_text())
    assert meta["License-Expression"] == "MIT"
    assert sorted(meta.get_all("License-File") or []) == sorted(LICENCES)


def test_wheel_metadata_licence_models_and_types(dists: dict[str, Path]) -> None:
    wheel = dists["wheel"]
    assert wheel.name == f"confaudit-{__version__}-py3-none-any.whl"
    info = f"confaudit-{__version__}.dist-info"
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        meta = _metadata(zf.read(f"{info}/METADATA").decode())
        entry_points = zf.read(f"{info}/entry_points.txt").decode()
        licences = {n: zf.read(n) for n in names if n.startswith(f"{info}/licenses/")}
    assert meta["Name"] == "confaudit" and meta["Version"] == __version__
    assert meta["License-Expression"] == "MIT"
    assert sorted(meta.get_all("License-File") or []) == sorted(LICENCES)
    assert sorted(licences) == sorted(f"{info}/licenses/{n}" for n in LICENCES)
    for n in LICENCES:
        assert licences[f"{info}/licenses/{n}"] == (REPO / n).read_bytes()
    classifiers = meta.get_all("Classifier") or []
    assert "Typing :: Typed" in classifiers and "Topic :: Security" in classifiers
    assert not [c for c in classifiers if c.startswith("License ::")]  # PEP 639: the expression
    urls = dict(u.split(", ", 1) for u in meta.get_all("Project-URL") or [])
    assert {"Homepage", "Documentation", "Issues"} <= set(urls)
    assert meta["Requires-Python"] == ">=3.11"
    assert "confaudit = confaudit.cli:main" in entry_points
    assert "confaudit/py.typed" in names
    bundled = {n.rsplit("/", 1)[1] for n in names if n.startswith("confaudit/model/bundled/")}
    assert bundled == set(BUNDLED_MODELS)
    # the package only: no tests, sample logs or data in the wheel
    assert all(n.startswith(("confaudit/", f"{info}/")) for n in names), names
