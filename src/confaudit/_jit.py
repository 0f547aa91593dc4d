"""Compiled kernels: one decorator, two ways to run them.

Every numba kernel of the package is declared with :func:`kernel` instead of
``numba.njit``. A call to it runs

* the same function compiled **ahead of time** (numba's ``pycc``, by
  :mod:`confaudit._aotbuild`, which ``make`` runs after installing) when the arguments
  have the types it was compiled for, so that a command starts without importing numba,
  setting up LLVM and loading cached kernels (about 0.4 s of every start, most of the
  start-up of ``confaudit audit`` on a small log);
* otherwise numba's JIT of the function (``cache=True``, ``nogil=True``), numba being
  imported on the first such call: an install without the compiled modules, arguments of
  other types, or sources changed since the build (the build records a hash of every
  source file of the package; one that differs retires the whole build, since a kernel
  inlines the kernels it calls and the constants it reads).

Both run the one source, so they give the same bits (``tests/test_jit.py`` holds them
to it). ``CONFAUDIT_KERNELS=jit`` in the environment turns the compiled module off.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Mapping
from typing import Any, Generic, ParamSpec, TypeVar

import numpy as np

from confaudit import _aotindex
from confaudit._aotindex import INDEX

Key = tuple[object, ...]
#: numpy's array flag bits (``ndarray.flags.num``): NPY_ARRAY_C_CONTIGUOUS, ...
_C_CONTIGUOUS, _F_CONTIGUOUS, _WRITEABLE = 0x1, 0x2, 0x400
P = ParamSpec("P")
R = TypeVar("R")


def value_key(value: object) -> object:
    """The numba type a value is typed as at a call, in a form comparable without numba.

    Follows ``numba.typeof``: an array by dtype, dimensions, layout (``C`` if
    C-contiguous, else ``F`` if Fortran-contiguous, else ``A``) and whether it is
    read-only; a Python ``int`` as ``int64`` (``uint64`` from 2**63); a tuple by its class
    (a named tuple's, the kernels' way of passing a system) and its members; ``None`` for
    anything else, which leaves the call to the JIT.
    """
    if isinstance(value, tuple):
        members = tuple(value_key(m) for m in value)
        if any(m is None for m in members):
            return None
        cls = type(value)
        return ("tuple", "" if cls is tuple else f"{cls.__module__}.{cls.__qualname__}", members)
    if isinstance(value, np.ndarray):
        # the flags' bits: one object fewer than their attributes (called per block)
        bits = value.flags.num
        layout = "C" if bits & _C_CONTIGUOUS else "F" if bits & _F_CONTIGUOUS else "A"
        return (value.dtype, value.ndim, layout, not bits & _WRITEABLE)
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        if -(2**63) <= value < 2**63:
            return "int64"
        return "uint64" if 0 <= value < 2**64 else None
    if isinstance(value, float):
        return "float64"
    if isinstance(value, np.generic) and not isinstance(value, np.void):
        return value.dtype.name
    return None


def signature_key(args: tuple[object, ...]) -> Key | None:
    """:func:`value_key` of each argument, or ``None`` if one has no key."""
    keys = tuple([value_key(a) for a in args])
    return None if any(k is None for k in keys) else keys


class Kernel(Generic[P, R]):
    """A kernel: its Python function, its numba options, and how a call is run.

    Parameters
    ----------
    py_func
        The function, in numba's subset of Python.
    options
        Options of ``numba.njit`` beyond ``cache`` and ``nogil`` (``error_model``,
        ``inline``).
    """

    def __init__(self, py_func: Callable[P, R], options: Mapping[str, str]) -> None:
        self.py_func = py_func
        self.options = dict(options)
        self.name = f"{py_func.__module__}.{py_func.__qualname__}"
        self.__doc__ = py_func.__doc__
        self.__name__ = py_func.__name__
        self.__wrapped__ = py_func
        self._exports: dict[Key, Callable[..., Any]] | None = None
        self._dispatcher: Any = None

    def __repr__(self) -> str:
        return f"Kernel({self.name})"

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R:
        exports = self._exports
        if exports is None:
            exports = self._exports = compiled_exports().get(self.name, {})
        if exports and not kwargs:
            key = signature_key(args)
            if key is not None:
                compiled = exports.get(key)
                if compiled is not None:
                    result: R = compiled(*args)
                    return result
        jitted: R = self.dispatcher()(*args, **kwargs)
        return jitted

    def dispatcher(self) -> Any:
        """numba's JIT dispatcher of the function (imports numba on first use)."""
        if self._dispatcher is None:
            import numba

            _teach_numba()
            njit: Any = numba.njit
            self._dispatcher = njit(cache=True, nogil=True, **self.options)(self.py_func)
        return self._dispatcher


def kernel(**options: str) -> Callable[[Callable[P, R]], Kernel[P, R]]:
    """Declare a numba kernel (``@kernel()`` where one would write ``@numba.njit(...)``)."""

    def wrap(func: Callable[P, R]) -> Kernel[P, R]:
        return Kernel(func, options)

    return wrap


@functools.cache
def _teach_numba() -> None:
    """Let numba type a :class:`Kernel` called inside a kernel as its JIT dispatcher."""
    from numba.core import types
    from numba.extending import typeof_impl

    def _typeof_kernel(val: Kernel[..., Any], c: object) -> object:
        return types.Dispatcher(val.dispatcher())

    typeof_impl.register(Kernel)(_typeof_kernel)


def _as_key(value: object) -> object:
    """A key read back from JSON: its lists as tuples again, an array's dtype a dtype."""
    if isinstance(value, list):
        if len(value) == 4 and isinstance(value[0], str) and isinstance(value[1], int):
            return (np.dtype(value[0]), value[1], value[2], value[3])
        return tuple(_as_key(v) for v in value)
    return value


@functools.cache
def compiled_exports() -> dict[str, dict[Key, Callable[..., Any]]]:
    """The ahead-of-time exports by kernel name and :func:`signature_key`.

    Empty (every call goes to the JIT) when there is no build, ``CONFAUDIT_KERNELS=jit``
    is set, the build is of other sources, or its modules do not load.
    """
    index, _ = _aotindex.read_index(INDEX)
    if index is None:
        return {}
    try:
        modules = {name: importlib.import_module(f"confaudit.{name}") for name in index["modules"]}
        table: dict[str, dict[Key, Callable[..., Any]]] = {}
        for entry in index["exports"]:
            key = _as_key(entry["key"])
            fn = getattr(modules[entry["module"]], entry["symbol"])
            if isinstance(key, tuple):
                table.setdefault(entry["kernel"], {})[key] = fn
    except (ValueError, KeyError, TypeError, ImportError, AttributeError):
        return {}
    return table
