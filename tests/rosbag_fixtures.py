"""Real ROS bags of a simulated closed loop, written with rosbags' own writers.

One K_S loop (the paper's three-tank plant with its stable controller) is simulated once;
it is written as the MCAP log confaudit's importer writes (the reference), as ROS 2
sqlite3 bags and as ROS 1 bags, in three message layouts: ``std_msgs/Float64MultiArray``
per signal, ``std_msgs/Float64`` per channel, and ``sensor_msgs/Temperature`` (a message
with a header) for the first sensor.
"""

from __future__ import annotations

import functools
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from confaudit.logs.write import write_arrays
from confaudit.maths.simulate import simulate
from confaudit.model.file import bundled_model_path, load_model
from confaudit.model.records import Model

Format = Literal["ros1", "ros2"]
Layout = Literal["multiarray", "float64", "temperature"]
T0_NS = 1_700_000_000 * 10**9
STEPS = 400
MULTIARRAY = "std_msgs/msg/Float64MultiArray"
FLOAT64 = "std_msgs/msg/Float64"
TEMPERATURE = "sensor_msgs/msg/Temperature"


def loop(model: Model, steps: int = STEPS, seed: int = 16) -> dict[str, np.ndarray]:
    b = simulate(model, steps, seed)
    return {"y": b.y, "u": b.u, "xc": b.xc}


def grid_ns(k: int, ts: float) -> int:
    """The recorder's clock: sample ``k`` at ``T0 + round(k Ts 1e9)``."""
    return T0_NS + round(k * ts * 1e9)


def write_mcap(path: Path, sig: dict[str, np.ndarray], model: Model) -> None:
    with open(path, "wb") as fh:
        write_arrays(fh, sig, sample_time=model.sample_time, t0_ns=T0_NS)


def store(fmt: Format) -> Any:
    return get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)


def messages(
    fmt: Format, layout: Layout, sig: dict[str, np.ndarray], ts: float
) -> list[tuple[str, str, Callable[[int], Any]]]:
    """``(topic, type, k -> message)`` of every channel of the layout."""
    T = store(fmt).types

    def multi(key: str) -> Callable[[int], Any]:
        L = T["std_msgs/msg/MultiArrayLayout"]
        return lambda k: T[MULTIARRAY](layout=L(dim=[], data_offset=0), data=sig[key][k].copy())

    def scalar(key: str, i: int) -> Callable[[int], Any]:
        return lambda k: T[FLOAT64](data=float(sig[key][k, i]))

    out: list[tuple[str, str, Callable[[int], Any]]] = []
    if layout == "multiarray":
        out.append(("/plant/y", MULTIARRAY, multi("y")))
    elif layout == "float64":
        out += [(f"/tank/h{i}", FLOAT64, scalar("y", i)) for i in range(sig["y"].shape[1])]
    else:
        out.append(
            ("/tank/t0", TEMPERATURE, lambda k: temperature(fmt, sig["y"][k, 0], grid_ns(k, ts)))
        )
        out += [(f"/tank/h{i}", FLOAT64, scalar("y", i)) for i in range(1, sig["y"].shape[1])]
    out += [("/plant/u", MULTIARRAY, multi("u")), ("/controller/xc", MULTIARRAY, multi("xc"))]
    return out


def temperature(fmt: Format, value: float, stamp_ns: int, seq: int = 0) -> Any:
    T = store(fmt).types
    t = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    header = (
        T["std_msgs/msg/Header"](seq=seq, stamp=t, frame_id="tank")
        if fmt == "ros1"
        else T["std_msgs/msg/Header"](stamp=t, frame_id="tank")
    )
    return T[TEMPERATURE](header=header, temperature=float(value), variance=0.01)


def measurement_topics(layout: Layout, n_y: int = 2) -> list[str]:
    if layout == "multiarray":
        return ["/plant/y"]
    if layout == "float64":
        return [f"/tank/h{i}" for i in range(n_y)]
    return ["/tank/t0", *[f"/tank/h{i}" for i in range(1, n_y)]]


