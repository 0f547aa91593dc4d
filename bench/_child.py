"""Run a Python command line as a child process: its wall time and its own peak RSS.

The peak RSS is the child's ``VmHWM`` (``/proc/self/status``), read by the child itself at
exit: ``ru_maxrss`` of ``wait4`` would also count the pages the child shared with this
(large) parent between fork and exec.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

_WRAP = """
import atexit, os, runpy, sys
fd = int(sys.argv.pop(1))
def _peak():
    with open("/proc/self/status") as fh:
        kb = next(int(l.split()[1]) for l in fh if l.startswith("VmHWM:"))
    os.write(fd, str(kb * 1024).encode())
atexit.register(_peak)
flag, what = sys.argv.pop(1), sys.argv.pop(1)
if flag == "-m":
    sys.argv[0] = what
    runpy.run_module(what, run_name="__main__", alter_sys=True)
else:
    sys.argv[0] = "-c"
    exec(compile(what, "<bench>", "exec"), {"__name__": "__main__"})
"""


@dataclass(frozen=True)
class ChildRun:
    seconds: float
    peak_rss: int  # bytes: the child's VmHWM
    stdout: str


def run_child(args: list[str], env: dict[str, str] | None = None) -> ChildRun:
    """Run ``[sys.executable, "-m", module, ...]`` or ``[sys.executable, "-c", code, ...]``
    to completion (exit 0, 3 or 4 accepted); time it and read its peak RSS."""
    assert args[0] == sys.executable and args[1] in ("-m", "-c"), args
    read, write = os.pipe()
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-c", _WRAP, str(write), *args[1:]],
            stdout=out,
            stderr=err,
            env=env,
            pass_fds=(write,),
        )
        os.close(write)
        proc.wait()
        dt = time.perf_counter() - t
        peak = os.read(read, 64)
        os.close(read)
        out.seek(0)
        err.seek(0)
        text, errors = out.read().decode(), err.read().decode()
    if proc.returncode not in (0, 3, 4):
        raise RuntimeError(f"{' '.join(args)} failed ({proc.returncode}): {errors.strip()}")
    return ChildRun(dt, int(peak or 0), text)


def mb(n: int) -> str:
    return f"{n / 2**20:,.0f} MB"
