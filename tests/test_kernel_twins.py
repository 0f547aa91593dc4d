"""The kernels' twins (``Kernel.twin``) give the bits of the kernels' own source.

An interpreted call runs a kernel's twin when it has one (numpy's whole-array operations
or Python floats in the kernel's order of operations); ``tests/test_jit.py`` holds the
interpreted kernels to the compiled ones. Here the twins are held to the kernels'
source, interpreted: kernel by kernel on seeded inputs with the awkward values (NaN,
infinities, overflow, signed zeros, subnormals, framing errors), and whole audits with
every twin on against every twin off.
"""

from __future__ import annotations

import contextlib
import io
import json
import struct
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from confaudit import _exactsum, _jit
from confaudit.api import audit_arrays
from confaudit.cli import main
from confaudit.logs import fastpath
from confaudit.maths import blockstats


@pytest.fixture(autouse=True)
def _interpreted(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(_jit.ENV, "python")


@contextmanager
def no_twins() -> Iterator[None]:
    """Every kernel runs its own source (the twins set aside)."""
    saved = {k: k._twin for k in _jit.REGISTRY}
    for k in saved:
        k._twin = None
    try:
        yield
    finally:
        for k, t in saved.items():
            k._twin = t


def both(call: Callable[[], Any]) -> tuple[Any, Any]:
    # the source on numpy scalars warns of overflow (the audit's threads too)
    with no_twins(), np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        source = call()
    return call(), source


def awkward(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    a = rng.normal(size=shape) * 10.0 ** rng.integers(-5, 5, size=shape)
    flat = a.reshape(-1)
    picks = rng.choice(flat.shape[0], size=min(flat.shape[0], 12), replace=False)
    specials = [np.nan, np.inf, -np.inf, -0.0, 0.0, 1e308, -1e308, 5e-324, -2.5e-320, 1e200]
    for p, v in zip(picks, specials * 2, strict=False):
        flat[p] = v
    return a


def test_the_twinned_kernels_are_the_hot_ones() -> None:
    twinned = {k.name for k in _jit.REGISTRY if k._twin is not None}
    assert {
        "confaudit.logs.fastpath._scan",
        "confaudit.maths.estimators._replay_kernels.predictor",
        "confaudit._exactsum.add_array",
        "confaudit.maths.blockstats.error_rows",
        "confaudit.logs._place_kernels.place_block",
        "confaudit.maths._tap_kernels._householder_row",
        "confaudit.maths._tap_kernels.pre_array",
        "confaudit.maths._tap_kernels.window_step",
        "confaudit.maths.riccati._kernel_numba",
    } <= twinned


@pytest.mark.parametrize("seed", range(6))
def test_exact_sums(seed: int) -> None:
    rng = np.random.default_rng(seed)
    v = awkward(rng, (500,))
    if seed % 2:
        v = v[np.isfinite(v)]

    def run() -> tuple[list[int], int, list[int], int, list[int]]:
        acc = _exactsum.new_sum()
        acc[3] = 123  # carries to propagate
        _exactsum.add_array(acc, v)
        acc2 = _exactsum.new_sum()
        n2 = blockstats._finite_sum(v, acc2)
        acc3 = _exactsum.new_sum()
        n3 = blockstats._finite_rows_squares(v[: v.shape[0] // 5 * 5].reshape(-1, 5), acc3)
        return acc.tolist(), n2, acc2.tolist(), n3, acc3.tolist()

    twin, source = both(run)
    assert twin == source


def test_exact_sums_propagate_the_carries_where_the_kernel_does(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(_exactsum, "_NORMALISE", 7)
    v = np.random.default_rng(9).normal(size=40)

    def run() -> list[int]:
        acc = _exactsum.new_sum()
        _exactsum.add_array(acc, v[:3])
        _exactsum.add_array(acc, v)
        return acc.tolist()

    twin, source = both(run)
    assert twin == source


@pytest.mark.parametrize("seed", range(6))
def test_row_statistics(seed: int) -> None:
    rng = np.random.default_rng(seed)
    xc, xh = awkward(rng, (200, 3)), awkward(rng, (200, 3))

    def run() -> list[Any]:
        e, sq, norm = np.empty((200, 3)), np.empty(200), np.empty(200)
        blockstats.error_rows(xc, xh, 150 if seed % 2 else 10**9, e, sq, norm)
        n2 = np.empty(200)
        blockstats.norm_rows(xh, n2)
        r2 = np.empty(200)
        blockstats.row_squares(xc, r2)
        acc_e, acc_x = _exactsum.new_sum(), _exactsum.new_sum()
        t = blockstats._tail(e, xc, 40, 100, acc_e, acc_x)
        state = np.array([-1, -1, -1] if seed % 3 else [5, 7, -1], np.int64)
        blockstats._leak_known(sq, 1000, float(np.nanmedian(sq)), state)
        band, bnorm = np.empty((200, 3)), np.empty(200)
        blockstats.band_rows(xh, band, bnorm)
        first = blockstats.first_nonfinite_row(xc[seed * 10 :])
        clean = blockstats.first_nonfinite_row(np.ones((4, 2)))
        return [
            a.tobytes() if isinstance(a, np.ndarray) else a
            for a in (e, sq, norm, n2, r2, band, bnorm, acc_e, acc_x, t, state, first, clean)
        ]

    twin, source = both(run)
    assert twin == source


def _records(rng: np.random.Generator, count: int) -> bytes:
    out = bytearray()
    for _ in range(count):
        kind = rng.integers(0, 10)
        if kind < 7:  # a message
            payload = rng.bytes(int(rng.integers(0, 40)))
            body = struct.pack(
                "<HIQQ",
                int(rng.integers(0, 65536)),
                7,
                int(rng.integers(0, 2**64, dtype=np.uint64)),
                0,
            )
            body += payload
            out += struct.pack("<BQ", 5, len(body)) + body
        elif kind < 9:  # schema or channel
            body = rng.bytes(int(rng.integers(0, 30)))
            out += struct.pack("<BQ", 3 + int(kind == 8), len(body)) + body
        else:  # another record
            body = rng.bytes(int(rng.integers(0, 20)))
            out += struct.pack("<BQ", 12, len(body)) + body
    return bytes(out)


@pytest.mark.parametrize("seed", range(8))
def test_scan(seed: int) -> None:
    rng = np.random.default_rng(seed)
    data = bytearray(_records(rng, 300))
    if seed == 1:
        data = data[:-3]  # cut
    elif seed == 2:
        data += struct.pack("<BQ", 5, 10**6)  # a length past the end
    elif seed == 3:
        data += struct.pack("<BQ", 5, 4) + b"abcd"  # a message shorter than 22 bytes
    elif seed == 4:
        data += struct.pack("<BQ", 1, 2**64 - 1)  # a length of 2**64 - 1
    buf = np.frombuffer(bytes(data), np.uint8)

    def run() -> list[Any]:
        n = buf.shape[0]
        tables = [np.zeros(n // 31, np.int64) for _ in range(4)]
        other = np.zeros((5 if seed == 5 else 64, 3), np.int64)
        got = fastpath._scan(buf, *tables, other)
        rows = np.zeros((3, 16), np.uint8)
        fastpath._copy_rows(buf, np.array([0, 9, 17]), 16, rows)
        return [got, *(t.tobytes() for t in tables), other.tobytes(), rows.tobytes()]

    twin, source = both(run)
    assert twin == source


def _audit(y: np.ndarray, model: str, **options: Any) -> str:
    return json.dumps(audit_arrays(y, model, sample_time=0.5, **options).to_json())


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # K_U's diverging estimates (source)
@pytest.mark.parametrize(
    ("model", "gaps"),
    [("three-tank-KS.toml", False), ("three-tank-KS.toml", True), ("three-tank-KU.toml", True)],
)
def test_whole_audits(model: str, gaps: bool) -> None:
    rng = np.random.default_rng(11)
    y = rng.normal(size=(1500, 2))
    if gaps:
        y[rng.choice(1500, size=60, replace=False), rng.integers(0, 2)] = np.nan
        y[700:720] = np.nan
    twin, source = both(lambda: _audit(y, model))
    assert twin == source


@pytest.mark.parametrize("encoding", ["protobuf", "ros2"])
def test_whole_audits_of_recorded_logs(tmp_path: Path, encoding: str) -> None:
    log = tmp_path / "ks.mcap"
    argv = ["record", "three-tank-KS.toml", "-o", str(log), "--steps", "1500"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*argv, "--encoding", encoding, "--seed", "4"]) == 0

    def run() -> dict[str, Any]:
        out = tmp_path / "a.json"
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["audit", str(log), "--json", str(out), "--force"]) == 0
        doc: dict[str, Any] = json.loads(out.read_text())
        doc.pop("provenance", None)
        return doc

    twin, source = both(run)
    assert twin == source


@pytest.mark.parametrize("seed", range(5))
def test_riccati_steps(seed: int) -> None:
    from confaudit.maths import _riccati_kernels as kern

    rng = np.random.default_rng(seed)
    n, m = 3 + seed % 3, 1 + seed % 3
    Az, Cz = rng.normal(size=(n, n)), rng.normal(size=(m, n))
    Q, R = np.eye(n) * 0.1, np.eye(m) * 0.2
    S0 = rng.normal(size=(n, n))
    S0 = S0 @ S0.T
    if seed == 4:
        S0[1, 0] = np.nan  # the running maxima pass over NaN

    def run() -> list[Any]:
        S = S0.copy()
        AS, CS, Sy, Lc, K, F, FS, KR, new = (np.zeros_like(a) for a in kern.workspace(n, m))
        got: list[Any] = []
        for _ in range(4):
            kern.matmul(Az, S, AS)
            kern.innovation_covariance(Cz, S, R, CS, Sy)
            kern.cholesky(Sy, Lc)
            kern.gain(AS, Cz, Lc, K)
            kern.joseph_factors(Az, Cz, R, K, AS, CS, F, FS, KR)
            got.append(kern.joseph_update(Q, F, FS, K, KR, S, new))
            got.extend(a.tobytes() for a in (S, AS, CS, Sy, Lc, K, F, FS, KR, new))
        return got

    twin, source = both(run)
    assert twin == source


def _bits(a: Any) -> Any:
    """The bits of ``a``, every NaN as one: which NaN a product or sum of two NaNs keeps
    is the compiler's choice of operand order, the same computation in every other bit."""
    if a is None or isinstance(a, int | np.integer):
        return a
    f = np.array(a, dtype=np.float64)
    return np.where(np.isnan(f), np.nan, f).tobytes()


@pytest.mark.parametrize("seed", range(6))
def test_tapped_step_parts(seed: int) -> None:
    from confaudit.maths import _tap_kernels as kern

    rng = np.random.default_rng(seed)
    n, q, r = 3 + seed % 3, 1 + seed % 3, 2 + seed % 2
    cols = n + r
    sy = kern.TapSystem(
        A=rng.normal(size=(n, n)),
        L_xi=rng.normal(size=(n, r)),
        H=rng.normal(size=(q, n)),
        L_v=rng.normal(size=(q, r)),
        scale=np.ones(q),
        gain0=rng.normal(size=(n, q)),
    )
    U = awkward(rng, (n, n)) if seed % 2 else rng.normal(size=(n, n))
    V0, G0 = awkward(rng, (2, n, n)), rng.normal(size=(2, n, n))
    P = rng.normal(size=(n, n))
    rows = q + 3 * n

    def run() -> list[Any]:
        M = np.full((rows, cols), 7.0)
        v = np.full(cols, 3.0)
        got: list[Any] = []
        kern.pre_array(sy, U, True, M)
        got.append(_bits(M))
        if seed == 3:
            M[q + 1, :] = -0.0  # a zero row: no reflection
            M[q + 2, 2:] = 0.0  # nothing right of the pivot: vv == 0 or a sign flip
        for i, c in [(0, 0), (q, 1), (q + 1, 2), (q + 2, 3), (rows - 1, cols - 1), (1, cols)]:
            got.append(_bits(kern._householder_row(M, i, c, i + 1, rows, v)))
            got.extend((_bits(M), _bits(v)))
        own = kern._householder_row(M, q + n, 0, 0, rows, v)  # its own row in the range
        got.extend((_bits(own), _bits(M)))
        for c, add in [(0, False), (2, True), (cols, False), (1, True)]:
            out = np.full((n, n), 0.5)
            kern.gram(M, q, n, c, out, add)
            got.append(_bits(out))
        Pp, Un = np.zeros((n, n)), np.zeros((n, n))
        for c in (0, cols - n + 1, cols):
            kern.next_factor(M, q, c, Un, P, Pp)
            got.extend((_bits(Un), _bits(Pp)))
        V, G = V0.copy(), G0.copy()
        for first, c, close in [(0, 1, False), (1, 1, False), (0, 0, True), (2, 3, True)]:
            Ps, W = np.full((n, n), 9.0), np.full((n, cols), 9.0)
            kern.window_step(V, G, seed % 2, M, q + 2 * n, first, c, close, Ps, W)
            got.extend(_bits(a) for a in (V, G, Ps, W))
        return got

    twin, source = both(run)
    assert twin == source


@pytest.mark.parametrize(
    ("which", "sensors", "actuators", "estimate", "lag"),
    [
        ("KS", (0, 1), (), "predictor", 0),
        ("KU", (0,), (1,), "filter", 0),
        ("KI", (1,), (0, 1), "smoother", 7),  # noise-free actuator rows: eliminated
        ("KS", (), (0, 1), "smoother", 3),
    ],
)
def test_tapped_recursions(
    request: pytest.FixtureRequest,
    which: str,
    sensors: tuple[int, ...],
    actuators: tuple[int, ...],
    estimate: str,
    lag: int,
) -> None:
    from confaudit.maths.access import Access, Estimate, tap_model
    from confaudit.maths.closedloop import closed_loop
    from confaudit.maths.estimators.tapped import run_tapped
    from confaudit.maths.simulate import simulate
    from confaudit.maths.taprecursion import tap_recursion

    model = request.getfixturevalue(f"model_{which.lower()}")
    access = Access(sensors, actuators, Estimate(estimate), lag)
    tm = tap_model(model, closed_loop(model), access)
    b = simulate(model, 200, 5)
    y, u = np.array(b.y), np.array(b.u)
    y[100:104] = u[100:104] = np.nan

    def run() -> list[Any]:
        seq = tap_recursion(
            tm, 150, lag=lag, smooth_steps=60 if lag else None, store_diag=True, rtol=0.0
        )
        got = [seq.converged_at]
        got.extend(
            _bits(a)
            for a in (
                seq.predictor,
                seq.filter,
                seq.smoother,
                seq.predictor_diag,
                seq.filter_diag,
                seq.smoother_diag,
                seq.final_predictor,
                seq.final_filter,
                seq.final_smoother,
            )
        )
        r = run_tapped(model, access, y, u)
        got.extend(_bits(a) for a in (r.xc_hat, r.sigma_c_diag, r.nis, r.nis_dof))
        return got

    twin, source = both(run)
    assert twin == source


@pytest.mark.parametrize("seed", range(4))
def test_riccati_recursions(seed: int) -> None:
    from confaudit.maths.riccati import recursion

    rng = np.random.default_rng(seed)
    n, m = 3 + seed % 3, 1 + seed % 2
    Az = rng.normal(size=(n, n))
    Az *= (0.9 if seed % 2 else 1.3) / max(abs(np.linalg.eigvals(Az)))  # stable or not
    Cz, S0 = rng.normal(size=(m, n)), rng.normal(size=(n, n))
    Q, R = np.eye(n) * 0.1, np.eye(m) * 0.2

    def run() -> list[Any]:
        seq = recursion(Az, Cz, Q, R, S0 @ S0.T, 300, slice(1, n), store_diag=seed < 2)
        diag = None if seq.diag_c is None else seq.diag_c.tobytes()
        return [seq.converged_at, seq.trace_c.tobytes(), diag, seq.final.tobytes()]

    twin, source = both(run)
    assert twin == source
