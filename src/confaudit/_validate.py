"""The one validation helper for matrices: every check names the key it judges.

Modelled on scipy's ``linalg._solvers`` (one helper, clear messages). Keys are
written as they appear in a model file, e.g. ``plant.Sigma_v``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from confaudit.errors import ModelError
from confaudit.limits import check_dimension, check_entry_size

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Asymmetry tolerated in a covariance, relative to its largest entry.
SYMMETRY_RTOL = 1e-9
#: Negative eigenvalues tolerated in a PSD covariance, relative to its largest eigenvalue.
PSD_RTOL = 1e-10


def finite_rows(a: npt.NDArray[Any]) -> BoolArray:
    """``np.isfinite(a).all(axis=1)`` of a 2-D array, one column at a time.

    The audit asks this of every block, and numpy's reduction along a short last axis
    costs about fifteen times the column-wise ``&`` (0.19 s against 0.012 s for 10^7 rows of
    two columns).
    """
    ok = np.ones(a.shape[0], dtype=np.bool_)
    for j in range(a.shape[1]):
        ok &= np.isfinite(a[:, j])
    return ok


def any_rows(a: npt.NDArray[np.bool_]) -> BoolArray:
    """``a.any(axis=1)`` of a 2-D boolean array, one column at a time (:func:`finite_rows`)."""
    out = np.zeros(a.shape[0], dtype=np.bool_)
    for j in range(a.shape[1]):
        out |= a[:, j]
    return out


def frozen(array: npt.ArrayLike) -> FloatArray:
    """Return a float64 copy of ``array`` that cannot be written to."""
    out = np.array(array, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


def as_matrix(value: Any, key: str, rows: int | None = None, cols: int | None = None) -> FloatArray:
    """Coerce ``value`` to a finite float64 matrix of the given shape.

    A bare number is a 1x1 matrix; a flat list is a column when ``rows`` equals its
    length (and the matrix may be one column wide), else a row. ``None`` for
    ``rows``/``cols`` means any size.

    Raises
    ------
    ModelError
        Naming ``key``: non-numeric entries, ragged rows, NaN/inf, wrong shape.
    """
    arr = _numeric_array(value, key)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        n = arr.shape[0]
        if rows is not None and n == rows and (cols is None or cols == 1) and rows != 1:
            arr = arr.reshape(n, 1)
        elif cols is not None and n == cols:
            arr = arr.reshape(1, n)
        elif rows is not None and n == rows:
            arr = arr.reshape(n, 1)
        elif rows is None and cols is None:
            arr = arr.reshape(1, n)
        else:
            raise ModelError(
                f"{key}: a flat list of {n} numbers does not fit a "
                f"{_dims(rows)}x{_dims(cols)} matrix"
            )
    elif arr.ndim != 2:
        raise ModelError(
            f"{key}: expected a matrix (a list of rows), got {arr.ndim} nesting levels"
        )
    if arr.size == 0:
        raise ModelError(f"{key}: the matrix is empty")
    if (rows is not None and arr.shape[0] != rows) or (cols is not None and arr.shape[1] != cols):
        raise ModelError(
            f"{key}: expected shape {_dims(rows)}x{_dims(cols)}, got {arr.shape[0]}x{arr.shape[1]}"
        )
    return frozen(arr)


def as_vector(value: Any, key: str, length: int | None = None) -> FloatArray:
    """Coerce ``value`` (a number or a flat list) to a finite float64 vector."""
    arr = _numeric_array(value, key)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    elif arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    elif arr.ndim != 1:
        raise ModelError(f"{key}: expected a vector (a flat list of numbers)")
    if length is not None and arr.shape[0] != length:
        raise ModelError(f"{key}: expected {length} entries, got {arr.shape[0]}")
    return frozen(arr)


def as_covariance(value: Any, key: str, size: int, *, definite: bool = False) -> FloatArray:
    """Coerce ``value`` to a symmetric PSD (or PD) ``size``x``size`` covariance.

    Symmetry is judged relative to the largest entry; the returned matrix is the
    symmetric part, so later code may rely on exact symmetry.
    """
    if isinstance(value, list) and value and not isinstance(value[0], list) and size > 1:
        raise ModelError(
            f"{key}: a covariance must be written as a matrix (a list of {size} rows), "
            "not a flat list"
        )
    mat = np.array(as_matrix(value, key, size, size))
    scale = float(np.max(np.abs(mat)))
    asym = float(np.max(np.abs(mat - mat.T)))
    if asym > SYMMETRY_RTOL * max(scale, np.finfo(float).tiny):
        raise ModelError(
            f"{key}: not symmetric (largest |M - M^T| = {asym:.3g}, entries up to {scale:.3g})"
        )
    mat = 0.5 * (mat + mat.T)
    eig = np.linalg.eigvalsh(mat)
    top = float(max(np.max(np.abs(eig)), np.finfo(float).tiny))
    if definite:
        if eig[0] <= PSD_RTOL * top or scale == 0.0:
            raise ModelError(f"{key}: must be positive definite (smallest eigenvalue {eig[0]:.3g})")
    elif eig[0] < -PSD_RTOL * top:
        raise ModelError(f"{key}: not positive semi-definite (smallest eigenvalue {eig[0]:.3g})")
    return frozen(mat)


def as_positive_float(value: Any, key: str) -> float:
    """A finite number > 0 (booleans are not numbers here)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ModelError(f"{key}: expected a number, got {_kind(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise ModelError(f"{key}: must be a finite number > 0, got an integer too large") from None
    if not np.isfinite(out) or out <= 0.0:
        raise ModelError(f"{key}: must be a finite number > 0, got {value!r}")
    return out


def _numeric_array(value: Any, key: str) -> FloatArray:
    _check_entries(value, key, 0)
    try:
        arr = np.array(value, dtype=np.float64)
    except ValueError:
        raise ModelError(f"{key}: rows have different lengths") from None
    except OverflowError:
        raise ModelError(f"{key}: an integer entry is too large for a float") from None
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{key}: contains NaN or infinity")
    if arr.size:
        check_entry_size(float(np.max(np.abs(arr))), key)
    return arr


def _check_entries(value: Any, key: str, depth: int) -> None:
    """Entries are numbers, nested at most two deep, at most MAX_DIMENSION per level
    (judged before any array is allocated)."""
    if isinstance(value, list):
        if not value:
            raise ModelError(f"{key}: the list is empty")
        if depth >= 2:
            raise ModelError(f"{key}: expected a matrix (a list of rows), got deeper nesting")
        check_dimension(len(value), key)
        for item in value:
            _check_entries(item, key, depth + 1)
    elif isinstance(value, np.ndarray):
        if not np.issubdtype(value.dtype, np.number) or np.issubdtype(
            value.dtype, np.complexfloating
        ):
            raise ModelError(f"{key}: entries must be real numbers")
        for n in value.shape:
            check_dimension(n, key)
    elif isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ModelError(f"{key}: entries must be numbers, found {_kind(value)}")


def _kind(value: Any) -> str:
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _dims(n: int | None) -> str:
    return "n" if n is None else str(n)
