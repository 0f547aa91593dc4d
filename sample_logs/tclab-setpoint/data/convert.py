"""Convert upstream's ``tclab_cl.pickle`` into ``tclab_cl_augmented_pca.npz``: kept for the
record of how the archive beside this file was made, never run by the example or its tests.

The upstream file (rawlings-group/mlid_2024, ``data/tclab_cl.pickle``) is a pickle, which
can run code when loaded; this script is the one place that reads it, with an unpickler that
admits numpy arrays and nothing else, after checking the file's SHA-256. It keeps the first
experiment, ``Augmented PCA``, and the arrays the example uses, under flat names (the
upstream key in brackets): ``t``, ``y``, ``u``, ``ysp``, ``y0``, ``u0`` (the same), ``A``,
``B``, ``C``, ``Bd``, ``Cd``, ``K`` (``model.est.*``; ``K`` is the Kalman gain), ``Qs``,
``Rs`` (the same). Values, dtypes and shapes are unchanged. The archive is a plain ``.npz``
(numpy's ``.npy`` members in an uncompressed zip with fixed timestamps, so the same input
gives the same bytes), read with ``numpy.load(..., allow_pickle=False)``.

Usage: ``python convert.py PATH/TO/tclab_cl.pickle`` (writes the archive beside this file).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import pickle
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
UPSTREAM_SHA256 = "62ba50d4340f34eb51e347706d7297326d4b6a92aac738ea57b5a89823fc986b"
EXPERIMENT = "Augmented PCA"
OUT = HERE / "tclab_cl_augmented_pca.npz"
SAMPLES = ("t", "y", "u", "ysp", "y0", "u0")
DESIGN = ("A", "B", "C", "Bd", "Cd", "K")
WEIGHTS = ("Qs", "Rs")


class _ArraysOnly(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        # ndarrays pickle as numpy's _frombuffer and dtype; anything else could run code
        if name in ("_frombuffer", "dtype") and module in (
            "numpy",
            "numpy.core.numeric",
            "numpy._core.numeric",
        ):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                return super().find_class(module.replace("numpy.core", "numpy._core"), name)
        raise pickle.UnpicklingError(f"refusing {module}.{name}")


def arrays(pickled: bytes) -> dict[str, np.ndarray]:
    """The example's arrays of the first experiment, by their flat names."""
    digest = hashlib.sha256(pickled).hexdigest()
    if digest != UPSTREAM_SHA256:
        raise SystemExit(f"not the upstream file: SHA-256 {digest}")
    e = _ArraysOnly(io.BytesIO(pickled)).load()[EXPERIMENT]
    est = e["model"]["est"]
    picked = {k: e[k] for k in SAMPLES} | {k: est[k] for k in DESIGN} | {k: e[k] for k in WEIGHTS}
    for k, v in picked.items():
        if not isinstance(v, np.ndarray) or v.dtype.hasobject:
            raise SystemExit(f"{k}: not a plain array")
    return {k: np.ascontiguousarray(v) for k, v in picked.items()}


def write(path: Path, data: dict[str, np.ndarray]) -> None:
    """An ``.npz`` that :func:`numpy.load` reads, with no timestamp of the day it was made."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for k, v in data.items():
            info = zipfile.ZipInfo(f"{k}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with z.open(info, "w") as f:
                np.lib.format.write_array(f, v, allow_pickle=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pickle", type=Path, help="upstream data/tclab_cl.pickle")
    ap.add_argument("-o", "--out", type=Path, default=OUT)
    args = ap.parse_args()
    data = arrays(args.pickle.read_bytes())
    write(args.out, data)
    with np.load(args.out, allow_pickle=False) as back:
        for k, v in data.items():
            assert back[k].dtype == v.dtype and np.array_equal(back[k], v), k
    digest = hashlib.sha256(args.out.read_bytes()).hexdigest()
    print(f"{args.out.name}: {len(data)} arrays, SHA-256 {digest}")


if __name__ == "__main__":
    main()
