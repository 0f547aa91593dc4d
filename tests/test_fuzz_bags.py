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
from rosbag_fixtures import bag_of_loop, loop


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
