"""The records' CRC-32 (logs/_crc.py, ISA-L's) against zlib's, the reference."""

from __future__ import annotations

import zlib

from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit.logs._crc import crc32


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=5000), start=st.integers(0, 2**32 - 1), cut=st.integers(0, 5000))
def test_crc32_is_zlibs(data: bytes, start: int, cut: int) -> None:
    assert crc32(data) == zlib.crc32(data)
    assert crc32(data, start) == zlib.crc32(data, start)
    # continued over two pieces (the data section's running CRC), and on a memoryview
    head, tail = memoryview(data)[:cut], memoryview(data)[cut:]
    assert crc32(tail, crc32(head)) == zlib.crc32(data)


def test_crc32_of_a_large_buffer() -> None:
    data = bytes(range(256)) * 40_000  # 10 MB: the vectorised path of ISA-L
    assert crc32(data) == zlib.crc32(data)
