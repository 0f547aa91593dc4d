"""Read the array files an auditor is handed: MATLAB ``.mat``, numpy ``.npz``, ``.csv``.

Untrusted input: files are parsed, never executed or unpickled.

* ``.mat`` (MATLAB v4 and v5/v6/v7) by :func:`scipy.io.loadmat`, run in a child
  process because it can crash on damaged files (:mod:`confaudit.logs._matworker`); v7.3
  files are HDF5 containers, which scipy does not read: they are refused with the advice
  to save with ``-v7``.
* ``.npz`` by :func:`numpy.load` with ``allow_pickle=False``: a member holding Python
  objects is refused, not unpickled; a pickle renamed ``.npz`` is refused before numpy
  sees it.
* ``.csv``: the first row names the columns; each further row is one sample; an empty
  cell is a missing value (NaN); each column is a 1-D array.

Every problem is one :class:`~confaudit.errors.ImportDataError` naming the file and
what is wrong; no other exception escapes for any file content. No mathematics here.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from confaudit._files import read_regular
from confaudit.errors import ImportDataError
from confaudit.logs import _matworker

FileKind = Literal["mat", "npz", "csv"]
RawArray = npt.NDArray[Any]

#: File name extension -> kind.
EXTENSIONS: dict[str, FileKind] = {".mat": "mat", ".npz": "npz", ".csv": "csv"}
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"
#: Seconds the .mat reader (a child process) may take.
MAT_TIMEOUT = 120.0
#: Names listed in a "not found" message before the list is cut short.
_LIST_NAMES = 20


@dataclass(frozen=True, eq=False)
class ArrayFile:
    """An array file, parsed: its named arrays (loaded on request) and what it was.

    ``names`` are in file order; ``shapes`` give each one's shape (``None`` when it is
    not an ordinary array, e.g. a MATLAB struct). :meth:`array` loads one by name.
    """

    name: str
    kind: FileKind
    sha256: str
    size: int
    names: tuple[str, ...]
    shapes: dict[str, tuple[int, ...] | None]
    _load: Callable[[str], RawArray]

    def array(self, name: str) -> RawArray:
        """The array called ``name`` (a csv column is 1-D).

        Raises
        ------
        ImportDataError
            When there is no such array (the message lists what the file has) or it
            cannot be loaded without unpickling.
        """
        if name not in self.shapes:
            what = "column" if self.kind == "csv" else "array"
            raise ImportDataError(
                f"{self.name}: no {what} named {name!r} (the file has: {self.listing()})"
            )
        return self._load(name)

    def listing(self) -> str:
        """The file's names with their shapes, cut short after a few dozen."""
        parts = []
        for n in self.names[:_LIST_NAMES]:
            shape = self.shapes[n]
            if self.kind == "csv" or shape is None:
                parts.append(n)
            else:
                parts.append(f"{n} ({' x '.join(map(str, shape)) or 'scalar'})")
        more = len(self.names) - _LIST_NAMES
        return ", ".join(parts) + (f", and {more} more" if more > 0 else "") if parts else "nothing"


def read_array_file(path: str | os.PathLike[str]) -> ArrayFile:
    """Read the file at ``path`` (kind from its extension: ``.mat``, ``.npz``, ``.csv``)."""
    p = Path(path)
    kind = EXTENSIONS.get(p.suffix.lower())
    if kind is None:
        known = ", ".join(EXTENSIONS)
        shown = repr(p.suffix) if p.suffix else "no extension"
        raise ImportDataError(f"{p.name}: unknown file type ({shown}); confaudit reads {known}")
    data = read_regular(p, "array file", ImportDataError)
    return parse_array_bytes(data, kind, p.name)


def parse_array_bytes(data: bytes, kind: FileKind, name: str = "<data>") -> ArrayFile:
    """Parse the bytes of an array file of the given kind (see module docstring)."""
    if not data:
        raise ImportDataError(f"{name}: the file is empty")
    sha = hashlib.sha256(data).hexdigest()
    if kind == "mat":
        names, shapes, load = _mat(data, name)
    elif kind == "npz":
        names, shapes, load = _npz(data, name)
    else:
        names, shapes, load = _csv(data, name)
    return ArrayFile(name, kind, sha, len(data), names, shapes, load)


_Parsed = tuple[tuple[str, ...], dict[str, tuple[int, ...] | None], Callable[[str], RawArray]]


