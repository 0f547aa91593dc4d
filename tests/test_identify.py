"""Controller identification: the real TCLab log, exact recovery, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io

from confaudit.errors import IdentificationError
from confaudit.maths.identify import identify_controller

#: The real TCLab log, committed with its licence (sample_logs/tclab/data/README.md).
TCLAB = (
    Path(__file__).resolve().parents[1]
    / "sample_logs"
    / "tclab"
    / "data"
    / "DataOfTCLabForDetectorTuning.mat"
)


def _tclab() -> tuple[np.ndarray, np.ndarray, float]:
    d = scipy.io.loadmat(TCLAB)
    return d["TempMeasured"].T, d["deltaX_controller"].T, float(d["Tss"].ravel()[0]) - 273.15


def test_tclab_controller_is_identified_to_rounding() -> None:
    y, xc, y0 = _tclab()
    ident = identify_controller(y, xc, y_offset=np.full(2, y0))
    assert ident.residual_state < 1e-12
    assert round(ident.controller_spectral_radius, 3) == 0.948  # the README's rho(Ac)
    # independent check: replay the identified controller from xc(0) = 0
    xh = np.zeros(4)
    err = 0.0
    for k in range(y.shape[0] - 1):
        xh = ident.Ac @ xh + ident.Bc @ (y[k] - y0)
        err = max(err, float(np.max(np.abs(xh - xc[k + 1]))))
    assert err < 1e-9 * np.max(np.abs(xc))


def test_tclab_operating_point_is_estimated() -> None:
    y, xc, y0 = _tclab()
    ident = identify_controller(y, xc)
    assert ident.offset_estimated
    np.testing.assert_allclose(ident.y_offset, [y0, y0], atol=1e-9)


def _simulated(seed: int, n: int = 400, gaps: bool = False):
    rng = np.random.default_rng(seed)
    Ac = np.array([[0.6, 0.2, 0.0], [-0.1, 0.5, 0.3], [0.0, 0.1, -0.4]])
    Bc = rng.normal(size=(3, 2))
    Cc = rng.normal(size=(2, 3))
    Dc = rng.normal(size=(2, 2))
    y0 = np.array([40.0, -3.0])
    y = y0 + rng.normal(size=(n, 2))
    xc = np.zeros((n, 3))
    for k in range(n - 1):
        xc[k + 1] = Ac @ xc[k] + Bc @ (y[k] - y0)
    u = xc @ Cc.T + (y - y0) @ Dc.T
    if gaps:
        y[50:60] = np.nan
        xc[200] = np.nan
    return (Ac, Bc, Cc, Dc, y0), y, xc, u


@pytest.mark.parametrize("gaps", [False, True])
def test_exact_recovery(gaps: bool) -> None:
    (Ac, Bc, Cc, Dc, y0), y, xc, u = _simulated(1, gaps=gaps)
    ident = identify_controller(y, xc, u, y_offset=y0)
    for got, want in ((ident.Ac, Ac), (ident.Bc, Bc), (ident.Cc, Cc), (ident.Dc, Dc)):
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-10 * np.max(np.abs(want)))
    assert ident.residual_output < 1e-12
    est = identify_controller(y, xc, u)
    np.testing.assert_allclose(est.y_offset, y0, rtol=1e-9)
    np.testing.assert_allclose(est.Ac, Ac, rtol=1e-8, atol=1e-10)


def test_refuses_too_few_samples() -> None:
    _, y, xc, _ = _simulated(2, n=8)
    with pytest.raises(IdentificationError, match="too few"):
        identify_controller(y, xc)


def test_refuses_constant_measurement() -> None:
    (_, _, _, _, y0), y, xc, _ = _simulated(3)
    y[:] = y0  # no excitation: xc stays zero
    xc[:] = 0.0
    with pytest.raises(IdentificationError, match="rank-deficient"):
        identify_controller(y, xc, y_offset=y0)


def test_refuses_dependent_channels() -> None:
    (_, _, _, _, y0), y, xc, _ = _simulated(4)
    y[:, 1] = y[:, 0] - y0[0] + y0[1]  # two sensors reading the same deviation
    with pytest.raises(IdentificationError, match="rank-deficient"):
        identify_controller(y, xc, y_offset=y0)


def test_refuses_mismatched_lengths() -> None:
    _, y, xc, _ = _simulated(5)
    with pytest.raises(IdentificationError):
        identify_controller(y[:-1], xc)