def write_bag(
    path: Path,
    fmt: Format,
    channels: Sequence[tuple[str, str, Callable[[int], Any]]],
    times: Callable[[str, int], int],
    steps: int,
    *,
    chunk_threshold: int = 8 * 1024,
    compression: Literal["none", "bz2", "lz4"] = "none",
) -> Path:
    """A bag of ``steps`` messages per channel, message ``k`` of a topic at ``times(topic, k)``
    (a ROS 1 bag's chunks compressed with ``compression``)."""
    ts = store(fmt)
    ser = ts.serialize_ros1 if fmt == "ros1" else ts.serialize_cdr
    if fmt == "ros1":
        w1 = Writer1(path)
        w1.chunk_threshold = chunk_threshold  # several chunks, so that a cut loses some
        if compression != "none":
            w1.set_compression(Writer1.CompressionFormat[compression.upper()])
        with w1:
            conns = [(w1.add_connection(t, m, typestore=ts), m, f) for t, m, f in channels]
            for k in range(steps):
                for (conn, m, f), (topic, _, _) in zip(conns, channels, strict=True):
                    w1.write(conn, times(topic, k), ser(f(k), m))
        return path
    with Writer2(path, version=9) as w2:
        conns2 = [(w2.add_connection(t, m, typestore=ts), m, f) for t, m, f in channels]
        for k in range(steps):
            for (conn, m, f), (topic, _, _) in zip(conns2, channels, strict=True):
                w2.write(conn, times(topic, k), ser(f(k), m))
    return path


def bag_of_loop(
    tmp: Path, fmt: Format, layout: Layout, sig: dict[str, np.ndarray], ts: float
) -> Path:
    """The loop as a bag: ``NAME.bag`` (ROS 1) or the bag directory ``NAME`` (ROS 2)."""
    name = f"loop-{fmt}-{layout}"
    path = tmp / (f"{name}.bag" if fmt == "ros1" else name)
    return write_bag(path, fmt, messages(fmt, layout, sig, ts), lambda _t, k: grid_ns(k, ts), STEPS)


def ros1_bag(
    root: Path, compression: Literal["none", "bz2", "lz4"] = "none"
) -> tuple[Path, dict[str, np.ndarray]]:
    """The K_S loop (``Float64MultiArray`` per signal) as a ROS 1 bag of chunks of 4 KiB
    (more than a dozen), compressed with ``compression``, and the loop's signals."""
    model = load_model(bundled_model_path("three-tank-KS.toml"))
    sig = loop(model)
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"loop-{compression}.bag"
    ts = model.sample_time
    chans = messages("ros1", "multiarray", sig, ts)
    write_bag(
        path,
        "ros1",
        chans,
        lambda _t, k: grid_ns(k, ts),
        STEPS,
        chunk_threshold=4 * 1024,
        compression=compression,
    )
    return path, sig


@functools.cache
def _intact_ros2_bag(root: Path) -> Path:
    model = load_model(bundled_model_path("three-tank-KS.toml"))
    root.mkdir(parents=True, exist_ok=True)
    return bag_of_loop(root, "ros2", "multiarray", loop(model), model.sample_time)


def ros2_bag_copy(tmp_path: Path, base: Path) -> Path:
    """A fresh copy (``tmp_path/bag``, its one file ``bag.db3``) of the K_S loop as an intact
    ROS 2 bag directory, written once below ``base`` (a session's temporary folder)."""
    out = tmp_path / "bag"
    shutil.copytree(_intact_ros2_bag(base / "intact-ros2-bag"), out)
    for db3 in out.glob("*.db3"):
        db3.rename(out / "bag.db3")
    meta = out / "metadata.yaml"
    meta.write_text(meta.read_text().replace("loop-ros2-multiarray.db3", "bag.db3"))
    return out
