"""Fuzz: the array importers (.mat, .npz, .csv) behind ``confaudit import``.

Valid files cut and bit-flipped, CSV text built by hypothesis (any characters, quotes,
huge and non-finite numbers, ragged rows, BOMs, NUL bytes), and files that carry pickles:
an ``.npz`` whose member is a pickled object array or a bare pickle, a pickle renamed
``.mat``. Every pickle here would create a canary file if it were ever unpickled. The
contract: an :class:`ArrayFile` or one one-line :class:`ImportDataError`; loading a named
array gives an array or that error; the canary never appears; through the command line,
exit 0 or exit 2 with one clean line, the input untouched.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.io
from hypothesis import given
from hypothesis import strategies as st

from confaudit.errors import ImportDataError
from confaudit.logs.arrayfiles import FileKind, parse_array_bytes
from hostile_fixtures import case_deadline, cases, fuzz_settings, rng, run_cli


class Canary:
    """Unpickling this creates ``path`` (so a test can tell that it happened)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (str(self.path), "w"))


def parse_all(data: bytes, kind: FileKind) -> None:
    """Parse, then load every array the file names: results or ImportDataError only."""
    try:
        with case_deadline(150, f"parse {kind}"):
            f = parse_array_bytes(data, kind, "fuzzed")
            for name in f.names:
                try:
                    a = f.array(name)
                except ImportDataError as exc:
                    assert "\n" not in str(exc)  # noqa: PT017 (any input: only the type is fixed)
                    continue
                assert isinstance(a, np.ndarray)
    except ImportDataError as exc:
        assert "\n" not in str(exc), str(exc)  # noqa: PT017 (any input: only the type is fixed)


def _npz(**arrays: Any) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _mat(**arrays: Any) -> bytes:
    buf = io.BytesIO()
    scipy.io.savemat(buf, arrays)
    return buf.getvalue()


def _csv() -> bytes:
    t = np.arange(20) * 0.5
    rows = ["t,y1,y2"] + [f"{a},{np.sin(a)},{np.cos(a)}" for a in t]
    return ("\n".join(rows) + "\n").encode()


VALID: dict[FileKind, bytes] = {
    "npz": _npz(y=np.arange(40.0).reshape(20, 2), xc=np.ones((20, 1))),
    "mat": _mat(y=np.arange(40.0).reshape(20, 2), xc=np.ones((20, 1))),
    "csv": _csv(),
}


def test_pickles_are_never_unpickled(tmp_path: Path) -> None:
    canary = tmp_path / "unpickled"
    obj = np.array([Canary(canary), 1.0], dtype=object)
    member = io.BytesIO()
    np.save(member, obj, allow_pickle=True)
    raw_pickle = pickle.dumps(Canary(canary))
    zipped = io.BytesIO()
    with zipfile.ZipFile(zipped, "w") as z:
        z.writestr("y.npy", member.getvalue())
        z.writestr("p.npy", raw_pickle)
        z.writestr("q", raw_pickle)
    files: list[tuple[bytes, FileKind, str]] = [
        (zipped.getvalue(), "npz", "y"),
        (zipped.getvalue(), "npz", "p"),
        (raw_pickle, "mat", "y"),
        (member.getvalue(), "mat", "y"),
        (raw_pickle, "npz", "y"),
        (raw_pickle, "csv", "y"),
    ]
    for data, kind, name in files:
        parse_all(data, kind)
        path = tmp_path / f"evil.{kind}"
        path.write_bytes(data)
        args = ["import", path, "-o", tmp_path / "x.mcap", "--y", name, "--sample-time", "1"]
        assert run_cli([*args, "--force"], [path]).status == 2
        assert not canary.exists(), f"a pickle in a .{kind} was unpickled"


@pytest.mark.parametrize("kind", ["npz", "csv", "mat"])
def test_cut_and_flipped_array_files(kind: FileKind) -> None:
    g = rng({"npz": 5, "csv": 6, "mat": 7}[kind])
    valid = VALID[kind]
    n = cases(30 if kind == "mat" else 300)  # a .mat is read by a child process
    for _ in range(n):
        buf = bytearray(valid)
        if g.random() < 0.5:
            del buf[int(g.integers(0, len(buf))) :]
        for _ in range(int(g.integers(0, 4))):
            if buf:
                buf[int(g.integers(0, len(buf)))] ^= int(g.integers(1, 256))
        parse_all(bytes(buf), kind)


cells = st.one_of(
    st.text(max_size=8),
    st.sampled_from(
        ["1e309", "-1e309", "nan", "inf", "1" + "0" * 400, "", '"1,2"', "\x00", "0x1f"]
    ),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


@fuzz_settings(400)
@given(
    st.lists(st.lists(cells, min_size=1, max_size=5), min_size=1, max_size=12),
    st.sampled_from([",", ";", "\t"]),
    st.sampled_from(["\n", "\r\n", "\r"]),
    st.booleans(),
)
def test_generated_csv_text(rows: list[list[str]], sep: str, end: str, bom: bool) -> None:
    text = end.join(sep.join(r) for r in rows) + end
    data = (b"\xef\xbb\xbf" if bom else b"") + text.encode("utf-8", "surrogatepass")
    parse_all(data, "csv")


@fuzz_settings(25)
@given(st.binary(max_size=400), st.sampled_from(["npz", "csv", "mat"]))
def test_import_command_on_junk(
    tmp_path_factory: pytest.TempPathFactory, blob: bytes, kind: str
) -> None:
    d = tmp_path_factory.mktemp("junk")
    path = d / f"junk.{kind}"
    path.write_bytes(VALID[kind][:16] + blob)  # type: ignore[index]
    run_cli(["import", path, "-o", d / "x.mcap", "--y", "y", "--sample-time", "1"], [path])
