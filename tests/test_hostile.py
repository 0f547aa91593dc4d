"""Hostile inputs, each reproduced and held to the contract.

Each test is an input that could end in a traceback, a hang, a wrong result or an
overwritten input; the invariant is the contract of docs/commands.md, checked by
:func:`hostile_fixtures.run_cli`: exit 0 with damage reported, or exit 2 with one clean
line; never a traceback, a hang, a lost sample or a write to an input.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from mcap.writer import Writer
from mcap_protobuf.schema import build_file_descriptor_set

from confaudit import limits
from confaudit.errors import ModelError, OutputError, RecordError
from confaudit.logs.read import read_log, read_log_bytes
from confaudit.logs.write import write_arrays
from confaudit.model.file import load_model
from confaudit.model.records import Controller
from confaudit.workflows.record import record
from hostile_fixtures import KS, model_text, run_cli, with_sigma_w
from readlog_fixtures import T0_NS, TS, log_bytes, proto_class, signals

NESTED = "x = " + "[" * 5000 + "]" * 5000 + "\n"
BIG_INT = model_text(sample_time="sample_time = 1" + "0" * 400)


#: The topics of a K_S log (the attachment's model).
KS_TOPICS = {"/plant/y": 2, "/plant/u": 2, "/plant/x": 3, "/controller/xc": 3}


def _log(path: Path, attachment: bytes | None = None, n: int = 60) -> Path:
    path.write_bytes(log_bytes(signals(n, seed=3, topics=KS_TOPICS), attachment=attachment))
    return path


def _batch_rows(out: Path) -> dict[str, dict[str, object]]:
    doc = json.loads((out / "summary.json").read_text())
    return {row["log"]: row for row in doc["rows"]}


# --- 1, 2: deeply nested TOML, an integer too large for a float ---------------------------


@pytest.mark.parametrize(
    ("text", "words"),
    [(NESTED, "nested too deep"), (BIG_INT, "too large")],
    ids=["nested", "big-int"],
)
def test_malformed_model_files_are_one_line(tmp_path: Path, text: str, words: str) -> None:
    model = tmp_path / "m.toml"
    model.write_text(text)
    for args in (["check", model], ["record", model, "-o", tmp_path / "r.mcap", "--steps", "5"]):
        ran = run_cli(args, [model])
        assert ran.status == 2 and words in ran.line, ran.line
    assert not (tmp_path / "r.mcap").exists()


@pytest.mark.parametrize("text", [NESTED, BIG_INT], ids=["nested", "big-int"])
def test_malformed_attachment_fails_audit_and_is_a_batch_row(tmp_path: Path, text: str) -> None:
    (tmp_path / "logs").mkdir()
    bad = _log(tmp_path / "logs" / "bad.mcap", text.encode())
    good = _log(tmp_path / "logs" / "good.mcap")
    ran = run_cli(["audit", bad], [bad])
    assert ran.status == 2 and "model.toml attachment is unusable" in ran.line
    out = tmp_path / "out"
    ran = run_cli(["batch", tmp_path / "logs", "--out", out, "--jobs", "1"], [bad, good])
    assert ran.status == 0, ran.err
    rows = _batch_rows(out)
    assert rows[str(bad)]["error"] and "model.toml" in str(rows[str(bad)]["error"])
    assert rows[str(good)]["error"] is None


# --- 3: covariances with huge finite entries ---------------------------------------------


def test_huge_covariance_entries_are_refused_before_the_numerics(tmp_path: Path) -> None:
    model = tmp_path / "huge.toml"
    model.write_text(with_sigma_w("[[1e308, 0, 0], [0, 1e308, 0], [0, 0, 1e308]]"))
    for args in (["check", model], ["record", model, "-o", tmp_path / "r.mcap", "--steps", "5"]):
        ran = run_cli(args, [model])
        assert ran.status == 2 and "plant.Sigma_w" in ran.line and "1e+100" in ran.line


def test_large_but_bounded_covariances_still_work(tmp_path: Path) -> None:
    model = tmp_path / "large.toml"
    model.write_text(with_sigma_w("[[1e99, 0, 0], [0, 1e99, 0], [0, 0, 1e99]]"))
    assert "LEAKS" in run_cli(["check", model], [model], ok=(0,)).out
    log = tmp_path / "large.mcap"
    run_cli(["record", model, "-o", log, "--steps", "50"], [model], ok=(0,))
    assert read_log(log).missing_samples == 0


# --- 4: sample times that do not fit the nanosecond clock --------------------------------


@pytest.mark.parametrize("ts", ["1e300", "1e-300", "5e-9", "2e9"])
def test_sample_time_off_the_nanosecond_clock_is_refused(tmp_path: Path, ts: str) -> None:
    model = tmp_path / "m.toml"
    # a discrete plant, so that no ZOH stands between the value and the check
    model.write_text(
        model_text(sample_time=f"sample_time = {ts}").replace(
            "continuous = true", "continuous = false"
        )
    )
    for args in (["check", model], ["record", model, "-o", tmp_path / "r.mcap", "--steps", "5"]):
        ran = run_cli(args, [model])
        assert ran.status == 2 and "nanosecond clock" in ran.line, ran.line
    assert not (tmp_path / "r.mcap").exists()
    with pytest.raises(RecordError, match="nanosecond clock"):
        write_arrays(io.BytesIO(), {"y": np.zeros((3, 1))}, sample_time=float(ts))


def test_reader_refuses_a_spacing_below_the_clock_and_a_tiny_override(tmp_path: Path) -> None:
    cls = proto_class()
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema(
        "confaudit.Vector", "protobuf", build_file_descriptor_set(cls).SerializeToString()
    )
    cid = w.register_channel("/plant/y", "protobuf", sid)
    for k in range(20):  # one nanosecond apart: no sample time of the clock
        w.add_message(cid, T0_NS + k, cls(data=[float(k)]).SerializeToString(), T0_NS + k)
    w.finish()
    log = tmp_path / "ns.mcap"
    log.write_bytes(buf.getvalue())
    controller = tmp_path / "c.toml"
    controller.write_text("sample_time = 1e-6\n[controller]\nA = [[0.5]]\nB = [[1.0]]\n")
    ran = run_cli(["audit", log, "--model", controller], [log])
    assert ran.status == 2 and "no sample time" in ran.line
    ran = run_cli(["audit", log, "--model", controller, "--sample-time", "1e-300"], [log])
    assert ran.status == 2 and ran.line.startswith("confaudit audit: --sample-time:")


# --- 5: FIFOs and other files that are not regular ---------------------------------------


@pytest.mark.timeout(60)
def test_fifos_are_refused_not_waited_for(tmp_path: Path) -> None:
    for name in ("f.mcap", "f.toml", "f.csv"):
        os.mkfifo(tmp_path / name)
    fifo = tmp_path / "f.mcap"
    for args, words in (
        (["audit", fifo], "FIFO"),
        (["check", tmp_path / "f.toml"], "FIFO"),
        (["audit", _log(tmp_path / "ok.mcap"), "--model", tmp_path / "f.toml"], "FIFO"),
        (
            [
                "import",
                tmp_path / "f.csv",
                "-o",
                tmp_path / "x.mcap",
                "--y",
                "a",
                "--sample-time",
                "1",
            ],
            "FIFO",
        ),
        (["identify", fifo, "-o", tmp_path / "c.toml"], "FIFO"),
    ):
        ran = run_cli(args, seconds=30)
        assert ran.status == 2 and words in ran.line, ran.line
    out = tmp_path / "out"
    ran = run_cli(["batch", fifo, tmp_path / "ok.mcap", "--out", out, "--jobs", "1"], seconds=30)
    assert ran.status == 0
    assert "FIFO" in str(_batch_rows(out)[str(fifo)]["error"])


def test_symlink_loops_and_directories_are_one_line(tmp_path: Path) -> None:
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    assert "loop of symbolic links" in run_cli(["audit", tmp_path / "a"]).line
    assert "loop of symbolic links" in run_cli(["check", tmp_path / "a"]).line
    assert "directory" in run_cli(["audit", tmp_path]).line


# --- 6: outputs never overwrite an input; the --force rule --------------------------------


def test_audit_outputs_never_replace_the_log(tmp_path: Path) -> None:
    log = _log(tmp_path / "v.mcap")
    (tmp_path / "link.json").symlink_to(log)
    os.link(log, tmp_path / "hard.rrd")
    os.link(log, tmp_path / "hard.md")
    for flag, target in (
        ("--json", log),
        ("--rrd", log),
        ("--report", tmp_path / "hard.md"),
        ("--json", tmp_path / "link.json"),
        ("--rrd", tmp_path / "hard.rrd"),
    ):
        for force in ([], ["--force"]):
            ran = run_cli(["audit", log, flag, target, *force], [log])
            assert ran.status == 2 and "never overwrites an input" in ran.line, ran.line
            assert ran.line.startswith(f"confaudit audit: {flag}:")


def test_audit_outputs_follow_the_force_rule(tmp_path: Path) -> None:
    log = _log(tmp_path / "v.mcap")
    out = tmp_path / "a.json"
    run_cli(["audit", log, "--json", out], [log], ok=(0,))
    first = out.read_text()
    ran = run_cli(["audit", log, "--json", out], [log, out])
    assert ran.status == 2 and "(use --force)" in ran.line
    run_cli(["audit", log, "--json", out, "--force"], [log], ok=(0,))
    assert json.loads(out.read_text()) == json.loads(first)
    ran = run_cli(["audit", log, "--json", tmp_path / "b", "--rrd", tmp_path / "b"], [log])
    assert ran.status == 2 and "asked for twice" in ran.line


def test_other_commands_never_write_over_their_inputs(tmp_path: Path) -> None:
    model = tmp_path / "m.toml"
    model.write_text(Path(KS).read_text())
    csv = tmp_path / "d.csv"
    csv.write_text("a\n" + "\n".join(str(float(i)) for i in range(10)) + "\n")
    log = _log(tmp_path / "v.mcap")
    for args, inputs in (
        (["record", model, "-o", model, "--steps", "5", "--force"], [model]),
        (["import", csv, "-o", csv, "--y", "a", "--sample-time", "1", "--force"], [csv]),
        (["identify", log, "-o", log, "--force"], [log]),
        (["defend", model, "--gamma", "1", "-o", model, "--force"], [model]),
    ):
        ran = run_cli(args, inputs)
        assert ran.status == 2 and "never overwrites an input" in ran.line, ran.line


def test_batch_out_never_replaces_a_log_and_keeps_foreign_files(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    named = _log(logs / "summary.json")  # a log whose name is the summary's
    ran = run_cli(["batch", named, "--out", logs, "--jobs", "1", "--force"], [named])
    assert ran.status == 2 and "never overwrites an input" in ran.line
    good = _log(logs / "a.mcap")
    (logs / "a.json").write_text("my own notes\n")
    ran = run_cli(["batch", good, "--out", logs, "--jobs", "1"], [good, logs / "a.json"])
    assert ran.status == 2 and "a.json" in ran.line and "(use --force)" in ran.line
    # a directory with the logs in it but no collision is fine, and is a batch's from then on
    other = tmp_path / "other"
    other.mkdir()
    log = _log(other / "b.mcap")
    run_cli(["batch", other, "--out", other, "--jobs", "1"], [log], ok=(0,))
    assert (other / ".confaudit-batch").exists() and (other / "b.json").exists()
    ran = run_cli(["batch", other, "--out", other, "--jobs", "1"], [log], ok=(0,))
    assert "1 skipped" in ran.out


# --- 7: a malformed scheduler address --------------------------------------------------------


@pytest.mark.slow
def test_malformed_scheduler_is_one_line_without_a_finaliser_traceback(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    log = _log(tmp_path / "v.mcap")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "confaudit",
            "batch",
            str(log),
            "--out",
            str(tmp_path / "o"),
            "--scheduler",
            "not a url",
            "--connect-timeout",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "not a scheduler address" in proc.stderr


# --- 8: sizes beyond their bounds are refused before allocating ---------------------------


def test_huge_horizon_is_refused_before_allocating() -> None:
    for h in ("1000000000000", "0", "100000001"):  # beyond, below, one past the bound
        ran = run_cli(["check", KS, "--horizon", h])
        assert ran.status == 2 and ran.line.startswith("confaudit check: --horizon:"), ran.line
        assert "1e+08" in ran.line


def test_model_dimensions_beyond_the_bound_are_refused_before_parsing_arrays(
    tmp_path: Path,
) -> None:
    for n, words in ((3000, "more than the 16777216 accepted"), (150, "more than the 100")):
        row = "[" + ", ".join(["0.0"] * n) + "]"
        model = tmp_path / f"big{n}.toml"
        model.write_text(
            f"sample_time = 1.0\n[controller]\nA = [{', '.join([row] * n)}]\nB = {[[1.0]] * n}\n"
        )
        ran = run_cli(["check", model], [model])
        assert ran.status == 2 and words in ran.line, ran.line
    with pytest.raises(ModelError, match="controller.A: 3000 rows or columns"):
        Controller(np.zeros((3000, 3000)), np.zeros((3000, 1)))


@pytest.mark.slow
def test_a_model_at_the_dimension_bound_is_checked(tmp_path: Path) -> None:
    n = limits.MAX_DIMENSION
    rng = np.random.default_rng(5)
    A = rng.standard_normal((n, n))
    A *= 0.5 / max(abs(np.linalg.eigvals(A)))
    model = tmp_path / "m.toml"
    model.write_text(
        "sample_time = 1.0\n[controller]\n"
        f"A = {A.tolist()}\nB = {rng.standard_normal((n, 2)).tolist()}\n"
    )
    assert "LEAKS" in run_cli(["check", model], [model], ok=(0,)).out


# --- 9: SIGINT/SIGTERM during a long kernel ------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_long_check_stops_on_a_signal_with_one_line(sig: signal.Signals, status: int) -> None:
    # K_I never converges: the recursion runs the whole horizon (minutes at 10^8)
    proc = subprocess.Popen(
        [sys.executable, "-m", "confaudit", "check", "three-tank-KI", "--horizon", "100000000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(4.0)  # imports, the model, and well into the recursion
    assert proc.poll() is None
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == status, err
    assert err.count("\n") == 1 and "interrupted" in err and "Traceback" not in err, err


@pytest.mark.slow
def test_a_streaming_audit_stops_on_a_signal_and_writes_nothing(tmp_path: Path) -> None:
    """The audit's threads (walk, decompression, estimators) stop with the command: one
    line, exit 130, within a second or two, and no output file half written."""
    log = tmp_path / "long.mcap"
    # long enough that the audit is still running at the signal on a fast machine too
    # (3 * 10^6 samples take about 2 s here, start-up included: too close to the 1.5 s)
    record(load_model(KS), log, steps=6_000_000)
    out = tmp_path / "long.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "confaudit", "audit", str(log), "--json", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(1.5)  # imports done, well into the log
    assert proc.poll() is None
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - sent < 2.0
    assert proc.returncode == 130, err
    assert err.count("\n") == 1 and "interrupted" in err and "Traceback" not in err, err
    assert not out.exists() and list(tmp_path.iterdir()) == [log]


def test_an_interrupt_inside_a_command_is_130_and_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    from confaudit.maths import riccati

    def interrupted(*args: object, **kw: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(riccati, "recursion", interrupted)
    ran = run_cli(["check", KS], ok=(130,))
    assert ran.line == "confaudit check: interrupted by SIGINT: stopped"


# --- 10: resuming over a per-log JSON nested deep ------------------------------------------


def test_resume_over_a_deeply_nested_result_reaudits(tmp_path: Path) -> None:
    log = _log(tmp_path / "v.mcap")
    out = tmp_path / "out"
    run_cli(["batch", log, "--out", out, "--jobs", "1"], [log], ok=(0,))
    (out / "v.json").write_text("[" * 200_000 + "]" * 200_000)
    ran = run_cli(["batch", log, "--out", out, "--jobs", "1"], [log], ok=(0,))
    assert "1 audited" in ran.out
    assert json.loads((out / "v.json").read_text())["samples"] == 60


# --- 11: timelines across 2^63 ns; dropped messages counted --------------------------------


@pytest.mark.parametrize("t0", [2**63 - 250 * 500_000_000, 2**64 - 501 * 500_000_000])
def test_a_timeline_across_2_63_keeps_every_sample(tmp_path: Path, t0: int) -> None:
    model = load_model(KS)
    log = tmp_path / "late.mcap"
    record(model, log, steps=500, t0_ns=t0)
    d = read_log(log)
    assert (d.samples, d.missing_samples, d.t0_ns) == (500, 0, t0)
    assert d.damage.dropped_messages == 0 and d.damage.notes == ()
    out = tmp_path / "late.json"
    run_cli(["audit", log, "--json", out], [log], ok=(0,))
    assert json.loads(out.read_text())["samples"] == 500


def test_duplicates_and_messages_outside_the_grid_are_counted(tmp_path: Path) -> None:
    cls = proto_class()
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema(
        "confaudit.Vector", "protobuf", build_file_descriptor_set(cls).SerializeToString()
    )
    cid = w.register_channel("/plant/y", "protobuf", sid)
    step = round(TS * 1e9)
    times = [T0_NS + k * step for k in range(40)]
    times += [T0_NS + 3 * step, T0_NS + 7 * step]  # two duplicates
    times += [T0_NS - 5 * step]  # one before the start: t0 is stated by the metadata
    for t in times:
        w.add_message(cid, t, cls(data=[1.0, 2.0]).SerializeToString(), t)
    w.add_metadata("confaudit", {"sample_time": repr(TS), "t0_ns": str(T0_NS)})
    w.finish()
    d = read_log_bytes(buf.getvalue())
    dropped = d.damage.dropped_json()
    assert dropped["duplicate"] == 2 and dropped["total"] >= 2
    log = tmp_path / "dup.mcap"
    log.write_bytes(buf.getvalue())
    controller = tmp_path / "c.toml"
    controller.write_text(
        "sample_time = 0.5\n[controller]\nA = [[0.5, 0], [0, 0.5]]\nB = [[1.0, 0], [0, 1]]\n"
    )
    out = tmp_path / "dup.json"
    ran = run_cli(["audit", log, "--model", controller, "--json", out], [log], ok=(0,))
    assert "dropped (2 on a grid point already taken" in ran.out
    assert json.loads(out.read_text())["damage"]["dropped_messages"] == dropped


# --- 12: untrusted strings never reach the terminal raw ------------------------------------


def test_escape_sequences_from_files_are_escaped(tmp_path: Path) -> None:
    evil = "\x1b]0;pwned\x07\x1b[2J"
    text = model_text(name='name = "\\u001b]0;pwned\\u0007\\u001b[2J"')
    model = tmp_path / "evil.toml"
    model.write_text(text)
    ran = run_cli(["check", model], [model], ok=(0,))
    assert evil not in ran.out and "\\x1b]0;pwned\\x07\\x1b[2J" in ran.out
    log = _log(tmp_path / "evil.mcap", text.encode())
    ran = run_cli(["audit", log], [log], ok=(0,))
    assert "\\x1b[2J" in ran.out
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(log_bytes(signals(10, seed=1, topics={"/evil\x1b[2J\x00": 2})))
    ran = run_cli(["audit", bad, "--model", KS], [bad])
    assert ran.status == 2 and "/evil\\x1b[2J\\x00" in ran.line, ran.line


# --- 13: a recording larger than the disk ---------------------------------------------------


def test_a_recording_larger_than_the_free_space_is_refused(tmp_path: Path) -> None:
    from confaudit.logs.write import bytes_bound

    st = os.statvfs(tmp_path)
    free = st.f_bavail * st.f_frsize
    need = bytes_bound(limits.MAX_STEPS, (2, 2, 3, 3), "protobuf")  # type: ignore[arg-type]
    if need < free:
        pytest.skip("this filesystem could hold 2^32 samples")
    ran = run_cli(["record", KS, "-o", tmp_path / "big.mcap", "--steps", str(limits.MAX_STEPS)])
    assert ran.status == 2 and "needs about" in ran.line and "free" in ran.line, ran.line
    assert not list(tmp_path.iterdir())
    with pytest.raises(OutputError, match=r"^x needs about .* has .* free$"):
        limits.check_disk_space(tmp_path, free + 1, "x")


# --- 14: the smaller ones ----------------------------------------------------------------------


def test_an_unreadable_attachment_says_why(tmp_path: Path) -> None:
    log = _log(tmp_path / "latin.mcap", "name = 'caf\xe9'\n".encode("latin-1"))
    ran = run_cli(["audit", log], [log])
    assert ran.status == 2 and "unreadable: it is not UTF-8" in ran.line, ran.line
    raw = bytearray(log_bytes(signals(20, seed=1)))
    at = raw.index(b"sample_time = 0.5")  # inside the attachment: its CRC no longer holds
    raw[at] ^= 0x01
    crc = tmp_path / "crc.mcap"
    crc.write_bytes(bytes(raw))
    ran = run_cli(["audit", crc], [crc])
    assert ran.status == 2 and "unreadable: its CRC does not match" in ran.line, ran.line


def test_numerical_warnings_stay_off_the_one_line_error(tmp_path: Path) -> None:
    model = tmp_path / "fast.toml"
    model.write_text(
        "sample_time = 1.0\n[plant]\ncontinuous = true\nA = [[800.0]]\nB = [[1.0]]\nC = [[1.0]]\n"
        "Sigma_w = [[1.0]]\nSigma_v = [[1.0]]\n[controller]\nA = [[0.5]]\nB = [[1.0]]\n"
    )
    proc = subprocess.run(
        [sys.executable, "-m", "confaudit", "check", str(model)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "RuntimeWarning" not in proc.stderr


def test_a_mat_file_with_a_bad_name_gives_a_clean_line(tmp_path: Path) -> None:
    mat = tmp_path / "bad.mat"
    scipy.io.savemat(mat, {"abcd": np.arange(10.0)})
    raw = mat.read_bytes()
    assert raw.count(b"abcd") == 1
    mat.write_bytes(raw.replace(b"abcd", b"a\x00\x1b\x07"))
    ran = run_cli(
        ["import", mat, "-o", tmp_path / "x.mcap", "--y", "abcd", "--sample-time", "1"], [mat]
    )
    assert (ran.status == 2 and "\\x00" in ran.line) or "\\x1b" in ran.line, ran.line


def test_a_flipped_leading_magic_byte_is_salvaged(tmp_path: Path) -> None:
    log = tmp_path / "v.mcap"
    record(load_model(KS), log, steps=300)
    raw = bytearray(log.read_bytes())
    raw[0] ^= 0x01
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(raw))
    out = tmp_path / "f.json"
    run_cli(["audit", flipped, "--json", out], [flipped], ok=(0,))
    doc = json.loads(out.read_text())
    assert (doc["samples"], doc["missing_samples"], doc["damaged"]) == (300, 0, True)
    assert doc["damage"]["chunks_lost"] == 0 and "magic" in doc["damage"]["notes"][0]
    assert np.array_equal(read_log(flipped).y, read_log(log).y)


def test_numerical_warnings_never_join_the_error_line(monkeypatch: pytest.MonkeyPatch) -> None:
    """The mechanism of the numerical-warnings test above: a command whose numerics warn
    and then fail prints its one line only; one that warns and succeeds says so on one
    line. (The command itself is replaced: what is tested is what main() does around any
    command.)"""
    from confaudit.cli import check
    from confaudit.errors import TheoryError

    real = check.run

    def overflowing(args: object, fail: bool = True) -> int:
        np.array([1e308]) * 10.0  # RuntimeWarning: overflow encountered in multiply
        if fail:
            raise TheoryError("the recursion overflowed")
        return real(args)  # type: ignore[arg-type]

    monkeypatch.setattr(check, "run", overflowing)
    ran = run_cli(["check", KS])
    assert ran.status == 2 and ran.err == "confaudit check: the recursion overflowed\n"
    monkeypatch.setattr(check, "run", lambda args: overflowing(args, fail=False))
    ran = run_cli(["check", KS], ok=(0,))
    assert ran.err == (
        "confaudit check: warning: floating-point trouble in the numerics: "
        "overflow encountered in multiply\n"
    )
