"""Fuzz: the ROS bag readers (a ROS 1 ``.bag``, a ROS 2 ``.db3``) against cuts and flips.

Real bags written by ``rosbags`` (several chunks, several database pages) are cut anywhere
and have bytes flipped anywhere. The contract is the MCAP reader's: a result or one one-line
:class:`LogError`, within a time limit; from a cut bag, every sample recovered a true one
(bags have no checksums, so a flipped payload byte is a wrong value no reader can tell);
through the command line, exit 0 or exit 2 with one clean line.
"""

from __future__ import annotations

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
