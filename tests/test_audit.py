"""``confaudit audit`` end to end: sample logs, foreign logs, damage, consistency, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer as Ros2Writer

from confaudit.audit.core import AuditOptions
from confaudit.cli import main
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.simulate import simulate
from confaudit.maths.theory import TheoryOptions
from confaudit.model.file import bundled_model_path, load_model
from confaudit.workflows.audit_file import Selection, audit_file, load_audit_model
from confaudit.workflows.record import record

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs"
FAST = AuditOptions(theory=TheoryOptions(horizon=20_000))


def _audit_json(args: list[str], tmp_path: Path) -> dict:
    out = tmp_path / "audit.json"
    assert main(["audit", *args, "--json", str(out), "--horizon", "20000"]) == 0
    return json.loads(out.read_text())


@pytest.mark.parametrize("suffix", ["", "-ros2", "-json"])
def test_ks_logs_leak_to_rounding_in_every_encoding(suffix, tmp_path) -> None:
    doc = _audit_json([str(SAMPLES / f"three-tank-KS{suffix}.mcap")], tmp_path)
    assert doc["verdict"] == "leaks"
    assert doc["samples"] == 4000
    assert doc["missing_samples"] == 0
    assert doc["damaged"] is False
    assert doc["model_matches_log"] is True
    for name in ("kalman", "observer", "replica"):
        assert doc["estimators"][name]["relative_final_error"] < 1e-12


def test_ku_log_matches_the_riccati_limit(tmp_path) -> None:
    doc = _audit_json([str(SAMPLES / "three-tank-KU.mcap")], tmp_path)
    assert doc["verdict"] == "confidential"
    k = doc["estimators"]["kalman"]
    # the mean squared error over the last 400 samples estimates tr Sc_inf = 1.699; its
    # samples are correlated (error dynamics with rho ~ 0.77), so allow +-35 %
    assert (
        0.65 * doc["attacker_error_trace"]
        < k["final_error_rms"] ** 2
        < 1.35 * doc["attacker_error_trace"]
    )
    assert doc["estimators"]["replica"]["diverged_at"] is not None  # Theorem 2: no fixed gain


@pytest.mark.slow
def test_ki_log_leaks_slowly(tmp_path) -> None:
    doc = _audit_json([str(SAMPLES / "three-tank-KI.mcap")], tmp_path)
    assert doc["verdict"] == "leaks-slowly"
    assert doc["convergence"] == "sub-exponential"
    rel = doc["estimators"]["kalman"]["relative_final_error"]
    assert 1e-5 < rel < 0.05  # converging, but far from rounding level after 4000 samples


def test_wrong_model_is_flagged_by_the_consistency_test(tmp_path) -> None:
    doc = _audit_json(
        [str(SAMPLES / "three-tank-KS.mcap"), "--model", "three-tank-KU.toml"], tmp_path
    )
    assert doc["model_matches_log"] is False
    assert doc["consistency"]["p_value"] < 1e-3


def test_fail_on_leak_exit_status(tmp_path) -> None:
    args = ["audit", str(SAMPLES / "three-tank-KS.mcap"), "--horizon", "2000"]
    assert main([*args, "--fail-on-leak"]) == 3
    assert main(args) == 0
    assert (
        main(["audit", str(SAMPLES / "three-tank-KU.mcap"), "--fail-on-leak", "--horizon", "2000"])
        == 0
    )


def _ros2_foreign_log(path: Path, *, two_sensors: bool) -> None:
    """A log as another lab's ROS 2 logger would write it: other topics, other fields."""
    model = load_model(bundled_model_path("three-tank-KS.toml"))
    sim = simulate(model, 3000, seed=5)
    with open(path, "wb") as fh:
        w = Ros2Writer(fh)
        levels = w.register_msgdef("tank_msgs/msg/Levels", "float64[] levels\nstring frame_id\n")
        scalar = w.register_msgdef("std_msgs/msg/Float64", "float64 data\n")
        state = w.register_msgdef("ctrl_msgs/msg/State", "float64[] internal\n")
        t0 = 1_650_000_000_000_000_000
        for k in range(sim.y.shape[0]):
            t = t0 + k * 500_000_000
            if two_sensors:
                w.write_message("/tank2/level", scalar, {"data": float(sim.y[k, 0])}, t, t, k)
                w.write_message("/tank3/level", scalar, {"data": float(sim.y[k, 1])}, t, t, k)
            else:
                w.write_message(
                    "/tanks/levels",
                    levels,
                    {"levels": sim.y[k].tolist(), "frame_id": "lab"},
                    t,
                    t,
                    k,
                )
            w.write_message("/ctrl/state", state, {"internal": sim.xc[k].tolist()}, t, t, k)
        w.finish()


