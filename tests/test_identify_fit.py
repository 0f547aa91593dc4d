"""``identify --from-io`` reports the free-run simulation fit of ``u`` on a held-out part.

References: a plain per-sample loop of the controller from an initial state found by an
independent least-squares solve (``numpy.linalg.lstsq`` on observability rows built with
``matrix_power``), the fit formula of MATLAB's ``compare`` written out, the bundled logs
(their controller is right: a fit of 100 %), and a log whose controller changes at 70 %
(identified on the first controller, validated on the second: a poor fit).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from confaudit.cli import main
from confaudit.logs.read import read_log
from confaudit.logs.write import write_arrays
from confaudit.maths import simfit
from confaudit.maths.simfit import POOR_FIT, initial_samples, simulation_fit, true_runs

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"


def _fit_by_loop(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dy: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """The fit with one initial state from the first samples and a plain loop."""
    k = initial_samples(A.shape[0])
    O = np.vstack([C @ np.linalg.matrix_power(A, t) for t in range(k)])
    zs = np.zeros((k, C.shape[0]))
    for t in range(k):
        for j in range(t):
            zs[t] += C @ np.linalg.matrix_power(A, t - 1 - j) @ B @ dy[j]
        zs[t] += D @ dy[t]
    x = np.linalg.lstsq(O, (u[:k] - zs).reshape(-1), rcond=None)[0]
    u_hat = np.empty_like(u)
    for t in range(dy.shape[0]):
        u_hat[t] = C @ x + D @ dy[t]
        x = A @ x + B @ dy[t]
    return 100.0 * (
        1.0 - np.linalg.norm(u - u_hat, axis=0) / np.linalg.norm(u - u.mean(axis=0), axis=0)
    )


def _system(seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((3, 3))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((3, 2)), rng.standard_normal((2, 3)), rng.standard_normal((2, 2))


@pytest.mark.parametrize("block", [37, 1 << 15])
def test_the_fit_is_the_formula_on_a_plain_simulation(
    monkeypatch: pytest.MonkeyPatch, block: int
) -> None:
    monkeypatch.setattr(simfit, "BLOCK", block)  # the state carried across blocks
    A, B, C, D = _system(1)
    rng = np.random.default_rng(2)
    N = 600
    y = rng.standard_normal((N, 2)) + 0.5
    x = rng.standard_normal(3)
    u = np.empty((N, 2))
    for t in range(N):
        u[t] = C @ x + D @ (y[t] - 0.5)
        x = A @ x + B @ (y[t] - 0.5)
    exact = simulation_fit(A, B, C, D, np.full(2, 0.5), y, u, 200)
    assert exact.compared == 400 and exact.stretches == 1
    assert np.all(exact.fit > 100 - 1e-8)  # the initial state is recovered: u reproduced
    # a wrong model: the fit is the formula on the reference loop's simulation
    A2 = A + 0.05 * np.eye(3)
    u_noisy = u + 0.3 * rng.standard_normal(u.shape)
    got = simulation_fit(A2, B, C, D, np.full(2, 0.5), y, u_noisy, 200)
    want = _fit_by_loop(A2, B, C, D, y[200:] - 0.5, u_noisy[200:])
    assert np.allclose(got.fit, want, rtol=0, atol=1e-8)
    assert np.all(got.fit < 99)


def test_a_gap_in_y_restarts_and_missing_u_is_not_compared() -> None:
    A, B, C, D = _system(3)
    rng = np.random.default_rng(4)
    N = 800
    y = rng.standard_normal((N, 2))
    x = np.zeros(3)
    u = np.empty((N, 2))
    for t in range(N):
        u[t] = C @ x + D @ y[t]
        x = A @ x + B @ y[t]
    y[400:410] = np.nan
    u[600:620] = np.nan
    f = simulation_fit(A, B, C, D, np.zeros(2), y, u, 100)
    assert f.stretches == 2
    assert f.compared == 700 - 10 - 20
    assert np.all(f.fit > 100 - 1e-8)
    assert true_runs(~np.all(np.isfinite(u), axis=1)) == [(600, 620)]


def _identify(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict, str]:
    code = main(["identify", *args, "--json", "--force"])
    out = capsys.readouterr().out
    return code, json.loads(out) if code == 0 else {}, out


def test_a_right_controller_fits_the_held_out_part(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ks = str(SAMPLES / "three-tank-KS.mcap")
    code, doc, _ = _identify([ks, "--from-io", "-o", str(tmp_path / "m.toml")], capsys)
    assert code == 0
    assert doc["validation"] == 0.3
    assert doc["fit_samples"] == [0, 2800] and doc["validation_samples"] == [2800, 4000]
    assert min(doc["simulation_fit"]) > 90.0
    assert not doc["poor_fit"] and doc["poor_fit_threshold"] == POOR_FIT
    assert doc["warnings"] == [] and doc["y_offset_outside_data"] == []
    assert doc["simulation_compared_samples"] == 1200 and not doc["simulation_fit_in_sample"]
    assert doc["u_missing_samples"] == 0 and doc["dropped_messages"]["total"] == 0
    assert doc["residual"] < 1e-10  # the windowed figure is kept beside it
    assert main(["identify", ks, "--from-io", "-o", str(tmp_path / "m.toml"), "--force"]) == 0
    text = capsys.readouterr().out
    assert "simulation fit of u from y: 100.0 %, 100.0 % on the last 30%" in text
    assert "warning" not in text
    code, doc, _ = _identify(
        [ks, "--from-io", "--validation", "0", "-o", str(tmp_path / "m.toml")], capsys
    )
    assert doc["simulation_fit_in_sample"] and doc["validation_samples"] == [0, 4000]
    assert doc["windows"] == 4000 - 9


def test_a_controller_that_changes_halfway_fits_poorly_and_is_warned(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ks, ku = read_log(SAMPLES / "three-tank-KS.mcap"), read_log(SAMPLES / "three-tank-KU.mcap")
    assert ks.u is not None and ku.u is not None
    y = np.vstack([ks.y[:2800], ku.y[2800:]])
    u = np.vstack([ks.u[:2800], ku.u[2800:]])
    u[3500:3510] = np.nan
    log = tmp_path / "switch.mcap"
    with log.open("wb") as fh:
        write_arrays(fh, {"y": y, "u": u}, sample_time=0.5)
    out = str(tmp_path / "m.toml")
    code, doc, _ = _identify([str(log), "--from-io", "-o", out], capsys)
    assert code == 0
    # the realization of the first part is exact: the windowed residual cannot tell
    assert doc["residual"] < 1e-8
    assert doc["poor_fit"] and max(doc["simulation_fit"]) < POOR_FIT
    assert any(w.startswith("poor fit") for w in doc["warnings"])
    assert doc["u_missing_samples"] == 10 and doc["u_missing_ranges"] == [[3500, 3510]]
    assert main(["identify", str(log), "--from-io", "-o", out, "--force"]) == 0
    text = capsys.readouterr().out
    assert (
        "warning: poor fit" in text and "u missing at 10 samples in 1 run(s): [3500, 3510)" in text
    )
    assert "WARNING: poor fit" in Path(out).read_text()


def test_an_estimated_offset_outside_the_data_is_warned(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A constant added to ``u`` is explained by an operating point ``y0 = -G(1)^-1 c``:
    far outside the recorded ``y``; the fit stays good, the offset is warned about."""
    ks = read_log(SAMPLES / "three-tank-KS.mcap")
    assert ks.u is not None
    log = tmp_path / "shifted.mcap"
    with log.open("wb") as fh:
        write_arrays(fh, {"y": ks.y, "u": ks.u + 500.0}, sample_time=0.5)
    args = [str(log), "--from-io", "--estimate-offset", "-o", str(tmp_path / "m.toml")]
    code, doc, _ = _identify(args, capsys)
    assert code == 0
    lo = [r[0] for r in doc["y_range"]]
    hi = [r[1] for r in doc["y_range"]]
    outside = [j for j, v in enumerate(doc["y_offset"]) if not lo[j] <= v <= hi[j]]
    assert outside and doc["y_offset_outside_data"] == outside
    assert any("outside every recorded value" in w for w in doc["warnings"])
    assert min(doc["simulation_fit"]) > 90.0
    # within the data (the bundled log's own operating point, zero): no warning
    ks_path = str(SAMPLES / "three-tank-KS.mcap")
    code, doc, _ = _identify(
        [ks_path, "--from-io", "--estimate-offset", "-o", str(tmp_path / "m.toml")], capsys
    )
    assert doc["y_offset_outside_data"] == [] and doc["warnings"] == []


