"""``confaudit record`` as a user runs it: exit codes, signals, atomic output, progress."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from confaudit.cli import main
from confaudit.logs.write import TOPICS
from confaudit.maths.simulate import DEFAULT_BLOCK_SIZE, simulate
from confaudit.model.file import bundled_model_path, load_model

KS = "three-tank-KS.toml"


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        status = main(args)
    except SystemExit as exc:  # argparse's own errors
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


def test_record_writes_a_log_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    log = tmp_path / "ks.mcap"
    status, out, err = run(["record", KS, "-o", str(log), "--steps", "100", "--seed", "3"], capsys)
    assert status == 0
    assert out == f"wrote {log}: 100 samples, 400 messages (protobuf)\n"
    assert err == ""  # no progress bar when stderr is not a terminal
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    with open(log, "rb") as fh:
        (meta,) = list(make_reader(fh).iter_metadata())
    assert meta.metadata["seed"] == "3"
    assert meta.metadata["t0_ns"] == "0"
    assert list(tmp_path.iterdir()) == [log]


def _no_plant_model(tmp_path: Path) -> Path:
    p = tmp_path / "controller-only.toml"
    p.write_text(
        "sample_time = 0.5\n[controller]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\nD = [[0.0]]\n"
    )
    return p


def _no_actuator_model(tmp_path: Path) -> Path:
    p = tmp_path / "no-actuator.toml"
    p.write_text(
        "sample_time = 1.0\n[plant]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\n"
        "Sigma_w = [[1.0]]\nSigma_v = [[1.0]]\n[controller]\nA = [[0.5]]\nB = [[1.0]]\n"
    )
    return p


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--steps", "0"], "steps: must be between 1"),
        (["--steps", "-5"], "steps: must be between 1"),
        (["--steps", "ten"], "invalid int value"),
        (["--steps", "10", "--encoding", "xml"], "invalid choice: 'xml'"),
        (["--steps", "10", "--seed", "-1"], "seed: must be an integer >= 0"),
        (["--steps", "10", "--t0-ns", "-1"], "t0_ns: must be an integer >= 0"),
        (["--steps", "10", "--t0-ns", str(2**64 - 1)], "does not fit"),
        ([], "required: --steps"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    log = tmp_path / "x.mcap"
    status, out, err = run(["record", KS, "-o", str(log), *extra], capsys)
    assert status == 2
    assert out == ""
    assert err.count("\n") == 1
    assert message in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("model", "message"),
    [
        (_no_plant_model, "plant"),
        (_no_actuator_model, "controller.C"),
        (lambda d: d / "missing.toml", "model file not found"),
    ],
)
def test_models_that_cannot_be_recorded_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], model: object, message: str
) -> None:
    path = model(tmp_path)  # type: ignore[operator]
    log = tmp_path / "x.mcap"
    status, _, err = run(["record", str(path), "-o", str(log), "--steps", "10"], capsys)
    assert status == 2
    assert err.count("\n") == 1
    assert message in err
    assert not log.exists()


def test_unwritable_or_missing_directory_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    targets = [tmp_path / "no-such-dir" / "x.mcap"]
    (tmp_path / "afile").write_text("")
    targets.append(tmp_path / "afile" / "x.mcap")
    if os.geteuid() == 0:
        # root writes anywhere a permission bit forbids; sysfs refuses new files to root too.
        if Path("/sys/kernel").is_dir():
            targets.append(Path("/sys/kernel/confaudit-test.mcap"))
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        targets.append(ro / "x.mcap")
    for target in targets:
        status, _, err = run(["record", KS, "-o", str(target), "--steps", "10"], capsys)
        assert status == 2, target
        assert err.count("\n") == 1
        assert str(target) in err
        assert not target.exists()


def test_existing_file_needs_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "x.mcap"
    log.write_bytes(b"keep me")
    status, _, err = run(["record", KS, "-o", str(log), "--steps", "10"], capsys)
    assert status == 2
    assert "--force" in err
    assert log.read_bytes() == b"keep me"
    status, _, _ = run(["record", KS, "-o", str(log), "--steps", "10", "--force"], capsys)
    assert status == 0
    assert log.read_bytes()[:8] == b"\x89MCAP0\r\n"


def _start(log: Path, steps: int, *extra: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "confaudit", "record", KS, "-o", str(log), "--steps", str(steps)]
    return subprocess.Popen(
        [*cmd, "--seed", "5", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_part(proc: subprocess.Popen[str], directory: Path, size: int) -> Path:
    """Wait until the temporary file beside the target holds ``size`` bytes."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        parts = list(directory.glob(".*.part"))
        if parts and parts[0].stat().st_size >= size:
            return parts[0]
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("the recording did not get going")


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_cleanly_and_keeps_every_sample(
    tmp_path: Path, sig: signal.Signals, status: int
) -> None:
    log = tmp_path / "long.mcap"
    steps = 100_000_000  # hours of recording: the signal must end it
    proc = _start(log, steps)
    _wait_for_part(proc, tmp_path, 2 << 20)  # ~12000 samples in, mid-recording
    assert not log.exists()  # nothing under the target name while recording
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    assert out == ""
    assert err.count("\n") == 1
    assert f"stopped by {sig.name}" in err
    assert str(log) in err
    assert list(tmp_path.iterdir()) == [log]  # renamed; no temporary file left

    with open(log, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True, decoder_factories=[DecoderFactory()])
        (meta,) = list(reader.iter_metadata())
        md = meta.metadata
        samples = int(md["samples"])
        assert md["interrupted"] == "true"
        assert md["steps"] == str(steps)
        assert 0 < samples < steps
        assert samples % DEFAULT_BLOCK_SIZE == 0  # stopped between blocks
        assert f"holds {samples} of {steps} samples" in err
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics.message_count == 4 * samples
        values: dict[str, list[list[float]]] = {t: [] for t, _ in TOPICS}
        seqs: dict[str, list[int]] = {t: [] for t, _ in TOPICS}
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            values[channel.topic].append(list(decoded.data))
            seqs[channel.topic].append(message.sequence)
    truth = simulate(load_model(bundled_model_path(KS)), samples, 5)
    for topic, attr in TOPICS:
        assert seqs[topic] == list(range(samples))
        np.testing.assert_array_equal(np.array(values[topic]), getattr(truth, attr))
    # The non-seeking path (file order, data-section CRC) agrees.
    with open(log, "rb") as fh:
        n = sum(1 for _ in StreamReader(fh, validate_crcs=True).records)
    assert n > 4 * samples


@pytest.mark.slow
def test_sigkill_leaves_no_file_under_the_target_name(tmp_path: Path) -> None:
    log = tmp_path / "killed.mcap"
    proc = _start(log, 100_000_000)
    part = _wait_for_part(proc, tmp_path, 1 << 20)
    proc.kill()
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not log.exists()
    # At most the temporary file remains, and it is not mistaken for a log.
    assert [p.name for p in tmp_path.iterdir()] == [part.name]
    assert part.name.startswith(f".{log.name}.")
    assert part.name.endswith(".part")


@pytest.mark.slow
def test_progress_bar_on_a_terminal(tmp_path: Path) -> None:
    import pty

    master, slave = pty.openpty()
    log = tmp_path / "tty.mcap"
    cmd = [sys.executable, "-m", "confaudit", "record", KS, "-o", str(log), "--steps", "40000"]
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
    assert proc.returncode == 0
    assert out.startswith(f"wrote {log}: 40000 samples")
    assert "recording" in b"".join(chunks).decode(errors="replace")
