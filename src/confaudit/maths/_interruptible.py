"""Long numba kernels that a stop signal can interrupt.

A nopython kernel holds the main thread until it returns, so Python runs a signal handler
(Ctrl-C, SIGTERM) only afterwards, and an interrupt met while numba boxes the result
surfaces as a ``SystemError``. :func:`call` runs the kernel (compiled ``nogil``) in a
worker thread while the main thread waits for it in short slices: the handler runs within
one slice and its exception propagates from here. The worker is a daemon thread; after an
interrupt it finishes in the background and its result is dropped (the command is ending).
Kernels that can be split (the Riccati recursion) run in blocks instead.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

#: Seconds the main thread waits between two looks at pending signals.
POLL_SECONDS = 0.05


def call(fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)``, interruptible from the main thread (elsewhere called directly)."""
    if threading.current_thread() is not threading.main_thread():
        return fn(*args)
    box: dict[str, Any] = {}

    def work() -> None:
        try:
            box["result"] = fn(*args)
        except BaseException as exc:  # handed to the caller below
            box["error"] = exc

    worker = threading.Thread(target=work, name="confaudit-kernel", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(POLL_SECONDS)
    if "error" in box:
        raise box["error"]
    result: T = box["result"]
    return result
