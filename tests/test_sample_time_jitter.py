"""A stated sample time held to the median spacing of log times that jitter: agreed when
it is within the median's own uncertainty (a few standard errors), refused when it is
not, the streaming reader deciding as the in-memory one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from confaudit.errors import LogError
from confaudit.logs import grid
from confaudit.logs.assemble import SAMPLE_TIME_RTOL
from confaudit.logs.read import read_log
from confaudit.logs.schemas import Encoding, channel_encoding
from confaudit.logs.stream import read_streamed
from confaudit.model.records import Model
from confaudit.workflows.audit_file import Selection, read_for_model

TS = 0.01
N = 2000
T0 = 1_700_000_000 * 10**9


def _log(path: Path, jitter: float, seed: int) -> np.ndarray:
    """``N`` samples at ``TS`` whose log times are off their instant by up to
    ``jitter/2 Ts`` either way (a spread of ``jitter Ts``); the times written."""
    rng = np.random.default_rng(seed)
    off = rng.uniform(-jitter / 2, jitter / 2, N) * TS * 1e9
    times = (T0 + np.arange(N) * TS * 1e9 + off).astype(np.int64)
    enc = channel_encoding(Encoding.PROTOBUF)
    y = rng.standard_normal((N, 2))
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=64 * 1024)
        w.start()
        sid = w.register_schema(enc.schema_name, enc.schema_encoding, enc.schema_data)
        ch = w.register_channel("/plant/y", enc.message_encoding, sid)
        for t, payload in zip(times.tolist(), enc.encode(y), strict=True):
            w.add_message(ch, t, payload, t, 0)
        w.finish()
    return times


def _median_spacing(times: np.ndarray) -> float:
    steps = np.diff(np.sort(times))
    return float(np.median(steps[steps > 0])) / 1e9


def _model(ts: float, model_ks: Model) -> Model:
    return Model(ts, model_ks.controller, model_ks.plant, "K_S")


def test_jittered_median_off_by_more_than_the_tolerance_agrees(
    tmp_path: Path, model_ks: Model
) -> None:
    path = tmp_path / "j.mcap"
    times = _log(path, 0.8, seed=5)
    spacing = _median_spacing(times)
    off = abs(spacing - TS) / TS
    assert off > SAMPLE_TIME_RTOL  # the fixed tolerance alone refuses it
    # the median's standard error, from the spacings' own spread: an independent estimate
    steps = np.diff(times).astype(np.float64)
    se = np.sqrt(np.pi / 2) * np.std(steps) / np.sqrt(steps.size) / 1e9
    assert abs(spacing - TS) < 3 * se
    log = read_log(path, model_sample_time=TS)
    assert (log.sample_time, log.sample_time_source) == (TS, "model")
    streamed = read_streamed(path, model_sample_time=TS)  # falls back or agrees alike
    assert (streamed.sample_time, streamed.sample_time_source) == (TS, "model")
    read_for_model(path, _model(TS, model_ks), Selection())  # not refused


@pytest.mark.parametrize(("jitter", "factor"), [(0.8, 1.2), (0.0, 1.005)])
def test_a_sample_time_beyond_the_uncertainty_is_still_refused(
    tmp_path: Path, model_ks: Model, jitter: float, factor: float
) -> None:
    path = tmp_path / "r.mcap"
    _log(path, jitter, seed=5)
    log = read_log(path, model_sample_time=TS * factor)
    assert log.sample_time_source == "message spacing"
    with pytest.raises(LogError, match="the model does not describe this log"):
        read_for_model(path, _model(TS * factor, model_ks), Selection())


def test_spacing_uncertainty_is_zero_without_jitter_and_scales_with_it() -> None:
    assert grid.spacing_uncertainty(np.array([10_000_000]), np.array([500])) == 0.0
    rng = np.random.default_rng(2)
    steps = rng.normal(1e7, 1e5, 4000).astype(np.int64)
    values, counts = np.unique(steps, return_counts=True)
    u = grid.spacing_uncertainty(values, counts.astype(np.int64))
    # 3 sqrt(pi/2) sigma / sqrt(n), sigma = 1e5 ns
    assert u == pytest.approx(3 * np.sqrt(np.pi / 2) * 1e5 / np.sqrt(4000) / 1e9, rel=0.1)
