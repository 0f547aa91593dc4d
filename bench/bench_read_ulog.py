"""Audit a PX4 ULog of about an hour of flight: wall time and peak RSS.

No hour-long public log is at hand, so one is built from the real
``sample_logs/ulog/sample_log_small.ulg`` (pyulog's test log, BSD-3): its definitions,
info and parameters once, then the data messages of its 6.5 s of flight (those stamped
within the span of ``sensor_combined``, and the logging dropouts among them) repeated
with their ``timestamp`` fields shifted by one span each time, until the flight lasts
``--minutes``. Every topic keeps its own rate and jitter (gyro at 250 Hz, actuator
controls at ~400 Hz, ...), so the file is what a longer flight of that vehicle logs.

The audit is the command line's, in a child process (``bench/_child.py``: its own peak
RSS), with the roll-rate toy model of tests/test_read_ulog.py:

    .venv/bin/python bench/bench_read_ulog.py [--minutes 60] [--log PATH]
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pyulog import ULog

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _child import mb, run_child

SOURCE = Path(__file__).resolve().parent.parent / "sample_logs" / "ulog" / "sample_log_small.ulg"
TS = 0.004888  # the gyro's median spacing, s
MODEL = (
    Path(__file__).resolve().parents[1] / "tests" / "data" / "ulog" / "roll-rate-toy.toml"
).read_text()
_DATA, _ADD, _DROPOUT = ord("D"), ord("A"), ord("O")


def _timestamp_offsets(ulog: ULog) -> dict[int, int]:
    """msg_id -> where ``timestamp`` lies in its data message (after the msg_id)."""
    out = {}
    for d in ulog.data_list:
        off = 0
        for f in d.field_data:
            if f.field_name == "timestamp":
                out[d.msg_id] = off
                break
            off += ULog._UNPACK_TYPES[f.type_str][1]
    return out


def build(path: Path, minutes: float) -> tuple[int, float]:
    """Write the long log to ``path``; return its data messages and its flight seconds."""
    data = SOURCE.read_bytes()
    ulog = ULog(str(SOURCE))
    offsets = _timestamp_offsets(ulog)
    gyro = ulog.get_dataset("sensor_combined").data["timestamp"]
    first, last = int(gyro[0]), int(gyro[-1])
    span = last - first + round(TS * 1e6)  # us: one repeat after the other, one sample on
    pos, start = 16, None
    pieces: list[bytes] = []  # the data and dropout messages of the flight, in order
    stamps: list[int] = []  # where each piece's timestamp lies in the block (-1: none)
    block_len = 0
    while pos + 3 <= len(data):
        size, kind = struct.unpack_from("<HB", data, pos)
        end = pos + 3 + size
        if kind == _ADD and start is None:
            start = pos  # the data section begins with the first subscription
        if start is not None and kind in (_DATA, _DROPOUT):
            stamp = -1
            keep = kind == _DROPOUT
            if kind == _DATA:
                msg_id = struct.unpack_from("<H", data, pos + 3)[0]
                off = offsets.get(msg_id)
                if off is not None:
                    t = struct.unpack_from("<Q", data, pos + 5 + off)[0]
                    keep = first <= t <= last
                    stamp = block_len + 5 + off
            if keep:
                pieces.append(data[pos:end])
                stamps.append(stamp)
                block_len += end - pos
        pos = end
    assert start is not None
    block = np.frombuffer(b"".join(pieces), np.uint8)
    at = np.array([s for s in stamps if s >= 0], np.int64)
    gather = at[:, None] + np.arange(8)
    base = block[gather].copy().view("<u8").ravel()
    repeats = max(1, round(minutes * 60e6 / span))
    with path.open("wb") as fh:
        fh.write(data[:pos])  # the original file: definitions and its own data section
        for r in range(1, repeats):
            out = block.copy()
            out[gather] = (base + np.uint64(r * span)).view(np.uint8).reshape(-1, 8)
            fh.write(out.tobytes())
    return len(pieces) * repeats, repeats * span / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="flight to build (default 60)")
    ap.add_argument("--log", type=Path, help="reuse/keep the log at this path")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    folder = Path(tmp.name)
    path = args.log or folder / "flight.ulg"
    if not path.exists():
        t = time.perf_counter()
        messages, seconds = build(path, args.minutes)
        print(
            f"built {path.name}: {seconds / 60:.1f} min of flight, {messages:,} messages, "
            f"{path.stat().st_size / 2**20:,.0f} MiB in {time.perf_counter() - t:.1f} s"
        )
    model = folder / "model.toml"
    model.write_text(MODEL)
    out = folder / "audit.json"
    cmd = [sys.executable, "-m", "confaudit", "audit", str(path), "--model", str(model)]
    cmd += ["--measurement", "sensor_combined:gyro_rad[0]"]
    cmd += ["--actuator", "actuator_controls_0:control[0]"]
    cmd += ["--sample-time", str(TS), "--json", str(out)]
    run = run_child(cmd)
    doc = json.loads(out.read_text())
    print(
        f"confaudit audit: {doc['samples']:,} samples ({doc['samples'] * TS / 60:.1f} min at "
        f"{TS * 1e3:g} ms), verdict {doc['verdict']}: {run.seconds:.1f} s wall, "
        f"peak RSS {mb(run.peak_rss)}"
    )


if __name__ == "__main__":
    main()