def test_validation_is_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ks = str(SAMPLES / "three-tank-KS.mcap")
    out = str(tmp_path / "m.toml")
    assert main(["identify", ks, "--from-io", "--validation", "1", "-o", out]) == 2
    assert "--validation: must be at least 0 and below 1" in capsys.readouterr().err
    assert main(["identify", ks, "--validation", "0.2", "-o", out]) == 2
    assert "--from-io" in capsys.readouterr().err
    short = tmp_path / "short.mcap"
    log = read_log(SAMPLES / "three-tank-KS.mcap")
    assert log.u is not None
    with short.open("wb") as fh:
        write_arrays(fh, {"y": log.y[:100], "u": log.u[:100]}, sample_time=0.5)
    assert main(["identify", str(short), "--from-io", "-o", out]) == 2
    err = capsys.readouterr().err
    assert "too few samples" in err and "[0, 70) of 100" in err and "--validation" in err
    assert main(["identify", str(short), "--from-io", "--validation", "0", "-o", out]) == 0


def test_a_constant_u_on_the_validation_part_has_no_fit_and_says_so(tmp_path: Path) -> None:
    from confaudit.workflows.identify_io import identify_io_log

    ks = read_log(SAMPLES / "three-tank-KS.mcap")
    assert ks.u is not None
    u = np.array(ks.u)
    u[2800:, 1] = 0.25  # the actuator pinned on the held-out part
    log = tmp_path / "pinned.mcap"
    with log.open("wb") as fh:
        write_arrays(fh, {"y": ks.y, "u": u}, sample_time=0.5)
    found = identify_io_log(log)
    assert np.isnan(found.check.fit.fit[1]) and found.check.fit.fit[0] > 90.0
    assert found.check.to_json()["simulation_fit"][1] is None
    assert any(w.startswith("no fit for u[1]") for w in found.check.warnings())


