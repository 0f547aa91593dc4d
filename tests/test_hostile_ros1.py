"""Hostile and damaged ROS 1 bags: damage that must cost its own chunk and no other,
decompression bombs, and inputs that made the walk quadratic.

Bags are written by ``rosbags``' writer (which puts ``op`` first in every header) and
damaged in place; where each chunk lies, what it holds and its time span come from
``rosbags``' own reader of the intact bag (the independent reference). The contract
(docs/log-layout.md, docs/commands.md "Limits"): a damaged record loses its chunk, the
walk resumes at the next record that frames and the damage report counts what is lost; a
chunk is decompressed only to its stated size, within the bounds of ``confaudit.limits``.
"""

from __future__ import annotations

import bz2
import functools
import json
import os
import struct
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Reader as Reader1

from confaudit.limits import MAX_BAG_CHUNK_BYTES
from confaudit.logs.read import LogData, read_log
from confaudit.logs.rosbag1_walk import MAGIC, walk_bag
from hostile_fixtures import case_deadline
from rosbag_fixtures import STEPS, ros1_bag

#: A bz2 stream of 785 bytes that decompresses to 1 GiB of zeros (``bz2.BZ2Compressor(9)``
#: fed 2**30 zero bytes; 25 s to make, so it is kept).
BOMB = Path(__file__).parent / "data" / "ros1" / "zeros-1gib.bz2"
Y = "/plant/y"


@functools.cache
def _bag(root: Path, compression: str = "none") -> tuple[Path, dict[str, np.ndarray]]:
    """The K_S loop as a ROS 1 bag of small chunks (more than a dozen)."""
    return ros1_bag(root, compression)  # type: ignore[arg-type]


@pytest.fixture
def bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    return _bag(Path(tmp_path_factory.getbasetemp()) / "ros1-hostile")


def _chunks(path: Path) -> tuple[list[Any], int]:
    """``rosbags``' chunk infos of the intact bag, and the connection id of ``/plant/y``."""
    with Reader1(path) as r:
        (y,) = [c.id for c in r.connections if c.topic == Y]
        return list(r.chunk_infos), y


def _damaged(src: Path, dst: Path, edits: dict[int, bytes]) -> Path:
    raw = bytearray(src.read_bytes())
    for at, value in edits.items():
        raw[at : at + len(value)] = value
    dst.write_bytes(bytes(raw))
    return dst


def _header_end(raw: bytes, pos: int) -> int:
    """Where the data length of the record at ``pos`` is."""
    return pos + 4 + int(struct.unpack_from("<I", raw, pos)[0])


def _lost_only(log: LogData, sig: dict[str, np.ndarray], lost: list[Any], y: int) -> None:
    """The log has every sample, and its missing ones are the lost chunks' measurements."""
    assert log.samples == STEPS
    d = log.damage
    assert d.chunks_lost == len(lost)
    assert log.missing_samples == sum(info.connection_counts.get(y, 0) for info in lost)
    usable = log.usable
    assert np.array_equal(log.y[usable], sig["y"][usable])


# --- item: damage costs its own chunk ------------------------------------------------------


@pytest.mark.parametrize("which", [0, 5])
def test_one_bad_header_length_loses_that_chunk_only(
    bag: tuple[Path, dict[str, np.ndarray]], tmp_path: Path, which: int
) -> None:
    src, sig = bag
    infos, y = _chunks(src)
    assert len(infos) >= 12
    raw = src.read_bytes()
    (hlen,) = struct.unpack_from("<I", raw, infos[which].pos)
    path = _damaged(src, tmp_path / "hlen.bag", {infos[which].pos: struct.pack("<I", hlen + 3)})
    log = read_log(path)
    assert log.damage.damaged and not log.damage.truncated
    assert log.damage.chunks_total == len(infos) and log.damage.summary_intact
    _lost_only(log, sig, [infos[which]], y)


