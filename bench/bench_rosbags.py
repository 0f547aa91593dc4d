"""Time reading ROS bags and writing the audit MCAP file, beside the MCAP path.

The K_S loop of ``SAMPLES`` samples is written as an MCAP log (confaudit's importer), a
ROS 2 sqlite3 bag and a ROS 1 bag (rosbags' writers, ``Float64MultiArray`` per signal);
``read_log`` of each is timed, median of ``RUNS``, and so is ``read_log`` of a ROS 1 bag
cut at 60 % (the salvage walk). Then ``write_audit_mcap`` of the MCAP log's audit, with
its size.

    .venv/bin/python bench/bench_rosbags.py [--samples N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from confaudit.logs.read import read_log
from confaudit.model.file import bundled_model_path, load_model
from confaudit.outputs.foxglove.write import write_audit_mcap
from confaudit.workflows.audit_file import audit_file
from rosbag_fixtures import grid_ns, loop, messages, write_bag, write_mcap

RUNS = 3


def timed(fn: object, runs: int = RUNS) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=100_000)
    n = ap.parse_args().samples
    model = load_model(bundled_model_path("three-tank-KS.toml"))
    sig = loop(model, n, seed=1)
    ts = model.sample_time
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        mcap = d / "loop.mcap"
        write_mcap(mcap, sig, model)
        bags = {}
        for fmt in ("ros2", "ros1"):
            path = d / ("loop.bag" if fmt == "ros1" else "loop")
            t = time.perf_counter()
            chans = messages(fmt, "multiarray", sig, ts)  # type: ignore[arg-type]
            write_bag(path, fmt, chans, lambda _t, k: grid_ns(k, ts), n, chunk_threshold=1 << 20)  # type: ignore[arg-type]
            print(f"wrote {fmt} bag of {n:,} samples in {time.perf_counter() - t:.1f} s")
            bags[fmt] = path
        cut = d / "cut.bag"
        raw = bags["ros1"].read_bytes()
        cut.write_bytes(raw[: int(len(raw) * 0.6)])
        base = timed(lambda: read_log(mcap))
        print(f"read_log MCAP          {base:7.3f} s")
        for name, path in (
            ("ROS 2 .db3 dir", bags["ros2"]),
            ("ROS 1 .bag", bags["ros1"]),
            ("ROS 1 cut 60%", cut),
        ):
            t = timed(lambda p=path: read_log(p))
            print(f"read_log {name:<14}{t:7.3f} s  ({t / base:5.1f} x MCAP)")
        result = audit_file(mcap, model=(model, "K_S"))
        out = d / "audit.mcap"
        t = timed(lambda: write_audit_mcap(result, out), runs=1)
        print(f"write_audit_mcap       {t:7.3f} s  ({out.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
