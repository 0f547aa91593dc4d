"""Replaying a log block by block gives the whole-log replay to the bit (both engines).

The reference is the estimators replayed over the whole log in one call; the same
measurements are then cut into blocks at random places (hypothesis), each block stepped
from the state the previous one left, and every output (estimates, innovations, their
covariances, NIS, ``diag Sc``, the frozen flags, the final covariance, the gain and
the convergence step) must be bitwise equal. Gaps (NaN rows) are put where the blocks
are cut and elsewhere, since a gap un-freezes the covariance recursion.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit.maths.estimators.replay import (
    EstimatorOptions,
    make_steppers,
    missing_samples,
    run_estimators,
)
from confaudit.maths.estimators.steppers import PredictorStepper
from confaudit.maths.simulate import simulate
from confaudit.model.file import bundled_model_path, load_model

N = 1200


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bitwise equality (NaN equal to NaN of the same bits)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def _log(name: str, seed: int, gaps: list[tuple[int, int]]) -> tuple[object, np.ndarray]:
    model = load_model(bundled_model_path(f"three-tank-{name}"))
    y = simulate(model, N, seed).y - np.asarray(model.controller.y_offset or 0.0)
    y = np.array(y)
    for a, b in gaps:
        y[a:b] = np.nan
    return model, y


@settings(max_examples=12, deadline=None)
@given(
    name=st.sampled_from(["KS", "KU", "KI"]),
    backend=st.sampled_from(["numba", "numpy"]),
    cuts=st.lists(st.integers(1, N - 1), min_size=1, max_size=8, unique=True),
    gap=st.integers(0, N - 40),
)
def test_blocks_equal_the_whole_log(name: str, backend: str, cuts: list[int], gap: int) -> None:
    cuts = sorted(cuts)
    gaps = [(gap, gap + 7), (cuts[0], cuts[0] + 3)]
    model, y = _log(name, 3, gaps)
    opt = EstimatorOptions(store_covariance=True)
    whole = run_estimators(model, y, backend=backend, options=opt)  # type: ignore[arg-type]
    steps = make_steppers(model, backend=backend, options=opt)  # type: ignore[arg-type]
    assert set(steps) == set(whole)
    miss = missing_samples(y)
    edges = [0, *cuts, N]
    for est, stepper in steps.items():
        parts = [stepper.step(y[a:b], miss[a:b]) for a, b in itertools.pairwise(edges)]
        assert [p.k0 for p in parts] == edges[:-1]
        ref = whole[est]
        assert _same(np.concatenate([p.xc_hat for p in parts]), ref.xc_hat)
        if not isinstance(stepper, PredictorStepper):
            continue
        for field, attr in (
            ("innovation", "innovation"),
            ("innovation_cov", "innovation_cov"),
            ("nis", "nis"),
            ("sigma_c_diag", "sigma_c_diag"),
            ("gain_constant", "gain_constant"),
            ("covariance", "covariance"),
        ):
            got = np.concatenate([getattr(p, field) for p in parts])
            assert _same(got, getattr(ref, attr)), (est, field)
        assert _same(stepper.final_covariance, ref.final_covariance)  # type: ignore[attr-defined]
        assert _same(stepper.gain, ref.gain)  # type: ignore[attr-defined]
        assert stepper.converged_at == ref.converged_at  # type: ignore[attr-defined]


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_one_sample_blocks_after_convergence(backend: str) -> None:
    """Single-sample blocks straddling the freeze of the covariance and a later gap."""
    model, y = _log("KS", 5, [(700, 703)])
    whole = run_estimators(model, y, backend=backend)  # type: ignore[arg-type]
    conv = whole["kalman"].converged_at  # type: ignore[union-attr]
    assert conv is not None and conv < 690
    steps = make_steppers(model, backend=backend)  # type: ignore[arg-type]
    miss = missing_samples(y)
    edges = [0, conv - 2, *range(conv - 1, conv + 3), 699, 700, 701, 702, 703, N]
    for est, stepper in steps.items():
        parts = [stepper.step(y[a:b], miss[a:b]) for a, b in itertools.pairwise(edges)]
        assert _same(np.concatenate([p.xc_hat for p in parts]), whole[est].xc_hat)


#: Tap sets and kinds of the tapped attacker: sensors only, an actuator row
#: beside them, every kind, the smoother at lags shorter and longer than a block.
TAPS = [
    ((0, 1), (), "predictor", 0),
    ((0,), (1,), "filter", 0),
    ((0, 1), (0,), "smoother", 5),
    ((1,), (), "smoother", 40),
]


@settings(max_examples=16, deadline=None)
@given(
    name=st.sampled_from(["KS", "KU"]),
    backend=st.sampled_from(["numba", "numpy"]),
    tap=st.sampled_from(TAPS),
    cuts=st.lists(st.integers(1, N - 1), min_size=1, max_size=8, unique=True),
    gap=st.integers(0, N - 40),
)
def test_tapped_blocks_equal_the_whole_log(
    name: str, backend: str, tap: tuple[tuple[int, ...], tuple[int, ...], str, int],
    cuts: list[int], gap: int,
) -> None:  # fmt: skip
    """The tapped predictor, filter and fixed-lag smoother stepped in blocks: every output
    of every sample bitwise that of one block, whatever the cuts (the smoother's outputs
    lag ``L`` samples behind its blocks and the last block hands on the rest)."""
    from confaudit.maths.access import Access, Estimate
    from confaudit.maths.estimators.tapped import TappedStepper, run_tapped

    sensors, actuators, kind, lag = tap
    cuts = sorted(cuts)
    model = load_model(bundled_model_path(f"three-tank-{name}"))
    run = simulate(model, N, 7)
    y, u = np.array(run.y), np.array(run.u)
    y[gap : gap + 7] = np.nan
    u[cuts[0] : cuts[0] + 3] = np.nan
    access = Access(sensors, actuators, Estimate(kind), lag)
    whole = run_tapped(model, access, y, u, backend=backend)  # type: ignore[arg-type]
    stepper = TappedStepper(model, access, backend)  # type: ignore[arg-type]
    miss = missing_samples(y)
    edges = [0, *cuts, N]
    parts = [
        stepper.step(y[a:b], miss[a:b], u=u[a:b], last=b == N) for a, b in itertools.pairwise(edges)
    ]
    assert sum(p.rows for p in parts) == N
    assert [p.k0 for p in parts] == list(itertools.accumulate([0] + [p.rows for p in parts[:-1]]))
    for field, attr in (
        ("xc_hat", "xc_hat"),
        ("z", "x_hat"),
        ("innovation", "innovation"),
        ("innovation_cov", "innovation_cov"),
        ("nis", "nis"),
        ("dof", "nis_dof"),
        ("sigma_c_diag", "sigma_c_diag"),
        ("gain_constant", "gain_constant"),
        ("missing", "missing"),
    ):
        got = np.concatenate([getattr(p, field) for p in parts])
        assert _same(got, getattr(whole, attr)), field
    if kind == "smoother":
        assert np.isnan(whole.xc_hat[N - lag :]).all() and np.isfinite(whole.xc_hat[N // 2]).all()
    assert _same(stepper.final_covariance, whole.final_covariance)
    assert _same(stepper.gain, whole.gain)
    assert stepper.converged_at == whole.converged_at
