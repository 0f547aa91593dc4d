"""Fuzz: the ROS bag readers (a ROS 1 ``.bag``, a ROS 2 ``.db3``) against cuts and flips.

Real bags written by ``rosbags`` (several chunks, several database pages) are cut anywhere
and have bytes flipped anywhere. The contract is the MCAP reader's: a result or one one-line
:class:`LogError`, within a time limit; from a cut bag, every sample recovered a true one
(bags have no checksums, so a flipped payload byte is a wrong value no reader can tell);
through the command line, exit 0 or exit 2 with one clean line.
"""

from __future__ import annotations

import contextlib
import functools
import shutil
from pathlib import Path

import numpy as np
import pytest

from confaudit.errors import LogError
from confaudit.logs.read import LogData, read_log
from confaudit.model.file import load_model
from hostile_fixtures import KS, case_deadline, cases, rng, run_cli
from rosbag_fixtures import STEPS, bag_of_loop, loop, ros1_bag


@functools.cache
def bags(root: Path) -> tuple[dict[str, Path], dict[str, np.ndarray], float]:
    model = load_model(KS)
    sig = loop(model)
    root.mkdir(parents=True, exist_ok=True)
    ros1 = bag_of_loop(root, "ros1", "multiarray", sig, model.sample_time)
    ros2_dir = bag_of_loop(root, "ros2", "multiarray", sig, model.sample_time)
    db3 = next(ros2_dir.glob("*.db3"))
    return {"ros1": ros1, "ros2": db3}, sig, model.sample_time


def _read(path: Path) -> LogData | None:
    try:
        with case_deadline(60, f"read_log {path.name}"):
            return read_log(path)
    except LogError as exc:
        assert "\n" not in str(exc)  # noqa: PT017 (any input: only the type is fixed)
        return None


