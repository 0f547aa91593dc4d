"""Screenshots of the lean and the full ``.rrd`` of one audit in Rerun's web viewer.

A K_S log of ``--samples`` samples (seed 1) is audited twice, ``--rrd-detail lean`` and
``full``; each recording is served by the ``rerun`` beside this Python (``--serve-web``:
its web viewer over HTTP and the recording over gRPC) and opened in headless Chromium,
driven over the DevTools protocol (a minimal WebSocket client below: no dependency),
which waits ``--wait`` seconds of real time for the viewer to load and draw, then writes
``OUT/lean.png`` and ``OUT/full.png``. The two should show the same curves: a lean
recording holds each flat run's value at least every thousandth of the log, so the
viewer, zoomed out, draws the band that froze at k = 24 flat, not as a slope to the end.

Chromium runs with an empty profile, without a sandbox, GPU (WebGL through SwiftShader),
QUIC, first-run, background networking, component updates or sync; ``rerun`` with its
analytics disabled in a temporary ``HOME``. Needs Debian's ``chromium`` (``apt-get install
chromium``) or ``--chromium PATH``.

    .venv/bin/python bench/bench_rrd_view.py [--samples N] [--out DIR] [--wait S]
        [--details lean full] [--size W H]

The viewer streams the recording from the server before it draws it: under software
rendering a 60 MB ``full`` recording of 10^5 samples takes minutes (``--wait 300``); a
screenshot taken earlier shows the plots whose entities have arrived.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from _benchlog import ks_log
from confaudit.cli import main

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_port(port: int, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.5):
            return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on port {port} after {timeout:g} s")


@contextlib.contextmanager
def started(cmd: list[str], env: dict[str, str], log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """``cmd`` running for the block, then ended with its children: it runs in a session
    of its own, whose process group is signalled (``rerun`` is a launcher that starts the
    viewer binary as a child)."""
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        try:
            yield proc
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


class DevTools:
    """The DevTools protocol over one WebSocket (RFC 6455: client frames masked)."""

    def __init__(self, url: str) -> None:
        u = urllib.parse.urlparse(url)
        # a software-rendered frame of the viewer can take a while to capture
        self.sock = socket.create_connection((u.hostname, u.port), 600)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {u.path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert b" 101 " in head.split(b"\r\n", 1)[0], head
        self.next_id = 0

    def _read(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            part = self.sock.recv(n - len(buf))
            if not part:
                raise ConnectionError("DevTools closed the connection")
            buf += part
        return buf

    def _frame(self) -> tuple[int, bytes]:
        b0, b1 = self._read(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._read(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._read(8))[0]
        return b0, self._read(n)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        data = json.dumps({"id": self.next_id, "method": method, "params": params}).encode()
        mask = os.urandom(4)
        n = len(data)
        size = bytes([0x80 | n]) if n < 126 else (
            bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536
            else bytes([0x80 | 127]) + struct.pack(">Q", n)
        )  # fmt: skip
        masked = bytes(c ^ mask[i % 4] for i, c in enumerate(data))
        self.sock.sendall(b"\x81" + size + mask + masked)
        while True:
            message = b""
            while True:
                b0, payload = self._frame()
                message += payload
                if b0 & 0x80:  # FIN
                    break
            doc = json.loads(message)
            if doc.get("id") == self.next_id:
                if "error" in doc:
                    raise RuntimeError(f"{method}: {doc['error']}")
                return dict(doc["result"])


def screenshot(
    rrd: Path, png: Path, chromium: str, wait: float, size: tuple[int, int], home: Path
) -> None:
    rerun = Path(sys.executable).with_name("rerun")
    env = {**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / "config"),
           "XDG_DATA_HOME": str(home / "data")}  # fmt: skip
    subprocess.run([str(rerun), "analytics", "disable"], env=env, check=True, capture_output=True)
    web, grpc, debug = free_port(), free_port(), free_port()
    server = [str(rerun), "--serve-web", "--web-viewer-port", str(web), "--port", str(grpc)]
    viewer_url = f"http://127.0.0.1:{web}/?url=" + urllib.parse.quote(
        f"rerun+http://127.0.0.1:{grpc}/proxy", safe=""
    )
    with tempfile.TemporaryDirectory() as profile:
        browser = [
            chromium,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={size[0]},{size[1]}",
            f"--remote-debugging-port={debug}",
            "about:blank",
        ]
        with (
            started([*server, str(rrd)], env, png.with_suffix(".rerun.log")),
            started(browser, env, png.with_suffix(".chromium.log")),
        ):
            wait_for_port(web, 60)
            wait_for_port(debug, 60)
            with urllib.request.urlopen(f"http://127.0.0.1:{debug}/json/list", timeout=10) as r:
                page = next(t for t in json.load(r) if t["type"] == "page")
            tools = DevTools(page["webSocketDebuggerUrl"])
            tools.call("Page.enable")
            tools.call("Page.navigate", url=viewer_url)
            time.sleep(wait)  # real time: the viewer loads its wasm, then the recording
            shot = tools.call("Page.captureScreenshot", format="png")
    png.write_bytes(base64.b64decode(shot["data"]))
    print(f"{png} ({rrd.name}, {rrd.stat().st_size / 2**20:.1f} MB)")


def main_(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--out", type=Path, default=Path("rrd-view"))
    ap.add_argument("--wait", type=float, default=40.0, help="seconds the viewer gets to draw")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "chromium")
    ap.add_argument("--details", nargs="+", choices=("lean", "full"), default=["lean", "full"])
    ap.add_argument("--size", type=int, nargs=2, default=(1600, 1000), metavar=("W", "H"))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log, _tmp = ks_log(args.samples, args.out)
    home = args.out / "home"
    for detail in args.details:
        rrd = args.out / f"{detail}.rrd"
        status = main(
            [
                "audit",
                str(log),
                "--horizon",
                "20000",
                "--rrd",
                str(rrd),
                "--rrd-detail",
                detail,
                "--force",
            ]
        )
        assert status == 0, status
        screenshot(rrd, args.out / f"{detail}.png", args.chromium, args.wait, args.size, home)
    return 0


if __name__ == "__main__":
    raise SystemExit(main_())