@pytest.mark.parametrize("extra", [64, 1 << 31])
def test_a_data_length_too_long_is_damage_not_a_cut(
    bag: tuple[Path, dict[str, np.ndarray]], tmp_path: Path, extra: int
) -> None:
    """Beyond the end of the file or not, a wrong data length costs its chunk only."""
    src, sig = bag
    infos, y = _chunks(src)
    raw = src.read_bytes()
    at = _header_end(raw, infos[3].pos)
    (dlen,) = struct.unpack_from("<I", raw, at)
    path = _damaged(src, tmp_path / "dlen.bag", {at: struct.pack("<I", dlen + extra)})
    log = read_log(path)
    assert log.damage.damaged and not log.damage.truncated, log.damage.notes
    _lost_only(log, sig, [infos[3]], y)


@pytest.mark.parametrize("where", ["a chunk", "inside a chunk", "past the end", "zero"])
def test_a_bogus_index_pos_loses_nothing(
    bag: tuple[Path, dict[str, np.ndarray]], tmp_path: Path, where: str
) -> None:
    src, sig = bag
    infos, _ = _chunks(src)
    raw = src.read_bytes()
    header = walk_bag(raw)
    assert not header.damaged
    bogus = {
        "a chunk": infos[1].pos,
        "inside a chunk": infos[1].pos + 101,
        "past the end": len(raw) + 4096,
        "zero": 0,
    }[where]
    at = raw.index(b"index_pos=", len(MAGIC)) + len(b"index_pos=")
    path = _damaged(src, tmp_path / "index.bag", {at: struct.pack("<Q", bogus)})
    log = read_log(path)
    d = log.damage
    assert log.samples == STEPS and log.missing_samples == 0
    assert np.array_equal(log.y, sig["y"])
    assert d.chunks_lost == 0 and not d.truncated
    assert d.damaged and any("index" in n for n in d.notes), d.notes


def test_a_damaged_chunk_of_an_unindexed_bag_is_counted_and_a_gap(
    bag: tuple[Path, dict[str, np.ndarray]], tmp_path: Path
) -> None:
    """A bag whose recording never closed it (no index, ``index_pos`` 0): a chunk whose
    header length is wrong is counted lost, and its measurements are a gap in the grid."""
    src, sig = bag
    infos, y = _chunks(src)
    raw = src.read_bytes()
    index_pos = raw.index(b"index_pos=") + len(b"index_pos=")
    (end,) = struct.unpack_from("<Q", raw, index_pos)
    count = raw.index(b"chunk_count=") + len(b"chunk_count=")
    unclosed = bytearray(raw[:end])
    unclosed[index_pos : index_pos + 8] = bytes(8)
    unclosed[count : count + 4] = bytes(4)
    (hlen,) = struct.unpack_from("<I", raw, infos[7].pos)
    unclosed[infos[7].pos : infos[7].pos + 4] = struct.pack("<I", hlen + 3)
    path = tmp_path / "unclosed.bag"
    path.write_bytes(bytes(unclosed))
    log = read_log(path)
    d = log.damage
    assert d.damaged and not d.truncated and d.chunks_total is None
    _lost_only(log, sig, [infos[7]], y)


def test_a_cut_bag_is_still_a_cut(bag: tuple[Path, dict[str, np.ndarray]], tmp_path: Path) -> None:
    """What runs past the end with nothing that frames after it is a cut."""
    src, sig = bag
    infos, _ = _chunks(src)
    raw = src.read_bytes()
    path = tmp_path / "cut.bag"
    path.write_bytes(raw[: infos[6].pos + 300])
    log = read_log(path)
    d = log.damage
    assert d.truncated and d.chunks_total == len(infos)
    assert d.chunks_lost == len(infos) - 6
    n = log.samples
    assert np.array_equal(log.y, sig["y"][:n])


# --- item: the walk is linear ---------------------------------------------------------------


