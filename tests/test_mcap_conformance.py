"""Every file of the MCAP conformance suite reads without a claim of damage.

The suite (``tests/data/mcap-conformance``, README there) holds one file per combination
of the record features the specification allows, among them records padded with bytes
after their known fields, which readers must skip by the record length. Each file's JSON
lists what a reader must recover; the scan (in memory and streamed) is held to it and to
the ``mcap`` library's own reading of the messages.
"""

from __future__ import annotations

import json
import mmap
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import NonSeekingReader

from confaudit.logs import records as rec
from confaudit.logs.salvage import Block, Scan, scan_file, scan_stream

SUITE = Path(__file__).parent / "data" / "mcap-conformance"
FILES = sorted(SUITE.rglob("*.mcap"))


def _expected(path: Path) -> dict[str, Any]:
    """Schemas, channels, messages, attachments and metadata the suite's JSON lists."""
    spec = json.loads(path.with_suffix(".json").read_text())
    out: dict[str, Any] = {"schemas": {}, "channels": {}, "messages": [], "att": [], "meta": []}
    for record in spec["records"]:
        f = dict(record["fields"])
        kind = record["type"]
        if kind == "Schema":
            out["schemas"][int(f["id"])] = rec.SchemaRecord(
                int(f["id"]), f["name"], f["encoding"], bytes(int(b) for b in f["data"])
            )
        elif kind == "Channel":
            out["channels"][int(f["id"])] = rec.ChannelRecord(
                int(f["id"]), int(f["schema_id"]), f["topic"], f["message_encoding"], f["metadata"]
            )
        elif kind == "Message":
            data = bytes(int(b) for b in f["data"])
            out["messages"].append((int(f["channel_id"]), int(f["log_time"]), data))
        elif kind == "Attachment":
            data = bytes(int(b) for b in f["data"])
            out["att"].append(rec.AttachmentRecord(f["name"], f["media_type"], data))
        elif kind == "Metadata":
            out["meta"].append((f["name"], f["metadata"]))
    return out


def _messages(blocks: list[Block]) -> list[tuple[int, int, bytes]]:
    got = []
    for b in blocks:
        t = b.table
        for ch, lt, off, n in zip(t.channel, t.log_time, t.offset, t.length, strict=True):
            got.append((int(ch), int(lt), b.buf[off : off + n].tobytes()))
    return got


def _library_messages(path: Path) -> list[tuple[int, int, bytes]]:
    # the library's streamed reader: its indexed one needs every schema in the summary
    with path.open("rb") as f:
        return [(c.id, m.log_time, m.data) for _, c, m in NonSeekingReader(f).iter_messages()]


def _check(scan: Scan, blocks: list[Block], path: Path) -> None:
    want = _expected(path)
    assert scan.damaged is False
    assert scan.notes == []
    assert scan.chunks_lost == 0
    assert scan.crc_failures == 0
    assert scan.schemas == want["schemas"]
    assert scan.channels == want["channels"]
    assert scan.attachments == want["att"]
    assert scan.metadata == want["meta"]
    got = _messages(blocks)
    assert got == want["messages"]
    assert sorted(got) == sorted(_library_messages(path))


def test_the_suite_is_complete() -> None:
    # 416 files: every variant of the suite, half of them padded
    assert len(FILES) == 416
    assert sum("-pad" in p.name for p in FILES) == 208


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_conformance_file_in_memory(path: Path) -> None:
    scan = scan_file(path.read_bytes())
    _check(scan, scan.blocks, path)


@pytest.mark.parametrize("path", [p for p in FILES if "-pad" in p.name], ids=lambda p: p.stem)
def test_padded_conformance_file_streamed(path: Path) -> None:
    blocks: list[Block] = []
    with path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        scan = scan_stream(mm, lambda b, _s, _c: blocks.append(b))
    _check(scan, blocks, path)


@pytest.mark.parametrize("grow", [1, 2, 5])
def test_a_hit_length_is_still_damage(grow: int) -> None:
    # a Schema record's length made longer: the bytes after its fields are no padding,
    # since no record starts where the length now ends
    raw = bytearray((SUITE / "OneMessage" / "OneMessage-pad.mcap").read_bytes())
    pos = 8 + 9 + int.from_bytes(raw[9:17], "little")  # the record after the Header
    assert raw[pos] == rec.OP_SCHEMA
    length = int.from_bytes(raw[pos + 1 : pos + 9], "little")
    raw[pos + 1 : pos + 9] = (length + grow).to_bytes(8, "little")
    scan = scan_file(bytes(raw))
    assert scan.damaged is True
    assert scan.notes
