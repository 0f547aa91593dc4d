"""``identify --from-io``: the controller realized from ``y`` and ``u`` alone.

References: the true controller matrices the logs were recorded with. The state basis of
a realization is arbitrary, so what is compared is basis-free: the Markov parameters
``Dc, Cc Ac^k Bc`` (to 1e-8 relative), the spectrum of ``Ac`` and the output the
realization reproduces. Random minimal systems (hypothesis) driven by random inputs check
the method beyond the three-tank controllers.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit.cli import main
from confaudit.errors import IdentificationError
from confaudit.logs.read import read_log
from confaudit.logs.write import write_arrays
from confaudit.maths.realization import markov_parameters, realize_controller
from confaudit.model.file import load_model, loads_model, open_model
from confaudit.model.records import Model

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
#: Markov parameters compared: enough to determine a controller of order 3 twice over.
COUNT = 12


def _markov_error(
    model: Model, Ac: np.ndarray, Bc: np.ndarray, Cc: np.ndarray, Dc: np.ndarray
) -> float:
    c = model.controller
    assert c.C is not None and c.D is not None
    H = markov_parameters(c.A, c.B, c.C, c.D, COUNT)
    Hh = markov_parameters(Ac, Bc, Cc, Dc, COUNT)
    # per parameter, relative to the largest (D is zero for the three-tank controllers)
    scale = max(float(np.linalg.norm(h)) for h in H)
    return max(float(np.linalg.norm(Hh[k] - H[k])) for k in range(COUNT)) / scale


def _io_log(src: Path, dst: Path, rows: slice = slice(None)) -> Path:
    """``src`` without its controller state and model attachment: only ``y`` and ``u``."""
    log = read_log(src)
    assert log.u is not None
    with dst.open("wb") as fh:
        write_arrays(fh, {"y": log.y[rows], "u": log.u[rows]}, sample_time=log.sample_time)
    return dst


@pytest.mark.parametrize("name", ["KS", "KU", "KI"])
def test_the_bundled_logs_give_the_controllers_markov_parameters(name: str) -> None:
    log = read_log(SAMPLES / f"three-tank-{name}.mcap")
    model, _ = open_model(f"three-tank-{name}.toml")
    assert log.u is not None
    r = realize_controller(log.y, log.u)
    assert r.order == model.controller.n_c
    assert r.order_gap > 1e10
    assert _markov_error(model, r.Ac, r.Bc, r.Cc, r.Dc) < 1e-8
    true_eig = np.sort_complex(np.linalg.eigvals(model.controller.A))
    assert np.allclose(np.sort_complex(np.linalg.eigvals(r.Ac)), true_eig, atol=1e-8)
    assert np.all(np.abs(r.y_offset) < 1e-8)  # estimated: the log's operating point is 0
    assert r.residual < 1e-10


def test_cli_on_the_ks_log_without_xc_recovers_the_transfer_function_and_leaks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _io_log(SAMPLES / "three-tank-KS.mcap", tmp_path / "yu.mcap")
    assert read_log(log).xc is None and read_log(log).model_toml is None
    out = tmp_path / "ks-io.toml"
    assert main(["identify", str(log), "--from-io", "-o", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == "moesp" and doc["order"] == 3 and not doc["order_given"]
    model = load_model(out)
    assert model.controller.state_basis == "identified" and model.plant is None
    truth, _ = open_model("three-tank-KS.toml")
    c = model.controller
    assert c.C is not None and c.D is not None
    err = _markov_error(truth, c.A, c.B, c.C, c.D)
    assert err < 1e-8, err
    flat = np.array(doc["markov_parameters"]).reshape(-1, 2, 2)
    assert np.allclose(flat, markov_parameters(c.A, c.B, c.C, c.D, flat.shape[0]))
    # the audit with it: only the replica (no plant), judged on the actuator channel
    assert main(["audit", str(log), "--model", str(out), "--json", str(tmp_path / "a.json")]) == 0
    capsys.readouterr()
    audit = json.loads((tmp_path / "a.json").read_text())
    assert audit["verdict"] == "leaks"
    rep = audit["estimators"]["replica"]
    assert rep["final_error_rms"] is None
    assert rep["relative_final_actuator_error"] < 1e-8


def test_an_identified_model_is_never_compared_with_xc_entrywise(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ks = SAMPLES / "three-tank-KS.mcap"
    out = tmp_path / "ks-io.toml"
    assert main(["identify", str(ks), "--from-io", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "order 3" in text and "state basis: identified" in text
    assert main(["audit", str(ks), "--model", str(out), "--json", str(tmp_path / "a.json")]) == 0
    capsys.readouterr()
    doc = json.loads((tmp_path / "a.json").read_text())
    rep = doc["estimators"]["replica"]
    # the log has xc, in the true basis: the realization's is another one
    assert rep["final_error_rms"] is None and rep["observed_leak_time"] is None
    assert rep["relative_final_actuator_error"] < 1e-8
    # no xc to test the controller equation on, but the replay of u is a test: it passes
    assert doc["consistency"]["method"] == "actuator-replay"
    assert doc["consistency"]["actuator_replay"]["passed"] is True
    assert doc["model_matches_log"] is True


def test_the_model_file_keeps_the_state_basis(tmp_path: Path) -> None:
    text = 'sample_time = 1.0\n[controller]\nA = [[0.5]]\nB = [[1.0]]\nstate_basis = "identified"\n'
    m = loads_model(text)
    assert m.controller.state_basis == "identified"
    from confaudit.model.file import dumps_model

    assert loads_model(dumps_model(m)).controller.state_basis == "identified"
    with pytest.raises(Exception, match="state_basis"):
        loads_model(text.replace('"identified"', '"other"'))


def test_an_offset_is_estimated_or_taken_as_given() -> None:
    log = read_log(SAMPLES / "three-tank-KS.mcap")
    assert log.u is not None
    y0 = np.array([3.0, -1.5])
    est = realize_controller(log.y + y0, log.u)
    assert est.offset_estimated and np.allclose(est.y_offset, y0, rtol=0, atol=1e-8)
    given = realize_controller(log.y + y0, log.u, y_offset=y0)
    assert not given.offset_estimated and given.residual < 1e-10
    # a wrong offset given is not silently absorbed: the fit says it is not exact
    wrong = realize_controller(log.y + y0, log.u, y_offset=np.zeros(2))
    assert wrong.residual > 1e-6


def test_gaps_are_skipped_and_the_result_stays_exact() -> None:
    log = read_log(SAMPLES / "three-tank-KS.mcap")
    model, _ = open_model("three-tank-KS.toml")
    assert log.u is not None
    y = np.array(log.y)
    y[500:520] = np.nan
    y[2000] = np.nan
    r = realize_controller(y, log.u, y_offset=np.zeros(2))
    assert r.windows < log.samples - 19
    assert _markov_error(model, r.Ac, r.Bc, r.Cc, r.Dc) < 1e-8


def test_refusals_say_why(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ks = SAMPLES / "three-tank-KS.mcap"
    log = read_log(ks)
    assert log.u is not None
    with pytest.raises(IdentificationError, match="too few samples: .* need at least 82"):
        realize_controller(log.y[:60], log.u[:60])
    with pytest.raises(IdentificationError, match="do not excite the controller"):
        realize_controller(np.ones_like(log.y), log.u)
    with pytest.raises(IdentificationError, match="static function of y"):
        realize_controller(log.y, log.y @ np.array([[2.0, 0.0], [1.0, -1.0]]).T)
    with pytest.raises(IdentificationError, match="order"):
        realize_controller(log.y, log.u, order=40)
    short = _io_log(ks, tmp_path / "short.mcap", slice(0, 60))
    assert main(["identify", str(short), "--from-io", "-o", str(tmp_path / "x.toml")]) == 2
    assert "too few samples" in capsys.readouterr().err
    with (tmp_path / "const.mcap").open("wb") as fh:
        write_arrays(fh, {"y": np.ones_like(log.y), "u": log.u}, sample_time=0.5)
    assert (
        main(
            ["identify", str(tmp_path / "const.mcap"), "--from-io", "-o", str(tmp_path / "x.toml")]
        )
        == 2
    )
    assert "do not excite" in capsys.readouterr().err
    with (tmp_path / "y-only.mcap").open("wb") as fh:
        write_arrays(fh, {"y": log.y}, sample_time=0.5)
    assert (
        main(
            ["identify", str(tmp_path / "y-only.mcap"), "--from-io", "-o", str(tmp_path / "x.toml")]
        )
        == 2
    )
    assert "no actuator signal" in capsys.readouterr().err
    assert main(["identify", str(ks), "--order", "3", "-o", str(tmp_path / "x.toml")]) == 2
    assert "--from-io" in capsys.readouterr().err


def test_a_given_order_below_the_true_one_is_not_exact(capsys: pytest.CaptureFixture[str]) -> None:
    log = read_log(SAMPLES / "three-tank-KS.mcap")
    assert log.u is not None
    r = realize_controller(log.y, log.u, y_offset=np.zeros(2), order=2)
    assert r.order == 2 and r.order_given and r.residual > 1e-4


def test_the_text_summary_and_the_model_file_header(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.toml"
    assert (
        main(
            [
                "identify",
                str(SAMPLES / "three-tank-KU.mcap"),
                "--from-io",
                "--order",
                "3",
                "-o",
                str(out),
                "--y-offset",
                "0",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "order 3 (given)" in text and "y_offset [0.0, 0.0] (given)" in text
    head = out.read_text().splitlines()[:5]
    assert head[0].startswith("# Realized by confaudit identify --from-io")
    assert any("never xc entrywise" in line for line in head)


@st.composite
def _systems(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 3))
    p = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= draw(st.floats(0.3, 1.0)) / max(np.max(np.abs(np.linalg.eigvals(A))), 1e-9)
    return (
        A,
        rng.standard_normal((n, m)),
        rng.standard_normal((p, n)),
        rng.standard_normal((p, m)),
        np.array([seed]),
    )


def _minimal(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> bool:
    n = A.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
    obsv = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
    tol = 1e-6
    return bool(
        np.linalg.svd(ctrb, compute_uv=False)[-1] > tol * np.linalg.norm(ctrb)
        and np.linalg.svd(obsv, compute_uv=False)[-1] > tol * np.linalg.norm(obsv)
    )


@settings(max_examples=25, deadline=None)
@given(_systems())
def test_random_minimal_systems_are_realized_exactly(system: tuple[np.ndarray, ...]) -> None:
    A, B, C, D, seed = system
    if not _minimal(A, B, C):
        return
    rng = np.random.default_rng(int(seed[0]) + 1)
    N = 600
    uin = rng.standard_normal((N, B.shape[1]))
    x = rng.standard_normal(A.shape[0])
    out = np.empty((N, C.shape[0]))
    for k in range(N):  # a plain loop: the reference data
        out[k] = C @ x + D @ uin[k]
        x = A @ x + B @ uin[k]
    r = realize_controller(uin, out, y_offset=np.zeros(B.shape[1]))
    assert r.order == A.shape[0]
    H = markov_parameters(A, B, C, D, 2 * A.shape[0] + 2)
    Hh = r.markov(H.shape[0])
    scale = max(float(np.linalg.norm(h)) for h in H)
    assert max(float(np.linalg.norm(Hh[k] - H[k])) for k in range(H.shape[0])) < 1e-8 * scale


def test_write_arrays_fixture_is_real_mcap(tmp_path: Path) -> None:
    """The logs above are real MCAP files: their bytes start with the MCAP magic."""
    buf = io.BytesIO()
    write_arrays(buf, {"y": np.zeros((3, 2))}, sample_time=0.5)
    assert buf.getvalue()[:5] == b"\x89MCAP"


def test_an_identified_attacker_model_is_judged_basis_free(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``audit --attacker-model`` with a realization: the truth from the log's attachment,
    the verdict on the free response, the errors on the actuator channel."""
    ks = SAMPLES / "three-tank-KS.mcap"
    io_log = _io_log(ks, tmp_path / "yu.mcap")
    realized = tmp_path / "r.toml"
    assert main(["identify", str(io_log), "--from-io", "-o", str(realized)]) == 0
    out = tmp_path / "a.json"
    args = ["audit", str(ks), "--attacker-model", str(realized), "--json", str(out)]
    assert main([*args, "--horizon", "5000"]) == 0
    capsys.readouterr()
    doc = json.loads(out.read_text())
    assert doc["attacker_model"]["measure"] == "free-response"
    assert doc["attacker_model"]["state_basis"] == "identified"
    assert doc["verdict"] == "leaks" and doc["residual_ratio"] < 1e-9
    rep = doc["estimators"]["replica"]
    assert rep["final_error_rms"] is None and rep["computed_final_error_rms"] is None
    assert rep["final_actuator_error_rms"] < 1e-12
    assert rep["computed_final_actuator_error_rms"] < 1e-6
