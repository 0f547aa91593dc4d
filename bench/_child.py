"""Run a command as a child process: its wall time and its own peak RSS (``os.wait4``)."""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from dataclasses import dataclass


@dataclass(frozen=True)
class ChildRun:
    seconds: float
    peak_rss: int  # bytes: the child's ru_maxrss
    stdout: str


def run_child(args: list[str], env: dict[str, str] | None = None) -> ChildRun:
    """Run ``args`` to completion (exit 0, 3 or 4 accepted); time it and read its peak RSS."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t = time.perf_counter()
        proc = subprocess.Popen(args, stdout=out, stderr=err, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        dt = time.perf_counter() - t
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        text, errors = out.read().decode(), err.read().decode()
    if proc.returncode not in (0, 3, 4):
        raise RuntimeError(f"{' '.join(args)} failed ({proc.returncode}): {errors.strip()}")
    return ChildRun(dt, usage.ru_maxrss * 1024, text)


def mb(n: int) -> str:
    return f"{n / 2**20:,.0f} MB"