def _top(op: int, fields: dict[str, bytes], data: bytes) -> bytes:
    """One record as ``rosbags`` frames it (``op`` first)."""
    head = b"".join(
        struct.pack("<I", len(kv)) + kv
        for kv in [b"op=" + bytes([op])] + [k.encode() + b"=" + v for k, v in fields.items()]
    )
    return struct.pack("<I", len(head)) + head + struct.pack("<I", len(data)) + data


def test_many_records_walk_in_linear_time() -> None:
    """200,000 index data records (10 MB) before the index: every record is read in place,
    not from a copy of the file up to the index (2 TB of copying)."""
    rec = _top(0x04, {"ver": b"\1\0\0\0", "conn": b"\0\0\0\0", "count": b"\0\0\0\0"}, b"")
    n = 200_000

    def bag_header(index_pos: int) -> bytes:
        fields = {"index_pos": struct.pack("<Q", index_pos), "chunk_count": b"\1\0\0\0"}
        return _top(0x03, fields, b"")

    index_pos = len(MAGIC) + len(bag_header(0)) + n * len(rec)
    info = _top(
        0x06,
        {"ver": b"\1\0\0\0", "chunk_pos": bytes(8), "start_time": bytes(8)}
        | {"end_time": bytes(8), "count": bytes(4)},
        b"",
    )
    data = MAGIC + bag_header(index_pos) + rec * n + info
    with case_deadline(30, f"walk of {n:,} records"):
        got = walk_bag(data)
    assert not got.truncated and not got.payloads and got.notes == []
    assert got.summary_intact and got.chunks_total == 1 and got.chunks_lost == 1


