"""``confaudit batch --scheduler``: a real dask.distributed LocalCluster on loopback."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from confaudit.cli import main

#: Dask clusters and subprocesses: part of the whole suite, not of the quick run.
pytestmark = pytest.mark.slow

distributed = pytest.importorskip("distributed")

SAMPLE_LOGS = Path(__file__).resolve().parent.parent / "sample_logs"


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """Two single-threaded worker processes; closed (workers first) before the module ends."""
    cluster = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def _fleet(tmp_path: Path) -> Path:
    d = tmp_path / "fleet"
    d.mkdir()
    for p in sorted(SAMPLE_LOGS.glob("*.mcap")):
        shutil.copy(p, d / p.name)
    shutil.copy(SAMPLE_LOGS / "three-tank-KU.mcap", d / "ku-copy.mcap")
    data = (SAMPLE_LOGS / "three-tank-KS.mcap").read_bytes()
    (d / "truncated.mcap").write_bytes(data[: len(data) // 3])
    (d / "junk.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    return d


def _batch(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = main(["batch", *args])
    out, err = capsys.readouterr()
    return status, out, err


def test_dask_summary_equals_the_local_one(
    scheduler: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = _fleet(tmp_path)
    local, remote = tmp_path / "local", tmp_path / "dask"
    status, out, _ = _batch([str(logs), "--out", str(local), "--jobs", "1"], capsys)
    assert status == 0 and "1 failed" in out
    status, out, err = _batch([str(logs), "--out", str(remote), "--scheduler", scheduler], capsys)
    assert status == 0, err
    assert f"Dask cluster at {scheduler} (2 worker threads)" in out
    assert "7 audited, 0 skipped, 1 failed" in out and "FAILED" in out and "junk.mcap" in out
    for suffix in ("json", "csv", "md", "html"):
        a = (local / f"summary.{suffix}").read_bytes()
        assert a == (remote / f"summary.{suffix}").read_bytes(), suffix
    for p in (q for q in local.glob("*.json") if q.stem != "summary"):
        a, b = json.loads(p.read_text()), json.loads((remote / p.name).read_text())
        a["batch"].pop("elapsed_s", None)
        b["batch"].pop("elapsed_s", None)
        assert a == b, p.name
    rows = json.loads((remote / "summary.json").read_text())["rows"]
    assert [r["verdict"] for r in rows].count("leaks") == 4  # 3 encodings + the truncated one
    # resume works the same on the cluster
    status, out, _ = _batch([str(logs), "--out", str(remote), "--scheduler", scheduler], capsys)
    assert "0 audited, 7 skipped, 1 failed" in out


def test_unreachable_scheduler_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = [str(SAMPLE_LOGS), "--out", str(tmp_path / "o"), "--connect-timeout", "1"]
    status, out, err = _batch([*args, "--scheduler", f"tcp://127.0.0.1:{port}"], capsys)
    assert status == 2 and out == ""
    assert err.count("\n") == 1
    assert "cannot connect to a Dask scheduler within 1 s" in err and str(port) in err
    assert not (tmp_path / "o").exists()


def test_without_dask_installed_is_one_line(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['distributed'] = None\n"  # what a missing package looks like
        "from confaudit.cli import main\n"
        f"sys.exit(main(['batch', {str(SAMPLE_LOGS)!r}, '--out', {str(tmp_path / 'o')!r},"
        " '--scheduler', 'tcp://127.0.0.1:1']))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1
    assert "pip install 'confaudit[dask]'" in proc.stderr
