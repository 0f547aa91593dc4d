"""Kernels: one decorator, three ways to run them.

Every numba kernel of the package is declared with :func:`kernel` instead of
``numba.njit``. A call runs either

* **compiled** by numba's JIT (``cache=True``, ``nogil=True``): the first call at a new
  signature compiles it (seconds) and numba caches the machine code on disk (``__pycache__``
  beside the source, or numba's user-wide cache when that is not writable, or
  ``NUMBA_CACHE_DIR``), so later processes load it; or
* **interpreted**: the kernel's *twin* when it has one (:meth:`Kernel.twin`: the same
  computation written with numpy's whole-array operations or plain Python floats),
  otherwise the kernel's own source called as plain Python on numpy arrays; neither
  imports numba. An audit's interpreted kernels cost about 60 microseconds a sample with
  the twins (about 700 with the sources alone).

Kernel source, twin and machine code give the same bits (the same IEEE operations in the
same order, no reassociation, no fused multiply-add: ``tests/test_jit.py`` and
``tests/test_kernel_twins.py`` hold them to equality), so which way one call runs never
changes a result and the ways may mix within one run. ``CONFAUDIT_KERNELS`` chooses:

``auto`` (the default)
    interpreted while the input is small, compiled once it is not. Before
    ``confaudit kernels --build`` has compiled and cached the kernels for this
    installation (:func:`build_stamp`), "small" means: the run's interpreted kernels have
    used under :data:`BUDGET_S` CPU seconds (compiling would cost about 30). After it,
    loading the cached machine code still costs numba's import and set-up (about 0.7
    CPU-s), so a call switches to compiled kernels as soon as the input is known to hold
    :data:`LARGE_INPUT` bytes or more (:func:`expect_input`: the log's size), one of its
    arrays holds :data:`LARGE`, or the interpreted kernels have used
    :data:`BUILT_BUDGET_S`. A small log is thus audited without importing numba, and a
    large one pays for numba once;
``jit``
    always compiled (the test suite runs so);
``python``
    always interpreted.

numba's own cache sees an edit of the file a kernel is in, not of a kernel in another file
that it calls (the callee's machine code is linked into the caller's): the cache of a
kernel here is keyed on the contents of its file and of every file whose kernels its
module reaches (:func:`source_files`), so such an edit recompiles it.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar, Generic, Literal, ParamSpec, TypeVar

from confaudit._version import __version__

P = ParamSpec("P")
R = TypeVar("R")
Mode = Literal["auto", "jit", "python"]

#: The environment variable that chooses how kernels run (:data:`Mode`).
ENV = "CONFAUDIT_KERNELS"
MODES: tuple[Mode, ...] = ("auto", "jit", "python")
#: CPU seconds of interpreted kernels after which ``auto`` compiles (some 30,000 samples
#: of an audit: a small log never reaches it, a large one loses at most this much).
BUDGET_S = 2.0
#: Once the kernels are built: the CPU seconds of interpreted kernels, the bytes of the
#: input (:func:`expect_input`: a log of some 12,000 samples) and of one argument array,
#: from which ``auto`` loads the compiled kernels (numba's import and set-up, about 0.7
#: CPU-s, then costs less than the interpreted kernels would).
BUILT_BUDGET_S = 1.0
LARGE_INPUT = 1 << 21
LARGE = 1 << 26


class _State:
    """How this process runs its kernels (shared by every thread)."""

    compiled = False  # auto: the switch to compiled kernels has happened
    large = False  # an input of LARGE_INPUT bytes or more is about to be processed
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
        self._twin: Callable[P, R] | None = None
        REGISTRY.append(self)

    def twin(self, func: Callable[P, R]) -> Callable[P, R]:
        """Register ``func`` as the kernel's twin (a decorator): what an interpreted call runs.

        The twin takes the kernel's arguments, changes the same arrays in place and returns
        the same value, to the bit (numpy's element-wise operations and Python's floats
        round as the compiled loop does when the operations and their order are the
        same); ``tests/test_kernel_twins.py`` holds every twin to its kernel's source.
        """
        self._twin = func
        return func

    def __repr__(self) -> str:
        return f"Kernel({self.name})"

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R:
        if getattr(_local, "depth", 0):
            # called by an interpreted kernel: interpreted too, as one call
            func = self.py_func if self._twin is None else self._twin
            return func(*args, **kwargs)
        how = mode()
        if how == "jit" or (how == "auto" and _State.compiled):
            return self.compiled(*args, **kwargs)
        if how == "auto":
            if _built():
                if _State.large or _State.spent >= BUILT_BUDGET_S or _large(args):
                    _State.compiled = True  # cached: nothing to compile, nothing to say
                    return self.compiled(*args, **kwargs)
            elif _State.spent >= BUDGET_S:
                _switch_to_compiled()
                return self.compiled(*args, **kwargs)
        return self.interpreted(*args, **kwargs)

    def interpreted(self, *args: P.args, **kwargs: P.kwargs) -> R:
        """The call as plain Python: the twin, or the source (kernels it calls interpreted
        too)."""
        func = self.py_func if self._twin is None else self._twin
        _local.depth = getattr(_local, "depth", 0) + 1
        began = time.thread_time()
        try:
            if self.options.get("error_model") == "numpy":
                # numba's error model "numpy": a division by zero gives inf or nan quietly
                import numpy as np

                with np.errstate(all="ignore"):
                    return func(*args, **kwargs)
            return func(*args, **kwargs)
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
            dispatcher = njit(cache=True, nogil=True, **self.options)(self.py_func)
            _key_cache_on_sources(dispatcher, self.py_func)
            self._dispatcher = dispatcher
        return self._dispatcher


def expect_input(nbytes: int) -> None:
    """Say that an input of ``nbytes`` (a log file) is about to be processed: once the
    kernels are built, ``auto`` runs them compiled from here when it is
    :data:`LARGE_INPUT` or more (the arrays of a call say little: a model's recursion
    allocates its whole horizon, a large log streams in small chunks)."""
    if nbytes >= LARGE_INPUT:
        _State.large = True


def _large(args: tuple[object, ...]) -> bool:
    """Whether an argument (or a field of a tuple argument) is an array of ``LARGE`` bytes."""
    for a in args:
        if isinstance(a, tuple):
            if any(getattr(f, "nbytes", 0) >= LARGE for f in a):
                return True
        elif getattr(a, "nbytes", 0) >= LARGE:
            return True
    return False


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
        return (
            "compiled by numba's JIT for large inputs, cached by `confaudit kernels --build` "
            "(small ones run as plain Python: no numba start-up)"
        )
    return (
        "not compiled yet: small logs run them as plain Python, larger ones compile them "
        "on first use (about a minute, once); `confaudit kernels --build` compiles them now"
    )


def compiled_kernels() -> list[Kernel[..., Any]]:
    """The kernels of :data:`REGISTRY` that this process has compiled (or loaded)."""
    return [k for k in REGISTRY if k._dispatcher is not None and k._dispatcher.signatures]


def _kernel_modules(module: ModuleType) -> Iterator[ModuleType]:
    """The modules whose kernels ``module``'s globals reach (names and modules imported)."""
    for value in list(vars(module).values()):
        if isinstance(value, Kernel):
            found = sys.modules.get(value.py_func.__module__)
            if found is not None:
                yield found
        elif isinstance(value, ModuleType) and any(
            isinstance(v, Kernel) for v in list(vars(value).values())
        ):
            yield value


