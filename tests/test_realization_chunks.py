"""The chunked factorisation of ``realize_controller`` gives the direct MOESP's realization.

Reference: :func:`realization_refs.quadratic_realization`, the textbook computation with
the whole Hankel matrices in memory. Realizations are compared basis-free (their state
bases may differ by a similarity): Markov parameters, the spectrum of ``Ac``, the
singular values, the operating point, the residual and ``u`` simulated from ``y``, on
exact and on noisy data, with gaps, with the chunk size forced small so that the running
QR takes many steps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import confaudit.maths.realization as realization
from confaudit.logs.read import read_log
from confaudit.maths.realization import Realization, markov_parameters, realize_controller
from realization_refs import quadratic_realization

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
RTOL = 1e-8


def _simulate(r: Realization, dy: np.ndarray) -> np.ndarray:
    """``u`` of the realization driven by ``dy`` from the zero state (a plain loop)."""
    x = np.zeros(r.order)
    out = np.empty((dy.shape[0], r.Cc.shape[0]))
    for k in range(dy.shape[0]):
        out[k] = r.Cc @ x + r.Dc @ dy[k]
        x = r.Ac @ x + r.Bc @ dy[k]
    return out


def _assert_same(a: Realization, b: Realization, y: np.ndarray) -> None:
    assert a.order == b.order and a.windows == b.windows
    Ma = markov_parameters(a.Ac, a.Bc, a.Cc, a.Dc, 30)
    Mb = markov_parameters(b.Ac, b.Bc, b.Cc, b.Dc, 30)
    assert np.max(np.abs(Ma - Mb)) <= RTOL * np.max(np.abs(Mb))
    ea, eb = np.sort_complex(np.linalg.eigvals(a.Ac)), np.sort_complex(np.linalg.eigvals(b.Ac))
    assert np.max(np.abs(ea - eb)) <= RTOL * max(1.0, float(np.max(np.abs(eb))))
    assert np.allclose(a.singular_values, b.singular_values, rtol=RTOL, atol=1e-14)
    scale = max(1.0, float(np.max(np.abs(b.y_offset))))
    assert np.max(np.abs(a.y_offset - b.y_offset)) <= RTOL * scale
    assert a.residual == pytest.approx(b.residual, rel=RTOL, abs=1e-12)
    assert a.condition_number == pytest.approx(b.condition_number, rel=1e-6)
    dy = np.nan_to_num(y[:500] - b.y_offset)
    ua, ub = _simulate(a, dy), _simulate(b, dy)
    assert np.linalg.norm(ua - ub) <= RTOL * np.linalg.norm(ub)


@pytest.mark.parametrize("chunk_rows", [41, 97, 1 << 30])
@pytest.mark.parametrize("name", ["KS", "KU", "KI"])
@pytest.mark.parametrize("estimate", [True, False])
def test_chunked_equals_direct_on_the_bundled_logs(
    monkeypatch: pytest.MonkeyPatch, chunk_rows: int, name: str, estimate: bool
) -> None:
    log = read_log(SAMPLES / f"three-tank-{name}.mcap")
    assert log.u is not None
    y0 = np.array([0.7, -2.0])
    y = np.array(log.y) + y0
    y[700:713] = np.nan  # a gap: windows across it are skipped by both
    monkeypatch.setattr(realization, "CHUNK_BYTES", 8 * 41 * chunk_rows)
    kw = {} if estimate else {"y_offset": y0}
    a = realize_controller(y, log.u, **kw)  # type: ignore[arg-type]
    b = quadratic_realization(y, np.asarray(log.u), **kw)  # type: ignore[arg-type]
    _assert_same(a, b, y)


@pytest.mark.parametrize("order", [None, 2, 4])
def test_chunked_equals_direct_on_noisy_data(monkeypatch: pytest.MonkeyPatch, order: int) -> None:
    """Not an exact controller (noise on ``u``): the two still agree to rounding."""
    log = read_log(SAMPLES / "three-tank-KU.mcap")
    assert log.u is not None
    rng = np.random.default_rng(7)
    u = np.asarray(log.u) + 1e-2 * np.std(log.u) * rng.standard_normal(log.u.shape)
    monkeypatch.setattr(realization, "CHUNK_BYTES", 8 * 41 * 300)
    a = realize_controller(log.y, u, order=order)
    b = quadratic_realization(np.asarray(log.y), u, order=order)
    assert a.residual > 1e-4  # the data are not exact
    _assert_same(a, b, np.asarray(log.y))


def test_no_large_matrix_is_formed() -> None:
    """The factor is ``rows x rows`` whatever the length: tracemalloc's peak on 2e5
    samples stays below three times the arrays given (``y - y0`` and the window starts
    are copies as long as the log; the direct method's R alone would be 10 times them)."""
    import tracemalloc

    import scipy.signal

    rng = np.random.default_rng(3)
    N = 200_000
    y = rng.standard_normal((N, 2))
    # u_j = 1 / (z - a_j) y_j + 0.1 y_j: a diagonal controller of order 2
    u = np.column_stack(
        [scipy.signal.lfilter([0.0, 1.0], [1.0, -a], y[:, j]) for j, a in enumerate((0.9, 0.5))]
    )
    u += 0.1 * y
    tracemalloc.start()
    r = realize_controller(y, u, y_offset=np.zeros(2))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # the log itself is 6.4 MB; the direct method's R alone would be N x 41 x 8 = 66 MB
    assert peak < 3 * (y.nbytes + u.nbytes)
    assert r.order == 2 and r.residual < 1e-10
