"""Kernels: one decorator, two ways to run them.

Every numba kernel of the package is declared with :func:`kernel` instead of
``numba.njit``. A call runs the one Python source either

* **compiled** by numba's JIT (``cache=True``, ``nogil=True``): the first call at a new
  signature compiles it (seconds) and numba caches the machine code on disk (``__pycache__``
  beside the source, or numba's user-wide cache when that is not writable, or
  ``NUMBA_CACHE_DIR``), so later processes load it; or
* **interpreted**: the same function called as plain Python on numpy arrays, without
  importing numba, at a cost of about half a millisecond a sample of an audit.

The kernels are written so that both give the same bits (the same operations in the same
order, IEEE arithmetic, no reassociation: ``tests/test_jit.py`` holds the audit JSON of the
two to equality), so which way one call runs never changes a result and the two may mix
within one run. ``CONFAUDIT_KERNELS`` chooses:

``auto`` (the default)
    compiled once ``confaudit kernels --build`` has compiled and cached the kernels for
    this installation (:func:`build_stamp`); before that, interpreted while the run's
    interpreted kernels have used under :data:`BUDGET_S` seconds of CPU and no call has an
    array of :data:`LARGE` elements or more, compiled from then on. A small log is thus
    audited at once after a plain ``pip install``, without numba's compilation, and a large
    one pays for the compilation once;
``jit``
    always compiled (the test suite runs so);
``python``
    always interpreted.
"""

from __future__ import annotations

import functools
import hashlib
import os
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Generic, Literal, ParamSpec, TypeVar

from confaudit._version import __version__

P = ParamSpec("P")
R = TypeVar("R")
Mode = Literal["auto", "jit", "python"]

#: The environment variable that chooses how kernels run (:data:`Mode`).
ENV = "CONFAUDIT_KERNELS"
MODES: tuple[Mode, ...] = ("auto", "jit", "python")
#: CPU seconds of interpreted kernels after which ``auto`` compiles (about 4000 samples
#: of an audit: a small log never reaches it, a large one loses at most this much).
BUDGET_S = 2.0


class _State:
    """How this process runs its kernels (shared by every thread)."""

    compiled = False  # auto: the switch to compiled kernels has happened
    spent = 0.0  # CPU seconds of interpreted top-level kernel calls so far
    #: called once, before the first compilation ``auto`` decides on (the CLI says so)
    on_compile: Callable[[], None] | None = None


_local = threading.local()


def mode() -> Mode:
    """The mode ``CONFAUDIT_KERNELS`` asks for (``auto`` when unset or unknown)."""
    value = os.environ.get(ENV, "auto")
    return value if value in MODES else "auto"


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "confaudit"


def build_stamp() -> Path:
    """The file ``confaudit kernels --build`` writes once the kernels are compiled and cached.

    One per installation and numba cache: its name hashes the package's folder, confaudit's
    version and ``NUMBA_CACHE_DIR``, so a stamp is never read for another installation's
    cache. numba invalidates a cached kernel by itself when its source file changes.
    """
    where = (
        f"{Path(__file__).resolve().parent}|{__version__}|{os.environ.get('NUMBA_CACHE_DIR', '')}"
    )
    digest = hashlib.sha256(where.encode()).hexdigest()[:16]
    return _cache_dir() / f"kernels-{digest}.built"


@functools.cache
def _built() -> bool:
    return build_stamp().is_file()


def _switch_to_compiled() -> None:
    if not _State.compiled:
        _State.compiled = True
        hook = _State.on_compile
        if hook is not None and not _built():
            hook()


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
        self._dispatcher: Any = None
        REGISTRY.append(self)

    def __repr__(self) -> str:
        return f"Kernel({self.name})"

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R:
        if getattr(_local, "depth", 0):
            # called by an interpreted kernel: interpreted too, as one call
            return self.py_func(*args, **kwargs)
        how = mode()
        if how == "jit" or (how == "auto" and (_State.compiled or _built())):
            return self.compiled(*args, **kwargs)
        if how == "auto" and _State.spent >= BUDGET_S:
            _switch_to_compiled()
            return self.compiled(*args, **kwargs)
        return self.interpreted(*args, **kwargs)

    def interpreted(self, *args: P.args, **kwargs: P.kwargs) -> R:
        """The call as plain Python (kernels it calls are interpreted too)."""
        _local.depth = getattr(_local, "depth", 0) + 1
        began = time.thread_time()
        try:
            if self.options.get("error_model") == "numpy":
                # numba's error model "numpy": a division by zero gives inf or nan quietly
                import numpy as np

                with np.errstate(all="ignore"):
                    return self.py_func(*args, **kwargs)
            return self.py_func(*args, **kwargs)
        finally:
            _local.depth -= 1
            if not _local.depth:
                _State.spent += time.thread_time() - began

    def compiled(self, *args: P.args, **kwargs: P.kwargs) -> R:
        """The call through numba's JIT (compiled or loaded from the cache on first use)."""
        result: R = self.dispatcher()(*args, **kwargs)
        return result

    def dispatcher(self) -> Any:
        """numba's JIT dispatcher of the function (imports numba on first use)."""
        if self._dispatcher is None:
            import numba

            _teach_numba()
            njit: Any = numba.njit
            self._dispatcher = njit(cache=True, nogil=True, **self.options)(self.py_func)
        return self._dispatcher


#: Every kernel declared so far, in declaration order (``confaudit kernels`` reads it).
REGISTRY: list[Kernel[..., Any]] = []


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


def status() -> str:
    """One line: how the kernels run here (``confaudit --version``)."""
    how = mode()
    if how == "jit":
        return f"compiled by numba's JIT and cached ({ENV}=jit)"
    if how == "python":
        return f"interpreted as plain Python ({ENV}=python)"
    if _built():
        return "compiled by numba's JIT, cached by `confaudit kernels --build`"
    return (
        "not compiled yet: small logs run them as plain Python, larger ones compile them "
        "on first use (about a minute, once); `confaudit kernels --build` compiles them now"
    )


def compiled_kernels() -> list[Kernel[..., Any]]:
    """The kernels of :data:`REGISTRY` that this process has compiled (or loaded)."""
    return [k for k in REGISTRY if k._dispatcher is not None and k._dispatcher.signatures]