@pytest.mark.parametrize("pad", [0, 1, 5])
def test_a_file_of_chunk_markers_walks_in_linear_time(pad: int) -> None:
    """300 KiB of ``op=\\x05`` fields (each a place to re-synchronise) end in bounded time."""
    marker = b"\x04\x00\x00\x00op=\x05" + b"\xff" * pad
    data = MAGIC + marker * (300 * 1024 // len(marker))
    with case_deadline(30, "walk of chunk markers"):
        got = walk_bag(data)
    assert got.damaged and not got.payloads


# --- item: decompression bombs --------------------------------------------------------------

#: Read the log ``argv[1]`` and print its damage and this process's peak RSS (KiB):
#: ``VmHWM``, the high-water mark of this process image alone (``ru_maxrss`` keeps that of
#: the image before ``exec``, which under ``vfork`` is the parent's: pytest's own peak).
_READ_PEAK = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    from confaudit.logs.read import read_log
    log = read_log(sys.argv[1])
    d = log.damage
    status = Path("/proc/self/status").read_text().splitlines()
    peak = next(int(s.split()[1]) for s in status if s.startswith("VmHWM:"))
    print(json.dumps({"samples": log.samples, "lost": d.chunks_lost, "notes": d.notes,
                      "missing": log.missing_samples, "peak_kib": peak}))
    """
)
#: Peak RSS of reading a small bag: Python, numpy, rosbags and the reader (about 65 MiB);
#: a chunk decompressed to the bomb's 1 GiB is far above.
PEAK_MIB = 200


def _read_in_child(path: Path) -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, "-c", _READ_PEAK, str(path)],
        capture_output=True,
        text=True,
        timeout=300,
        # the kernels interpreted: the peak is the reader's, not numba compiling a kernel
        env={**os.environ, "CONFAUDIT_KERNELS": "python"},
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out: dict[str, Any] = json.loads(proc.stdout)
    return out


def _bomb_in_chunk(src: Path, dst: Path, which: int, stated: int | None) -> Path:
    """``src`` with chunk ``which``'s data replaced by the bomb (its data length 785, the
    rest of its old bytes left as they were), stating ``stated`` bytes uncompressed."""
    infos, _ = _chunks(src)
    raw = bytearray(src.read_bytes())
    pos = infos[which].pos
    at = _header_end(raw, pos)
    bomb = BOMB.read_bytes()
    assert struct.unpack_from("<I", raw, at)[0] >= len(bomb)
    raw[at : at + 4] = struct.pack("<I", len(bomb))
    raw[at + 4 : at + 4 + len(bomb)] = bomb
    if stated is not None:
        size_at = raw.index(b"size=", pos, at) + len(b"size=")
        raw[size_at : size_at + 4] = struct.pack("<I", stated)
    dst.write_bytes(bytes(raw))
    return dst


def test_the_bomb_is_one() -> None:
    dec = bz2.BZ2Decompressor()
    assert len(dec.decompress(BOMB.read_bytes(), max_length=1 << 22)) == 1 << 22
    assert not dec.eof  # more than 4 MiB from 785 bytes (all of it: 1 GiB)


@pytest.mark.parametrize("stated", [None, 1 << 30])
def test_a_bz2_bomb_chunk_is_lost_in_bounded_memory(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path, stated: int | None
) -> None:
    """A chunk that inflates far beyond its stated size, and one that states the bomb's
    true size (1 GiB, beyond the bound): that chunk lost, the others read, memory small."""
    src, _ = _bag(Path(tmp_path_factory.getbasetemp()) / "ros1-hostile", "bz2")
    infos, y = _chunks(src)
    assert stated is None or stated > MAX_BAG_CHUNK_BYTES
    got = _read_in_child(_bomb_in_chunk(src, tmp_path / "bomb.bag", 2, stated))
    assert got["peak_kib"] / 1024 < PEAK_MIB, got
    assert got["samples"] == STEPS and got["lost"] == 1, got
    assert got["missing"] == infos[2].connection_counts[y]
    if stated is not None:
        assert any("not decompressed" in n for n in got["notes"]), got["notes"]


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_a_chunk_that_inflates_past_its_stated_size_is_lost(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path, compression: str
) -> None:
    """The stated size one byte short: decompression stops there, the chunk is lost."""
    src, sig = _bag(Path(tmp_path_factory.getbasetemp()) / "ros1-hostile", compression)
    infos, y = _chunks(src)
    raw = src.read_bytes()
    pos = infos[4].pos
    size_at = raw.index(b"size=", pos, _header_end(raw, pos)) + len(b"size=")
    (size,) = struct.unpack_from("<I", raw, size_at)
    path = _damaged(src, tmp_path / "short.bag", {size_at: struct.pack("<I", size - 1)})
    log = read_log(path)
    assert not log.damage.truncated
    _lost_only(log, sig, [infos[4]], y)
    intact = read_log(src)
    assert not intact.damage.damaged and np.array_equal(intact.y, sig["y"])


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_chunks_beyond_the_inflation_budget_are_lost_not_decompressed(
    tmp_path_factory: pytest.TempPathFactory, compression: str
) -> None:
    src, _ = _bag(Path(tmp_path_factory.getbasetemp()) / "ros1-hostile", compression)
    infos, _ = _chunks(src)
    raw = src.read_bytes()
    whole = walk_bag(raw)
    assert not whole.damaged and whole.chunks_lost == 0
    sizes = []
    for info in infos:
        at = raw.index(b"size=", info.pos) + len(b"size=")
        sizes.append(int(struct.unpack_from("<I", raw, at)[0]))
    budget = sum(sizes[:5])  # the first five chunks, and not one byte more
    got = walk_bag(raw, budget=budget)
    assert got.chunks_lost == len(infos) - 5
    assert len(got.payloads) == sum(sum(i.connection_counts.values()) for i in infos[:5])
    assert sum("left to decompress" in n for n in got.notes) == len(infos) - 5
    # rosbags' end_time is one past the chunk's last message; the bag stores the last
    assert got.lost_spans == [
        (i.start_time, i.end_time - 1, frozenset(i.connection_counts)) for i in infos[5:]
    ]