@pytest.mark.parametrize("two_sensors", [False, True])
def test_foreign_ros2_log(two_sensors, tmp_path) -> None:
    log = tmp_path / "foreign.mcap"
    _ros2_foreign_log(log, two_sensors=two_sensors)
    meas = (
        ["--measurement", "/tank2/level:data", "--measurement", "/tank3/level:data"]
        if two_sensors
        else ["--measurement", "/tanks/levels:levels"]
    )
    doc = _audit_json(
        [
            str(log),
            "--model",
            "three-tank-KS.toml",
            *meas,
            "--controller-state",
            "/ctrl/state:internal",
        ],
        tmp_path,
    )
    assert doc["samples"] == 3000
    assert doc["verdict"] == "leaks"
    assert doc["model_matches_log"] is True
    assert doc["estimators"]["kalman"]["relative_final_error"] < 1e-12


def test_foreign_log_without_model_is_one_line_exit_2(tmp_path, capsys) -> None:
    log = tmp_path / "foreign.mcap"
    _ros2_foreign_log(log, two_sensors=False)
    assert main(["audit", str(log), "--measurement", "/tanks/levels:levels"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "--model" in err


@pytest.fixture(scope="module")
def long_ks(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("logs") / "ks.mcap"
    record(load_model(bundled_model_path("three-tank-KS.toml")), path, steps=20_000, seed=3)
    return path


@pytest.mark.parametrize("fraction", [0.13, 0.37, 0.61, 0.88, 0.97])
def test_truncated_log_is_audited_on_what_survives(long_ks, tmp_path, fraction) -> None:
    data = long_ks.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    model = load_audit_model("three-tank-KS.toml")
    res = audit_file(cut, model=model, options=FAST)
    doc = res.to_json()
    assert doc["damaged"] is True
    assert doc["damage"]["truncated"] is True
    n_ok = res.log.samples - res.log.missing_samples
    # every chunk before the cut survives: at most one chunk's worth (~1600 samples) is lost
    assert n_ok >= fraction * 20_000 - 2000
    assert doc["estimators"]["kalman"]["relative_final_error"] is None or (
        doc["estimators"]["kalman"]["relative_final_error"] < 1e-9
    )
    json.dumps(doc)  # serialisable: no NaN or infinity sneaks in


def test_flipped_bytes_in_a_chunk_are_reported(long_ks, tmp_path) -> None:
    data = bytearray(long_ks.read_bytes())
    rng = np.random.default_rng(0)
    for pos in rng.integers(len(data) // 4, len(data) // 2, size=3):
        data[pos] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    res = audit_file(bad, model=load_audit_model("three-tank-KS.toml"), options=FAST)
    assert res.log.damage.damaged
    assert res.log.damage.chunks_lost >= 1
    assert res.log.missing_samples > 0
    assert res.log.damage.missing_ranges
    # the gaps are prediction-only steps: after each one the kalman re-converges
    assert res.estimators["kalman"].summary.relative_final_error < 1e-9


def test_gaps_are_counted_and_not_joined(long_ks, tmp_path) -> None:
    res = audit_file(
        long_ks,
        model=load_audit_model("three-tank-KS.toml"),
        selection=Selection(start=100.0, end=2100.0),
        options=FAST,
    )
    assert res.log.samples == 4001 or res.log.samples == 4000
    k = res.estimators["kalman"]
    assert k.summary.relative_final_error < 1e-9
    # a listener who starts mid-run faces the prior again: the first estimate is 0
    np.testing.assert_array_equal(res.series.estimators["kalman"]["estimate"].head[0], 0.0)


@pytest.mark.parametrize(
    ("content", "needle"),
    [(b"", "empty"), (b"not an mcap file at all" * 10, "MCAP"), (b"\x89MCAP0\r\n", "")],
)
@pytest.mark.slow
def test_bad_files_exit_2_without_traceback(content, needle, tmp_path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    proc = subprocess.run(
        [sys.executable, "-m", "confaudit", "audit", str(bad), "--model", "three-tank-KS.toml"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1
    assert needle.lower() in proc.stderr.lower()


def test_dimension_mismatch_is_one_line(tmp_path, capsys) -> None:
    only = tmp_path / "scalar.toml"
    only.write_text("sample_time = 0.5\n[controller]\nA = 0.5\nB = 1.0\n")
    assert main(["audit", str(SAMPLES / "three-tank-KS.mcap"), "--model", str(only)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1


def test_controller_only_model_runs_the_replica(tmp_path) -> None:
    c = load_model(bundled_model_path("three-tank-KS.toml")).controller
    only = tmp_path / "ctrl.toml"
    from confaudit.model.file import save_model
    from confaudit.model.records import Controller, Model

    save_model(Model(0.5, Controller(c.A, c.B)), only)
    doc = _audit_json([str(SAMPLES / "three-tank-KS.mcap"), "--model", str(only)], tmp_path)
    assert set(doc["estimators"]) == {"replica"}
    assert doc["verdict"] == "leaks"
    assert doc["consistency"]["method"] == "controller-equation"
    assert doc["model_matches_log"] is True
    assert closed_loop is not None


@pytest.mark.parametrize("encoding", ["ros2", "json"])
@pytest.mark.parametrize(("which", "verdict"), [("KU", "confidential"), ("KI", "leaks-slowly")])
def test_other_controllers_in_other_encodings(encoding, which, verdict, tmp_path) -> None:
    """The sample logs hold K_S in three encodings; K_U and K_I are recorded here."""
    from confaudit.logs.schemas import Encoding

    log = tmp_path / f"{which}-{encoding}.mcap"
    model = load_model(bundled_model_path(f"three-tank-{which}.toml"))
    record(model, log, steps=4000, seed=1, encoding=Encoding(encoding))
    doc = _audit_json([str(log)], tmp_path)
    assert doc["verdict"] == verdict
    assert doc["model_matches_log"] is True
    ref = audit_file(SAMPLES / f"three-tank-{which}.mcap", options=FAST).to_json()
    # same seed, same samples: every encoding audits to the same numbers
    assert doc["estimators"]["kalman"]["final_error_rms"] == pytest.approx(
        ref["estimators"]["kalman"]["final_error_rms"], rel=1e-12
    )


def test_actuator_channel_shows_the_error_when_xc_is_not_logged(tmp_path) -> None:
    """Without /controller/xc the estimate is judged through u - (Cc xc^ + Dc y)."""
    model = load_model(bundled_model_path("three-tank-KS.toml"))
    sim = simulate(model, 2000, seed=9)
    log = tmp_path / "no-xc.mcap"
    with open(log, "wb") as fh:
        w = Ros2Writer(fh)
        vec = w.register_msgdef("lab_msgs/msg/Vec", "float64[] v\n")
        for k in range(sim.y.shape[0]):
            t = k * 500_000_000
            w.write_message("/y", vec, {"v": sim.y[k].tolist()}, t, t, k)
            w.write_message("/u", vec, {"v": sim.u[k].tolist()}, t, t, k)
        w.finish()
    doc = _audit_json(
        [str(log), "--model", "three-tank-KS.toml", "--measurement", "/y:v", "--actuator", "/u:v"],
        tmp_path,
    )
    assert doc["has_controller_state"] is False
    k = doc["estimators"]["kalman"]
    assert k["final_error_rms"] is None
    assert k["relative_final_actuator_error"] < 1e-12  # K_S leaks: Cc (xc - xc^) -> 0


def _ks_at_one_second(tmp_path: Path) -> Path:
    text = bundled_model_path("three-tank-KS.toml").read_text()
    assert "sample_time = 0.5" in text
    path = tmp_path / "ks-1s.toml"
    path.write_text(text.replace("sample_time = 0.5", "sample_time = 1.0"))
    return path


def test_model_with_another_sample_time_is_refused(tmp_path, capsys) -> None:
    """A model at Ts = 1 s does not audit a 0.5 s log (as "2001 samples", exit 0): exit 2."""
    model = _ks_at_one_second(tmp_path)
    log = str(SAMPLES / "three-tank-KS.mcap")
    assert main(["audit", log, "--model", str(model), "--horizon", "2000"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "sample time is 0.5 s (from its metadata) but the model's is 1 s" in err, err
    assert err.rstrip().endswith("(use --sample-time)"), err
    # the explicit override audits, and says what was overridden
    out = tmp_path / "o.json"
    args = ["audit", log, "--model", str(model), "--sample-time", "1", "--json", str(out)]
    assert main([*args, "--horizon", "2000"]) == 0
    assert "discretised" not in capsys.readouterr().out  # the model is at the given 1 s
    doc = json.loads(out.read_text())
    assert doc["sample_time"] == 1.0 and doc["sample_time_source"] == "argument"
    assert doc["samples"] == 2001  # t = 0 .. 1999.5 s on a 1 s grid: k = 0 .. 2000
    # an override that disagrees with the model is said beside the verdict
    assert main(["audit", log, "--sample-time", "1", "--horizon", "2000"]) == 0
    said = capsys.readouterr().out
    assert "sample time: audited at the given 1 s; the model was discretised at 0.5 s" in said


def test_sample_time_source_is_the_logs_own(tmp_path) -> None:
    """With a model given, the sample time's source is the log's (``argument`` only if given)."""
    model = load_audit_model("three-tank-KS.toml")
    result = audit_file(SAMPLES / "three-tank-KS.mcap", model=model, options=FAST)
    assert result.log.sample_time_source == "metadata"
    assert result.to_json()["sample_time_source"] == "metadata"
    given = audit_file(
        SAMPLES / "three-tank-KS.mcap",
        model=model,
        selection=Selection(sample_time=0.5),
        options=FAST,
    )
    assert given.log.sample_time_source == "argument"


def test_model_that_does_not_fit_says_so_in_the_verdict_and_can_fail(tmp_path, capsys) -> None:
    args = ["audit", str(SAMPLES / "three-tank-KS.mcap"), "--model", "three-tank-KU.toml"]
    args += ["--horizon", "2000"]
    assert main(args) == 0
    verdict = next(
        line for line in capsys.readouterr().out.splitlines() if line.startswith("verdict:")
    )
    assert "THE MODEL DOES NOT FIT THIS LOG" in verdict
    assert main([*args, "--fail-on-mismatch"]) == 4
    assert main([*args, "--fail-on-mismatch", "--fail-on-leak"]) == 4
    capsys.readouterr()
    fits = ["audit", str(SAMPLES / "three-tank-KS.mcap"), "--horizon", "2000"]
    assert main([*fits, "--fail-on-mismatch"]) == 0
    assert "DOES NOT FIT" not in capsys.readouterr().out


@pytest.mark.slow
def test_progress_bar_on_a_terminal_and_none_off_it(long_ks, tmp_path) -> None:
    import os
    import pty
    import subprocess
    import sys

    master, slave = pty.openpty()
    cmd = [sys.executable, "-m", "confaudit", "audit", str(long_ks), "--horizon", "20000"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0 and "verdict" in out.lower()
    assert "auditing" in b"".join(chunks).decode(errors="replace")
    quiet = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=120)
    assert quiet.stderr == ""  # off a terminal: no bar
