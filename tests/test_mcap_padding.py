"""A numeric log with padded records audits exactly as the same log written plain.

The MCAP specification lets a writer append bytes after a record's known fields (future
fields); a reader skips them by the record length. One recorded log is rewritten
(:mod:`mcap_padding`) unchunked or chunked, with or without a summary, padded or not;
the ``mcap`` library reads the same messages from each, and ``confaudit audit --json``
must give the same document for a padded file as for the same layout unpadded, the
file's path aside, with no damage; and across layouts the same document but for the
counts that describe the layout (chunks, summary).
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import NonSeekingReader

import confaudit
from confaudit.cli import main
from confaudit.logs.read import read_log
from confaudit.logs.stream import read_streamed
from mcap_padding import rewrite

N = 300
#: pad, pad inside chunks, chunked, summary
VARIANTS = [
    (pad, inner, chunked, summary)
    for pad, inner, chunked, summary in itertools.product([False, True], repeat=4)
    if not (inner and not (pad and chunked))
]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("log") / "ks.mcap"
    confaudit.record(confaudit.load_model("three-tank-KS"), path, N, seed=3)
    return path.read_bytes()


def _messages(raw: bytes) -> list[tuple[str, int, bytes]]:
    return [
        (c.topic, m.log_time, m.data)
        for _, c, m in NonSeekingReader(io.BytesIO(raw)).iter_messages()
    ]


def _audit(raw: bytes, path: Path) -> dict[str, Any]:
    path.write_bytes(raw)
    out = path.with_suffix(".json")
    assert main(["audit", str(path), "--json", str(out), "--horizon", "2000"]) == 0
    doc: dict[str, Any] = json.loads(out.read_text())
    return _without_paths(doc, str(path))


def _without_paths(doc: Any, path: str) -> Any:
    if isinstance(doc, dict):
        return {k: _without_paths(v, path) for k, v in doc.items() if v != path}
    if isinstance(doc, list):
        return [_without_paths(v, path) for v in doc]
    return doc


#: What differs between layouts of one log: how many chunks, and whether it has a summary.
LAYOUT_KEYS = ("chunks_total", "summary_intact")


def _layout_free(doc: dict[str, Any]) -> dict[str, Any]:
    damage = {k: v for k, v in doc["damage"].items() if k not in LAYOUT_KEYS}
    return {**doc, "damage": damage}


@pytest.fixture(scope="module")
def unpadded(
    recorded: bytes, tmp_path_factory: pytest.TempPathFactory
) -> dict[tuple[bool, bool], dict[str, Any]]:
    """The audit of each layout ``(chunked, summary)`` written without padding."""
    out = {}
    for chunked, summary in itertools.product([False, True], repeat=2):
        raw = rewrite(recorded, pad=False, chunked=chunked, summary=summary)
        out[chunked, summary] = _audit(raw, tmp_path_factory.mktemp("plain") / "log.mcap")
    return out


@pytest.mark.parametrize(
    ("pad", "inner", "chunked", "summary"),
    VARIANTS,
    ids=[
        f"{'padded' if p else 'plain'}{'-inside' if i else ''}"
        f"-{'chunked' if c else 'unchunked'}-{'summary' if s else 'nosummary'}"
        for p, i, c, s in VARIANTS
    ],
)
def test_padded_log_audits_as_the_plain_one(
    recorded: bytes,
    unpadded: dict[tuple[bool, bool], dict[str, Any]],
    tmp_path: Path,
    pad: bool,
    inner: bool,
    chunked: bool,
    summary: bool,
) -> None:
    raw = rewrite(recorded, pad=pad, pad_chunks=inner, chunked=chunked, summary=summary)
    assert (len(raw) > len(rewrite(recorded, pad=False, chunked=chunked, summary=summary))) == pad
    if not inner:  # the mcap library's reader skips padding only outside chunks
        assert _messages(raw) == _messages(recorded)
        assert len(_messages(raw)) == 4 * N
    doc = _audit(raw, tmp_path / "log.mcap")
    assert doc["damaged"] is False
    assert doc["damage"]["notes"] == []
    assert doc["damage"]["chunks_lost"] == 0
    assert doc["damage"]["summary_intact"] == summary
    assert doc == unpadded[chunked, summary]
    assert _layout_free(doc) == _layout_free(unpadded[False, False])


@pytest.mark.parametrize("chunked", [False, True], ids=["unchunked", "chunked"])
@pytest.mark.parametrize("summary", [False, True], ids=["nosummary", "summary"])
def test_padded_log_streams_as_it_reads(
    recorded: bytes, tmp_path: Path, chunked: bool, summary: bool
) -> None:
    path = tmp_path / "padded.mcap"
    path.write_bytes(
        rewrite(recorded, pad=True, pad_chunks=chunked, chunked=chunked, summary=summary)
    )
    plain = tmp_path / "plain.mcap"
    plain.write_bytes(rewrite(recorded, pad=False, chunked=chunked, summary=summary))
    want = read_log(plain)
    for got in (read_log(path), read_streamed(path)):
        for f in dataclasses.fields(want.info):  # LogInfo compares by identity
            assert getattr(got, f.name) == getattr(want, f.name), f.name
        np.testing.assert_array_equal(got.y, want.y)
        np.testing.assert_array_equal(got.xc, want.xc)
        np.testing.assert_array_equal(got.u, want.u)
        assert got.damage.damaged is False


#: Records a reader of this version skips: one of a later minor version of the format
#: (opcodes 0x10-0x7f are reserved for it) and one private to an application (0x80-0xff).
UNKNOWN_RECORDS = ((0x40, b"a record of a later version\x00\x01"), (0x9A, b"private"))


@pytest.mark.parametrize("chunked", [False, True], ids=["unchunked", "chunked"])
@pytest.mark.parametrize("summary", [False, True], ids=["nosummary", "summary"])
def test_records_of_unknown_opcode_are_skipped_not_damage(
    recorded: bytes,
    unpadded: dict[tuple[bool, bool], dict[str, Any]],
    tmp_path: Path,
    chunked: bool,
    summary: bool,
) -> None:
    raw = rewrite(recorded, pad=False, chunked=chunked, summary=summary, extra=UNKNOWN_RECORDS)
    assert _messages(raw) == _messages(recorded)  # the mcap library skips them too
    doc = _audit(raw, tmp_path / "log.mcap")
    assert doc["damaged"] is False
    assert doc["damage"]["chunks_lost"] == 0
    notes = doc["damage"]["notes"]
    assert [n.split(" at byte")[0] for n in notes] == [
        "record of unknown opcode 0x40",
        "record of unknown opcode 0x9a",
    ]
    plain = unpadded[chunked, summary]
    assert {**doc, "damage": {**doc["damage"], "notes": []}} == plain
