"""Child process that reads a ``.mat`` file with :func:`scipy.io.loadmat`.

scipy's MAT v5 reader is compiled code that is not memory-safe on hostile input: a
damaged file can crash the interpreter (a flipped array-flags byte was enough, found by
the hypothesis test of ``confaudit import``; cf. scipy issue #6072). So the parent
(:mod:`confaudit.logs.arrayfiles`) never calls ``loadmat`` itself: it runs this module as
``python -m confaudit.logs._matworker``, hands it the file's bytes on stdin, and reads back on
stdout an ``.npz`` archive (loaded with ``allow_pickle=False``) holding every plain
numeric array, plus a JSON manifest of all variables (name, shape, kind) under the key
:data:`MANIFEST`. A crash of the child is then just a refused file.

Exit status: 0 done; 3 unreadable file (one line on stderr); 4 a v7.3 (HDF5) file.
"""

from __future__ import annotations

import io
import json
import sys
from typing import Any

MANIFEST = "__confaudit_manifest__"
EXIT_UNREADABLE = 3
EXIT_V73 = 4


def _convert(data: bytes) -> bytes:
    import numpy as np
    import scipy.io

    content = scipy.io.loadmat(io.BytesIO(data), squeeze_me=False, mat_dtype=False)
    manifest: list[dict[str, Any]] = []
    arrays: dict[str, Any] = {}
    for i, (name, value) in enumerate(content.items()):
        if name.startswith("__"):
            continue
        if isinstance(value, np.ndarray):
            kind = value.dtype.kind
            entry = {"name": name, "shape": list(value.shape), "dtype": value.dtype.str}
            if kind in "biufc":
                key = f"a{i}"
                arrays[key] = value
                entry["key"] = key
            else:
                entry["kind"] = "cell or struct" if kind in "OV" else "text"
        else:
            entry = {"name": name, "shape": None, "dtype": type(value).__name__}
        manifest.append(entry)
    arrays[MANIFEST] = np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8)
    out = io.BytesIO()
    np.savez(out, **arrays)
    return out.getvalue()


def main() -> int:
    data = sys.stdin.buffer.read()
    try:
        payload = _convert(data)
    except NotImplementedError:  # scipy's answer to v7.3 files
        return EXIT_V73
    except Exception as exc:  # a damaged file raises any of several types
        text = " ".join(str(exc).split()) or type(exc).__name__
        print(text[:200], file=sys.stderr)
        return EXIT_UNREADABLE
    sys.stdout.buffer.write(payload)
    sys.stdout.buffer.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