def _mat(data: bytes, name: str) -> _Parsed:
    import scipy.io.matlab

    if data.startswith(_HDF5_SIGNATURE) or data[512:520] == _HDF5_SIGNATURE:
        raise _v73(name)
    try:
        major, _ = scipy.io.matlab.matfile_version(io.BytesIO(data))
    except Exception:  # scipy raises MatReadError, ValueError, ... on foreign bytes
        raise ImportDataError(f"{name}: not a MATLAB .mat file") from None
    if major == 2:
        raise _v73(name)
    # loadmat is not memory-safe on damaged files: it runs in a child (see _matworker)
    try:
        child = subprocess.run(
            [sys.executable, "-m", "confaudit.logs._matworker"],
            input=data,
            capture_output=True,
            timeout=MAT_TIMEOUT,
            check=False,
        )
    except subprocess.TimeoutExpired:
        raise ImportDataError(
            f"{name}: reading the .mat file took longer than {MAT_TIMEOUT:g} s"
        ) from None
    except OSError as exc:
        raise ImportDataError(f"{name}: cannot start the .mat reader ({exc})") from None
    if child.returncode == _matworker.EXIT_V73:
        raise _v73(name)
    if child.returncode != 0:
        if child.returncode < 0:
            why = f"the MATLAB reader crashed on it, signal {-child.returncode}"
        else:
            lines = child.stderr.decode("utf-8", "replace").strip().splitlines()
            why = lines[-1] if lines else f"exit status {child.returncode}"
        raise ImportDataError(f"{name}: damaged or unreadable .mat file ({_brief_text(why)})")
    try:
        archive = np.load(io.BytesIO(child.stdout), allow_pickle=False)
        manifest = json.loads(bytes(archive[_matworker.MANIFEST]).decode())
        arrays = {e["name"]: archive[e["key"]] for e in manifest if "key" in e}
    except Exception as exc:  # the child's output is ours, but stay one line whatever happens
        raise ImportDataError(
            f"{name}: the .mat reader gave no usable output ({_brief(exc)})"
        ) from None
    shapes = {e["name"]: None if e["shape"] is None else tuple(e["shape"]) for e in manifest}
    other = {e["name"]: e for e in manifest if "key" not in e}

    def load(var: str) -> RawArray:
        if var in arrays:
            return np.asarray(arrays[var])
        entry = other[var]
        kind = entry.get("kind", entry["dtype"])
        raise ImportDataError(f"{name}: array {var!r} is not numeric (a MATLAB {kind})")

    return tuple(e["name"] for e in manifest), shapes, load


def _v73(name: str) -> ImportDataError:
    return ImportDataError(
        f"{name}: MATLAB v7.3 (HDF5) .mat files are not supported; in MATLAB save it "
        "with -v7, e.g. save('data.mat', 'y', 'xc', '-v7')"
    )


def _npz(data: bytes, name: str) -> _Parsed:
    if data.startswith(_NPY_MAGIC):
        raise ImportDataError(f"{name}: a single .npy array, not a .npz archive (np.savez)")
    if not data.startswith(_ZIP_MAGIC):
        if data[:1] == b"\x80":
            raise ImportDataError(
                f"{name}: a Python pickle, not a .npz archive; confaudit never unpickles files"
            )
        raise ImportDataError(f"{name}: not a .npz archive (a zip of .npy files)")
    try:
        archive = np.load(io.BytesIO(data), allow_pickle=False)
        files = list(archive.files)
    except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError, EOFError, ...
        raise ImportDataError(
            f"{name}: damaged or unreadable .npz archive ({_brief(exc)})"
        ) from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ImportDataError(f"{name}: not a .npz archive")

    def load(member: str) -> RawArray:
        try:
            value = archive[member]
        except Exception as exc:  # ValueError, BadZipFile, zlib.error, EOFError, ...
            if isinstance(exc, ValueError) and "pickle" in str(exc):
                raise ImportDataError(
                    f"{name}: array {member!r} holds Python objects (pickled data), which "
                    "confaudit does not load"
                ) from None
            raise ImportDataError(
                f"{name}: array {member!r} is unreadable ({_brief(exc)})"
            ) from None
        if not isinstance(value, np.ndarray):  # numpy hands back the bytes of a non-.npy member
            raise ImportDataError(f"{name}: member {member!r} is not a .npy array")
        return value

    return tuple(files), dict.fromkeys(files), load


def _csv(data: bytes, name: str) -> _Parsed:
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ImportDataError(f"{name}: not UTF-8 text (byte {exc.start})") from None
    try:
        rows = [(i, r) for i, r in enumerate(csv.reader(io.StringIO(text, newline="")), 1) if r]
    except csv.Error as exc:
        raise ImportDataError(f"{name}: not a readable csv file ({exc})") from None
    if not rows:
        raise ImportDataError(f"{name}: the file holds no rows")
    _, header = rows[0]
    header = [h.strip() for h in header]
    if all(_is_number(h) for h in header):
        raise ImportDataError(
            f"{name}: the first row holds numbers, not column names; a csv needs a header "
            "row naming its columns"
        )
    for j, h in enumerate(header, 1):
        if not h:
            raise ImportDataError(f"{name}: column {j} of the header row has no name")
    seen: dict[str, int] = {}
    for j, h in enumerate(header, 1):
        if h in seen:
            raise ImportDataError(
                f"{name}: column name {h!r} appears twice in the header (columns {seen[h]} and {j})"
            )
        seen[h] = j
    body = rows[1:]
    if not body:
        raise ImportDataError(f"{name}: the header row is not followed by any data row")
    width = len(header)
    values = np.empty((len(body), width))
    for r, (line, row) in enumerate(body):
        if len(row) != width:
            raise ImportDataError(
                f"{name}: line {line} has {len(row)} fields but the header names {width} columns"
            )
        for j, cell in enumerate(row):
            values[r, j] = _cell(cell, name, line, header[j])
    columns = {h: values[:, j] for j, h in enumerate(header)}
    shapes: dict[str, tuple[int, ...] | None] = {h: (len(body),) for h in header}
    return tuple(header), shapes, columns.__getitem__


def _cell(cell: str, name: str, line: int, column: str) -> float:
    s = cell.strip()
    if not s:
        return float("nan")  # an empty cell is a missing value
    try:
        return float(s)
    except ValueError:
        shown = s if len(s) <= 30 else s[:27] + "..."
        raise ImportDataError(
            f"{name}: line {line}, column {column!r}: {shown!r} is not a number"
        ) from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _shape(value: Any) -> tuple[int, ...] | None:
    return tuple(int(d) for d in value.shape) if isinstance(value, np.ndarray) else None


def _brief(exc: BaseException) -> str:
    return _brief_text(str(exc) or type(exc).__name__)


def _brief_text(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= 120 else text[:117] + "..."
