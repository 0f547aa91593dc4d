"""What every command runs under: an escaped terminal, stop signals, quiet numerics.

* Text from files (model names, topics, notes, file names found in a folder) may hold
  escape sequences that retitle or clear a terminal: everything a command prints to
  stdout goes through :func:`terminal_safe`, and the one-line error too.
* SIGINT and SIGTERM raise :class:`KeyboardInterrupt` in the main thread, wherever the
  command is (long kernels run in blocks, so that is within a fraction of a second); the
  command then ends with one line and status 130 or 143. A stop that surfaces as another
  exception (numba reports an interrupt met while returning from a kernel as a
  ``SystemError``) is still a stop.
* NumPy's floating-point ``RuntimeWarning`` lines are collected instead of printed beside
  the result: dropped when the command fails (its one line says why), summarised on one
  line when it succeeds.
"""

from __future__ import annotations

import contextlib
import io
import signal
import sys
import threading
import warnings
from collections.abc import Iterator
from types import FrameType
from typing import TextIO

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def terminal_safe(text: str) -> str:
    """``text`` with every unprintable character but newline and tab escaped (``\\x1b``).

    The one escaping rule of everything the command line prints (this module imports
    nothing heavy, so the CLI can use it before a command's modules are loaded).
    """
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() or c in "\n\t" else _escape(c) for c in text)


def _escape(c: str) -> str:
    code = ord(c)
    if code < 0x100:
        return f"\\x{code:02x}"
    return f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


class SafeStdout(io.TextIOBase):
    """A text stream that escapes control characters before they reach ``target``."""

    def __init__(self, target: TextIO) -> None:
        self.target = target

    def write(self, text: str) -> int:
        self.target.write(terminal_safe(text))
        return len(text)

    def flush(self) -> None:
        self.target.flush()

    def isatty(self) -> bool:
        return self.target.isatty()

    def fileno(self) -> int:
        return self.target.fileno()

    @property
    def encoding(self) -> str:  # type: ignore[override]
        return getattr(self.target, "encoding", "utf-8")


@contextlib.contextmanager
def safe_stdout() -> Iterator[None]:
    """Route ``print`` through :class:`SafeStdout` (restored afterwards)."""
    original = sys.stdout
    sys.stdout = SafeStdout(original)
    try:
        yield
    finally:
        sys.stdout = original


class StopSignals:
    """SIGINT/SIGTERM as :class:`KeyboardInterrupt` (the first one; later ones are ignored),
    remembering which arrived. Only the main thread can set handlers: elsewhere a no-op.

    Once a stop has arrived, leaving the ``with`` block keeps the later ones ignored until
    :meth:`restore`: the command's shutdown (its one line, worker threads joined) is not
    cut short by a second Ctrl-C, which would end it in a traceback or, for SIGTERM, by
    the signal instead of status 130 or 143.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
            raise KeyboardInterrupt

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in STOP_SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        if self.signum is None:
            self.restore()

    def restore(self) -> None:
        """Put back the handlers found on entry (once)."""
        for s, old in self._previous.items():
            signal.signal(s, old)  # type: ignore[arg-type]
        self._previous = {}

    @property
    def status(self) -> int:
        """``128 + signal``: 130 for SIGINT (also a KeyboardInterrupt without a signal),
        143 for SIGTERM."""
        return 128 + (self.signum or signal.SIGINT)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum or signal.SIGINT).name


@contextlib.contextmanager
def numeric_warnings() -> Iterator[list[str]]:
    """Collect ``RuntimeWarning`` messages (distinct, in order) instead of printing them."""
    seen: list[str] = []
    show = warnings.showwarning  # other categories are shown as before
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        try:
            yield seen
        finally:
            for w in caught:
                if not issubclass(w.category, RuntimeWarning):
                    show(w.message, w.category, w.filename, w.lineno)
                    continue
                text = " ".join(str(w.message).split())
                if text not in seen:
                    seen.append(text)
