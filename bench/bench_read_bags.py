"""Time the ROS bag readers at 10^5 and 10^6 messages: rate, and whether it stays linear.

The K_S loop is written with ``std_msgs/Float64`` per channel (four topics: two levels,
the input, the controller state; so ``N`` messages are ``N / 4`` samples) as a ROS 1
``.bag`` (rosbags' writer, chunks of 768 KiB as ``rosbag`` closes them, uncompressed and
bz2), as a ROS 2 ``.db3`` (rosbags' sqlite3 writer) and, for comparison, as the MCAP log
of the same samples (confaudit's importer: three messages a sample). ``read_log`` of each
is timed in this process (median of ``--runs``, after one warm-up read that compiles or
loads the kernels and warms the page cache), and printed with the messages per second,
the time per message at the larger size over that at the smaller (1.0: linear) and the
load average. For the ROS 1 bags the walk alone (framing and decompressing every record:
``walk_bag`` of the file's bytes) is timed too; the rest of ``read_log`` is the conversion
to CDR and the grid.

    .venv/bin/python bench/bench_read_bags.py [--messages 100000,1000000] [--runs 3]
        [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2

from confaudit.logs.read import TopicField, read_log
from confaudit.logs.rosbag1_walk import walk_bag
from confaudit.model.file import bundled_model_path, load_model
from rosbag_fixtures import grid_ns, loop, messages, store, write_mcap

#: ``rosbag``'s default chunk threshold.
CHUNK = 768 * 1024
LEVELS = (TopicField("/tank/h0"), TopicField("/tank/h1"))


def _write(path: Path, fmt: str, sig: dict[str, object], ts: float, n: int, bz2: bool) -> None:
    ros1 = fmt == "ros1"
    chans = messages("ros1" if ros1 else "ros2", "float64", sig, ts)  # type: ignore[arg-type]
    typestore = store("ros1" if ros1 else "ros2")
    ser = typestore.serialize_ros1 if ros1 else typestore.serialize_cdr
    if ros1:
        w1 = Writer1(path)
        w1.chunk_threshold = CHUNK
        if bz2:
            w1.set_compression(Writer1.CompressionFormat.BZ2)
        writer: object = w1
    else:
        writer = Writer2(path, version=9)
    with writer:  # type: ignore[attr-defined]
        conns = [(writer.add_connection(t, m, typestore=typestore), m, f) for t, m, f in chans]  # type: ignore[attr-defined]
        for k in range(n):
            stamp = grid_ns(k, ts)
            for conn, m, f in conns:
                writer.write(conn, stamp, ser(f(k), m))  # type: ignore[attr-defined]


def _median(fn: Callable[[], object], runs: int) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _line(messages: int, name: str, mib: float, took: float) -> None:
    print(
        f"  {messages:>9,} msgs  {name:<20} {mib:7.1f} MiB  {took:7.3f} s  "
        f"{messages / took / 1e6:6.3f} M msgs/s  (load {os.getloadavg()[0]:.2f})",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", default="100000,1000000")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--keep", type=Path, help="write the logs here, and reuse them if there")
    args = ap.parse_args()
    sizes = [int(float(s)) for s in args.messages.split(",")]
    model = load_model(bundled_model_path("three-tank-KS.toml"))
    ts = model.sample_time
    per_message: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for total in sizes:
            n = total // 4
            sig = loop(model, n, seed=1)
            d = (args.keep or Path(tmp)) / str(total)
            d.mkdir(parents=True, exist_ok=True)
            paths = {
                "MCAP": d / "loop.mcap",
                "ROS 1 .bag": d / "loop.bag",
                "ROS 1 .bag bz2": d / "loop-bz2.bag",
                "ROS 2 .db3": d / "loop2",
            }
            t = time.perf_counter()
            if not paths["MCAP"].exists():
                write_mcap(paths["MCAP"], {"y": sig["y"], "u": sig["u"], "xc": sig["xc"]}, model)
            for name, fmt, bz2 in (
                ("ROS 1 .bag", "ros1", False),
                ("ROS 1 .bag bz2", "ros1", True),
                ("ROS 2 .db3", "ros2", False),
            ):
                if not paths[name].exists():
                    _write(paths[name], fmt, sig, ts, n, bz2=bz2)
            paths["ROS 2 .db3"] = next(paths["ROS 2 .db3"].glob("*.db3"))
            print(
                f"{4 * n:,} messages ({n:,} samples) in each format "
                f"({time.perf_counter() - t:.0f} s to write)",
                flush=True,
            )
            for name, path in paths.items():
                sel = {} if name == "MCAP" else {"measurement": LEVELS}
                log = read_log(path, **sel)  # warm-up: kernels, page cache
                assert log.samples == n, (name, log.samples)
                assert not log.damage.damaged, (name, log.damage.notes)
                took = _median(lambda p=path, s=sel: read_log(p, **s), args.runs)
                size = path.stat().st_size / 2**20
                count = (3 if name == "MCAP" else 4) * n  # the MCAP log: y, u, xc per sample
                per_message.setdefault(name, []).append(took / count)
                _line(count, name, size, took)
                if name.startswith("ROS 1"):
                    walk = _median(lambda p=path: walk_bag(p.read_bytes()), args.runs)
                    per_message.setdefault(f"{name}, walk", []).append(walk / (4 * n))
                    _line(4 * n, f"{name}, walk", size, walk)
    if len(sizes) > 1:
        print(f"time per message at {sizes[-1]:,} over at {sizes[0]:,} (1.0 is linear):")
        for name, rates in per_message.items():
            print(f"  {name:<20} {rates[-1] / rates[0]:5.2f}")


if __name__ == "__main__":
    main()