@functools.cache
def source_files(module_name: str) -> tuple[str, ...]:
    """The source files a cached kernel of ``module_name`` depends on, sorted.

    Its own file and, transitively, the file of every module whose kernels it can call:
    a kernel calls another through a global of its module (an imported kernel, or a
    module holding kernels), which this follows; it overestimates (every kernel of a
    module depends on every kernel module it imports), which only costs a recompile.
    """
    files: set[str] = set()
    todo = [module_name]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen or name not in sys.modules:
            continue
        seen.add(name)
        module = sys.modules[name]
        path = getattr(module, "__file__", None)
        if path is not None:
            files.add(os.path.realpath(path))
        todo.extend(m.__name__ for m in _kernel_modules(module))
    return tuple(sorted(files))


def sources_digest(module_name: str) -> str:
    """SHA-256 of the contents of :func:`source_files` (names and bytes)."""
    h = hashlib.sha256()
    for path in source_files(module_name):
        h.update(path.encode())
        try:
            h.update(Path(path).read_bytes())
        except OSError:
            h.update(b"?")
    return h.hexdigest()


def _key_cache_on_sources(dispatcher: Any, py_func: Callable[..., Any]) -> None:
    """Give ``dispatcher`` a numba cache whose freshness stamp is :func:`sources_digest`.

    numba's cache stamps an index with its own source file's contents only; the
    :class:`numba.core.caching.FunctionCache` here finds the same places through numba's
    locators and adds the digest of the files the kernel reaches, so an edit of any of
    them invalidates the cached machine code (numba then recompiles and overwrites it).
    """
    from numba.core import caching as numba_caching

    caching: Any = numba_caching
    digest = sources_digest(py_func.__module__)

    def stamped(base: type[Any]) -> type[Any]:
        class Stamped(base):  # type: ignore[misc]
            def get_source_stamp(self) -> object:
                return (super().get_source_stamp(), digest)

        Stamped.__name__ = f"Stamped{base.__name__}"
        return Stamped

    class Impl(caching.CompileResultCacheImpl):  # type: ignore[misc]
        _locator_classes: ClassVar[list[type[Any]]] = [
            stamped(c) for c in caching.CompileResultCacheImpl._locator_classes
        ]

    class Cache(caching.FunctionCache):  # type: ignore[misc]
        _impl_class = Impl

    dispatcher._cache = Cache(py_func)