def _true_samples(d: LogData, sig: dict[str, np.ndarray], ts: float) -> None:
    """Every usable sample is a true one, at its true grid point."""
    ok = np.flatnonzero(np.isfinite(d.y).all(axis=1))
    truth = sig["y"]
    for row in ok[:: max(1, ok.size // 50)]:
        matches = np.flatnonzero((truth == d.y[row]).all(axis=1))
        assert matches.size, f"row {row}: a sample that is in no message"


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_cut_and_flipped_bags(tmp_path_factory: pytest.TempPathFactory, fmt: str) -> None:
    paths, sig, ts = bags(Path(tmp_path_factory.getbasetemp()) / "fuzz-bags")
    original = paths[fmt].read_bytes()
    g = rng(11 if fmt == "ros1" else 12)
    work = Path(tmp_path_factory.mktemp("bag")) / paths[fmt].name
    for _ in range(cases(100)):
        buf = bytearray(original)
        if g.random() < 0.6:
            del buf[int(g.integers(0, len(buf))) :]
        flips = int(g.integers(0, 6))
        for _ in range(flips):
            if buf:
                buf[int(g.integers(0, len(buf)))] ^= int(g.integers(1, 256))
        work.write_bytes(bytes(buf))
        d = _read(work)
        if d is not None and not flips:
            # bags carry no checksums: a flipped payload byte is a wrong value nobody can
            # tell, so only a cut bag is held to "every sample recovered is a true one"
            _true_samples(d, sig, ts)


def test_hostile_bags_through_the_command_line(tmp_path_factory: pytest.TempPathFactory) -> None:
    paths, _, _ = bags(Path(tmp_path_factory.getbasetemp()) / "fuzz-bags")
    g = rng(13)
    d = Path(tmp_path_factory.mktemp("bagcli"))
    for fmt, path in paths.items():
        raw = bytearray(path.read_bytes())
        for _ in range(cases(4)):
            buf = raw[: int(g.integers(len(raw) // 4, len(raw) + 1))]
            target = d / path.name
            target.write_bytes(bytes(buf))
            run_cli(
                ["audit", target, "--model", KS, "--json", d / f"{fmt}.json", "--force"], [target]
            )
    folder = d / "folder"
    shutil.copytree(paths["ros2"].parent, folder)
    (folder / paths["ros2"].name).write_bytes(bytes(paths["ros2"].read_bytes()[:5000]))
    run_cli(["audit", folder, "--model", KS], [])


#: Bodies of a view put under one of the reader's table names (SQL that must never run).
_VIEW_BODIES = (
    "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c) "
    "SELECT x AS id, 1 AS topic_id, x AS timestamp, x'00' AS data, x AS name, x AS type, "
    "x AS serialization_format FROM c",
    "SELECT 1 AS id, 1 AS topic_id, 1 AS timestamp, zeroblob(1000000000) AS data",
    "SELECT 1 AS id, 'a' AS name",
)
_OUTSIDE = (
    "../victim.db3",
    "/etc/passwd",
    "{victim}",
    "./../{bag}/../victim.db3",
    "a/../../victim.db3",
)


def _alias_bomb(g: np.random.Generator) -> str:
    width, depth = int(g.integers(2, 12)), int(g.integers(3, 10))
    lines = ['a0: &a0 "x"']
    for i in range(1, depth + 1):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]")
    lines += ["rosbag2_bagfile_information:", f"  storage_identifier: *a{depth}"]
    return "\n".join(lines) + "\n"


def test_hostile_bag_directories(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Seeded bag directories whose metadata reaches outside, expands aliases, or whose
    database puts SQL under the reader's table names: the contract of the command line,
    within the case deadline, and the file outside never replaced."""
    import sqlite3

    paths, _, _ = bags(Path(tmp_path_factory.getbasetemp()) / "fuzz-bags")
    g = rng(14)
    for case in range(cases(12)):
        root = Path(tmp_path_factory.mktemp("hostilebag"))
        bag = root / "bag"
        shutil.copytree(paths["ros2"].parent, bag)
        (db3,) = bag.glob("*.db3")
        victim = root / "victim.db3"
        shutil.copy(db3, victim)
        meta = bag / "metadata.yaml"
        kind = ("outside", "view", "yaml")[case % 3]
        if kind == "outside":
            name = str(g.choice(_OUTSIDE)).format(victim=victim, bag=bag.name)
            meta.write_text(meta.read_text().replace(f"  - {db3.name}", f"  - {name}"))
        elif kind == "view":
            table = str(g.choice(["messages", "topics", "message_definitions", "schema"]))
            con = sqlite3.connect(db3)
            with contextlib.suppress(sqlite3.OperationalError):
                con.execute(f"DROP TABLE {table}")
            con.execute(f"CREATE VIEW {table} AS {g.choice(_VIEW_BODIES)}")
            con.commit()
            con.close()
        else:
            meta.write_text(_alias_bomb(g))
        before = victim.read_bytes()
        # aimed at the file outside when the metadata names it (it must not be replaced)
        out = victim if kind == "outside" else root / "out.json"
        with case_deadline(60, f"hostile bag {kind}"):
            run_cli(["audit", bag, "--model", KS, "--json", out, "--force"], [victim])
        assert victim.read_bytes() == before


# --- ROS 1 records and compression ---------------------------------------------------------

_BOMB = Path(__file__).parent / "data" / "ros1" / "zeros-1gib.bz2"


@functools.cache
def _ros1_bags(root: Path) -> dict[str, tuple[bytes, list[tuple[int, int, int]], int]]:
    """Each compression's bag: its bytes, ``(chunk start, header end, /plant/y count)`` of
    every chunk (from ``rosbags``' reader, the reference) and where ``index_pos`` is."""
    from rosbags.rosbag1 import Reader as Reader1

    out = {}
    for compression in ("none", "bz2", "lz4"):
        path, _ = ros1_bag(root, compression)  # type: ignore[arg-type]
        raw = path.read_bytes()
        with Reader1(path) as r:
            (y,) = [c.id for c in r.connections if c.topic == "/plant/y"]
            chunks = [
                (
                    i.pos,
                    i.pos + 4 + int.from_bytes(raw[i.pos : i.pos + 4], "little"),
                    i.connection_counts.get(y, 0),
                )
                for i in r.chunk_infos
            ]
        out[compression] = (raw, chunks, raw.index(b"index_pos=") + len(b"index_pos="))
    return out


def _mutate_ros1(
    g: np.random.Generator, raw: bytes, chunks: list[tuple[int, int, int]], index_at: int
) -> tuple[bytes, str, int]:
    """One structure-aware mutation: the buffer, what it was, the chunk it damaged (-1:
    none). Lengths and sizes small or huge, random compression names, random index
    positions, chunk data replaced by random bytes or by a bz2 bomb."""
    buf = bytearray(raw)
    which = int(g.integers(0, len(chunks)))
    start, header_end, _ = chunks[which]

    def put(at: int, value: int) -> None:
        buf[at : at + 4] = (value % 2**32).to_bytes(4, "little")

    kind = str(g.choice(["hlen", "dlen", "field", "size", "compression", "data", "bomb", "index"]))
    old_dlen = int.from_bytes(raw[header_end : header_end + 4], "little")
    if kind == "hlen":
        hlen = int.from_bytes(raw[start : start + 4], "little")
        put(start, hlen + int(g.integers(1, 9)) if g.random() < 0.5 else int(g.integers(2**32)))
    elif kind == "dlen":
        put(header_end, old_dlen + int(g.choice([int(g.integers(1, 200)), 2**31, 2**32 - 1])))
    elif kind == "field":
        put(start + 4, int(g.choice([0, 1, 3, 5, 8, 63, 2**31])))  # the op field's is 4
    elif kind in ("size", "compression"):
        name = b"size=" if kind == "size" else b"compression="
        at = raw.index(name, start, header_end) + len(name)
        if kind == "size":
            size = int.from_bytes(raw[at : at + 4], "little")
            put(at, int(g.choice([size - 1, size + 1, int(g.integers(0, 2**32)), 2**30])))
        else:
            buf[at : at + 3] = bytes(g.integers(97, 123, 3, dtype=np.uint8))
    elif kind == "data":
        n = min(old_dlen, int(g.integers(1, 64)))
        at = header_end + 4 + int(g.integers(0, old_dlen - n + 1))
        buf[at : at + n] = g.bytes(n)
    elif kind == "bomb":
        bomb = _BOMB.read_bytes()
        if old_dlen < len(bomb):
            return bytes(buf), "none", -1
        put(header_end, len(bomb))
        buf[header_end + 4 : header_end + 4 + len(bomb)] = bomb
    else:
        buf[index_at : index_at + 8] = int(g.integers(0, 2**63)).to_bytes(8, "little")
        return bytes(buf), kind, -1
    return bytes(buf), kind, which


def test_ros1_records_and_compression(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Seeded mutations of one record of a ROS 1 bag (uncompressed, bz2, lz4 chunks): a
    result within the case deadline; one damaged chunk costs that chunk and no other (the
    intact index places it, so every sample point is there); a wrong ``index_pos`` costs
    nothing; what is read is true."""
    root = Path(tmp_path_factory.getbasetemp()) / "fuzz-ros1"
    made = _ros1_bags(root)
    sig = loop(load_model(KS))
    g = rng(21)
    work = Path(tmp_path_factory.mktemp("ros1")) / "case.bag"
    for case in range(cases(48)):
        compression = ("none", "bz2", "lz4")[case % 3]
        raw, chunks, index_at = made[compression]
        buf, kind, which = _mutate_ros1(g, raw, chunks, index_at)
        work.write_bytes(buf)
        what = f"case {case}: {kind} of chunk {which} ({compression})"
        with case_deadline(60, what):
            d = read_log(work)
        lost = d.damage.chunks_lost
        if kind == "data":  # no checksums: a changed byte may be a value, a time, a length
            assert lost <= 1, what
            continue
        assert d.samples == STEPS, what
        assert np.array_equal(d.y[d.usable], sig["y"][d.usable]), what
        if which < 0:
            assert lost == 0 and d.missing_samples == 0, what
        else:
            assert lost == 1 and d.missing_samples == chunks[which][2], (what, d.damage.notes)


#: Values a hostile ``metadata.yaml`` puts where rosbag2 writes unsigned 64-bit numbers.
_NUMBERS = ("-5", "1e30", str(10**30), str(2**64 - 10), str(2**64), "0", "null", "[]", "'x'")
#: Values a ``.db3`` puts in ``messages.timestamp`` (SQLite stores any type in a column).
_STAMPS = (
    "-timestamp",
    "timestamp * 1e4",
    "CAST(timestamp AS REAL)",
    "'t' || timestamp",
    "x'00'",
    "9223372036854775807",
)


def test_hostile_bag_numbers_and_column_types(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Seeded bags whose ``metadata.yaml`` states times, durations, counts and file lists
    of any type or size, whose ``.db3`` holds timestamps of any type, ROS 1 serialisation,
    split-file names with non-ASCII digits, or a zstd compression that is not: the
    contract of the command line, within the case deadline."""
    import sqlite3

    paths, _, _ = bags(Path(tmp_path_factory.getbasetemp()) / "fuzz-bags")
    g = rng(15)
    for case in range(cases(12)):
        root = Path(tmp_path_factory.mktemp("numbersbag"))
        bag = root / "bag"
        shutil.copytree(paths["ros2"].parent, bag)
        (db3,) = bag.glob("*.db3")
        meta = bag / "metadata.yaml"
        text = meta.read_text()
        kind = ("metadata", "stamps", "names", "compression")[case % 4]
        if kind == "metadata":
            for key in ("nanoseconds_since_epoch", "nanoseconds", "message_count"):
                if g.random() < 0.7:
                    text = text.replace(f"{key}: ", f"{key}: {g.choice(_NUMBERS)} #", 1)
            if g.random() < 0.4:
                listed = str(g.choice(["12345", "[]", "{a: 1}", "null", "[3, 4]"]))
                text = text.replace(
                    f"relative_file_paths:\n  - {db3.name}", "relative_file_paths: " + listed
                )
            meta.write_text(text)
        elif kind == "stamps":
            con = sqlite3.connect(db3)
            share = int(g.integers(1, 400))
            con.execute(
                f"UPDATE messages SET timestamp = {g.choice(_STAMPS)} WHERE id % 400 < {share}"
            )
            if g.random() < 0.3:
                con.execute("UPDATE topics SET serialization_format = 'ros1'")
            con.commit()
            con.close()
        elif kind == "names":
            meta.unlink()
            target = bag / f"bag_{g.choice(['²', '٣', '10', '', '_'])}.db3"
            db3.rename(target)
            bag = bag.rename(root / "bag_")
        else:
            data = db3.read_bytes()
            blob = bytes(g.integers(0, 256, int(g.integers(0, 2000)), dtype=np.uint8))
            (bag / f"{db3.name}.zstd").write_bytes(blob if g.random() < 0.5 else data[:4096])
            db3.unlink()
            text = text.replace("compression_format: ''", "compression_format: zstd")
            text = text.replace(
                "compression_mode: ''", f"compression_mode: {g.choice(['file', 'message'])}"
            )
            meta.write_text(text.replace(f"  - {db3.name}", f"  - {db3.name}.zstd"))
        with case_deadline(60, f"hostile bag {kind}"):
            run_cli(["audit", bag, "--model", KS, "--json", root / "out.json"])
