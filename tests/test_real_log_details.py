"""Smaller things seen on real logs: a "did you mean" for a mistyped topic or field, a
ULog single-instance topic named ``NAME.0``, the fields offered for ``sensor_msgs/Imu``,
and ``identify --start/--end``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tests.rosbag_fixtures import FLOAT64, T0_NS, store, write_bag

from confaudit.cli import main
from confaudit.errors import LogError
from confaudit.logs.read import TopicField, read_log
from confaudit.model.records import Model
from confaudit.workflows.record import record

ULOG = Path(__file__).parent.parent / "sample_logs" / "ulog" / "sample_log_small.ulg"


def test_ulog_single_instance_topic_is_also_name_dot_zero() -> None:
    plain = read_log(ULOG, measurement=[TopicField("sensor_combined", "gyro_rad[0]")])
    dotted = read_log(ULOG, measurement=[TopicField("sensor_combined.0", "gyro_rad[0]")])
    assert dotted.samples == plain.samples > 100
    np.testing.assert_array_equal(dotted.y, plain.y)


@pytest.mark.parametrize(
    ("topic", "field", "hint"),
    [
        ("sensor_combine", "gyro_rad[0]", "(did you mean sensor_combined?)"),
        ("sensor_combined", "gyro_rads[0]", "(did you mean gyro_rad[0]?)"),
    ],
)
def test_a_mistyped_ulog_topic_or_field_gets_a_did_you_mean(
    topic: str, field: str, hint: str
) -> None:
    with pytest.raises(LogError) as info:
        read_log(ULOG, measurement=[TopicField(topic, field)])
    assert hint in str(info.value)


def _float64_bag(tmp_path: Path) -> Path:
    T = store("ros2").types
    channel = ("/tank/h0", FLOAT64, lambda k: T[FLOAT64](data=float(k)))
    return write_bag(tmp_path / "f", "ros2", [channel], lambda _t, k: T0_NS + k * 10**8, 20)


def test_a_mistyped_bag_topic_or_field_gets_a_did_you_mean(tmp_path: Path) -> None:
    bag = _float64_bag(tmp_path)
    with pytest.raises(
        LogError, match=r"topic /tank/h9 is not in the log \(did you mean /tank/h0\?\)"
    ):
        read_log(bag, measurement=[TopicField("/tank/h9")])
    with pytest.raises(LogError, match=r"no field 'dta' \(did you mean data\?\)"):
        read_log(bag, measurement=[TopicField("/tank/h0", "dta")])
    with pytest.raises(LogError) as info:
        read_log(bag, measurement=[TopicField("/tank/h0", "zzzz")])
    assert "did you mean" not in str(info.value)  # nothing close: no guess


def test_imu_suggestions_name_its_numeric_fields_not_only_covariances(tmp_path: Path) -> None:
    T = store("ros2").types
    imu = "sensor_msgs/msg/Imu"

    def message(k: int) -> object:
        t = T["builtin_interfaces/msg/Time"](sec=k, nanosec=0)
        v3 = T["geometry_msgs/msg/Vector3"]
        return T[imu](
            header=T["std_msgs/msg/Header"](stamp=t, frame_id="imu"),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=v3(x=0.1 * k, y=0.0, z=0.0),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=v3(x=0.0, y=0.0, z=9.81),
            linear_acceleration_covariance=np.zeros(9),
        )

    bag = write_bag(
        tmp_path / "imu", "ros2", [("/imu", imu, message)], lambda _t, k: T0_NS + k * 10**8, 20
    )
    with pytest.raises(LogError) as info:
        read_log(bag, measurement=[TopicField("/imu")])
    offered = str(info.value).split("numeric fields: ")[1]
    for name in (
        "angular_velocity.x",
        "angular_velocity.z",
        "linear_acceleration.z",
        "orientation.w",
    ):
        assert name in offered
    assert "covariance" not in offered
    # and the field it names is read
    log = read_log(bag, measurement=[TopicField("/imu", "angular_velocity.x")])
    np.testing.assert_allclose(log.y[:, 0], 0.1 * np.arange(20))


def test_identify_takes_a_window(
    tmp_path: Path, model_ks: Model, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "ks.mcap"
    record(model_ks, log, steps=400, seed=4)
    ts = model_ks.sample_time
    out = tmp_path / "m.toml"
    args = ["identify", str(log), "-o", str(out), "--json", "--whole-log"]
    assert main([*args, "--start", str(50 * ts), "--end", str(249 * ts)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["samples"] == 200 and doc["rows_used"] == 199
