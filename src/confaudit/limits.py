"""Bounds on the sizes the tools accept, checked before anything is allocated.

The numbers here are part of the contract (``docs/``): a request beyond them is bad input
(:class:`~confaudit.errors.RecordError`), never an attempt that runs out of memory or disk.
"""

from __future__ import annotations

import numpy as np

from confaudit.errors import RecordError

#: Most samples one simulation may produce (also bounds a log's sample count).
MAX_STEPS = 1 << 32


def check_steps(steps: int) -> None:
    """Raise :class:`RecordError` unless ``1 <= steps <= 2**32``."""
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer):
        raise RecordError(f"steps: expected an integer, got {type(steps).__name__}")
    if not 1 <= steps <= MAX_STEPS:
        raise RecordError(f"steps: must be between 1 and {MAX_STEPS}, got {steps}")


def check_seed(seed: int) -> None:
    """Raise :class:`RecordError` unless ``seed`` is a non-negative integer."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise RecordError(f"seed: must be an integer >= 0, got {seed!r}")
