"""The CRC-32 of MCAP records (the zlib polynomial, as ``zlib.crc32``).

Every chunk, the data section and the summary carry one, and reading or writing a log
computes them over every byte: with zlib's implementation that is a fifth of an audit's
work (2.3 GB/s here). ISA-L's (the ``isal`` package, carry-less multiplication) gives the
same values several times faster (13 GB/s here); zlib's is the fallback where it is not
installed.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import Any

_impl: Callable[[Any, int], int]
try:
    from isal import isal_zlib

    _impl = isal_zlib.crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib gives the same values
    _impl = zlib.crc32


def crc32(data: Any, value: int = 0) -> int:
    """``zlib.crc32(data, value)``: the CRC-32 of the bytes-like ``data``, continuing
    from ``value``."""
    return _impl(data, value)