def test_the_least_squares_fit_to_xc_reports_the_free_run_fit_of_u(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With ``xc`` and ``u`` logged, the least-squares identification is judged by the same
    free run of ``u`` from ``y`` alone, in-sample (the regression used every sample)."""
    ks = read_log(SAMPLES / "three-tank-KS.mcap")
    assert ks.xc is not None and ks.u is not None
    out = str(tmp_path / "m.toml")
    code, doc, _ = _identify([str(SAMPLES / "three-tank-KS.mcap"), "-o", out], capsys)
    assert code == 0 and doc["residual_output"] < 1e-10
    assert doc["simulation_fit_in_sample"] and doc["validation_samples"] == [0, ks.samples]
    assert min(doc["simulation_fit"]) > 99.0 and not doc["poor_fit"] and doc["warnings"] == []
    # u from another run of the loop: y and xc still fit the state equation, u does not
    other = read_log(SAMPLES / "three-tank-KU.mcap")
    assert other.u is not None
    log = tmp_path / "wrong-u.mcap"
    with log.open("wb") as fh:
        write_arrays(fh, {"y": ks.y, "xc": ks.xc, "u": other.u[: ks.samples]}, sample_time=0.5)
    code, doc, _ = _identify([str(log), "-o", out], capsys)
    assert code == 0 and doc["residual_state"] < 1e-10
    assert doc["poor_fit"] and max(doc["simulation_fit"]) < POOR_FIT
    assert any(w.startswith("poor fit") for w in doc["warnings"])
    assert main(["identify", str(log), "-o", out, "--force"]) == 0
    assert "warning: poor fit" in capsys.readouterr().out
    assert "WARNING: poor fit" in Path(out).read_text()
