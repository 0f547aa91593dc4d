"""``confaudit view OUT.rrd``: open a recording in the Rerun viewer, or say how to.

The viewer is the ``rerun`` executable installed with rerun-sdk (beside this Python, or
on ``PATH``; ``--viewer`` names another). It needs a display (``DISPLAY`` or
``WAYLAND_DISPLAY``); without one, or without the executable, this prints how to open
the file elsewhere and exits 0. A missing file or one that is not a recording is one
line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path
from typing import Any

EXIT_BAD_INPUT = 2
#: The first bytes of a Rerun recording file (the stream header).
RRD_MAGIC = (b"RRF2", b"RRF1", b"RRF0")


def register(sub: Any) -> None:
    p = sub.add_parser("view", help="open a .rrd recording in the Rerun viewer (or say how)")
    p.add_argument("rrd", metavar="OUT.rrd", help="a recording written by audit --rrd")
    p.add_argument(
        "--viewer",
        metavar="EXE",
        help="the rerun executable to start (default: the one installed with rerun-sdk)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    path = Path(args.rrd)
    problem = _not_a_recording(path)
    if problem is not None:
        print(f"confaudit view: {path}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    exe = shutil.which(args.viewer) if args.viewer else viewer_executable()
    if args.viewer and exe is None:
        print(f"confaudit view: --viewer {args.viewer}: no such executable", file=sys.stderr)
        return EXIT_BAD_INPUT
    display = has_display()
    if exe is not None and display:
        pid = spawn_detached([exe, str(path)])
        print(f"opening {path} in the Rerun viewer ({exe}, pid {pid})")
        return 0
    print(how_to_open(path, exe, display))
    return 0


def spawn_detached(argv: list[str]) -> int:
    """Start ``argv`` in its own session with no terminal I/O and do not wait for it: the
    viewer outlives this command (a ``Popen`` left running would warn when collected)."""
    devnull = os.open(os.devnull, os.O_RDWR)
    try:
        actions = [(os.POSIX_SPAWN_DUP2, devnull, fd) for fd in (0, 1, 2)]
        return os.posix_spawn(argv[0], argv, dict(os.environ), file_actions=actions, setsid=True)
    finally:
        os.close(devnull)


def viewer_executable() -> str | None:
    """The ``rerun`` executable of the installed rerun-sdk, or ``None``."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    return shutil.which("rerun")


def has_display() -> bool:
    """An X11 or Wayland display to open a window on."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def how_to_open(path: Path, exe: str | None, display: bool) -> str:
    """One paragraph: why no viewer was started and how to look at the file."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        sdk = version("rerun-sdk")
    except PackageNotFoundError:
        sdk = "the version that wrote it"
    why = (
        "there is no display here (neither DISPLAY nor WAYLAND_DISPLAY is set)"
        if not display
        else "no rerun executable was found (install rerun-sdk)"
    )
    return (
        f"Not opening a viewer: {why}. {path} is a Rerun recording that carries its own "
        f"layout. To look at it, copy it to a machine with a display and rerun-sdk {sdk} "
        f"(pip install rerun-sdk=={sdk}) and run `rerun {path.name}`; or run `rerun "
        f"--web-viewer {path}` here and open the printed address in a browser; or drag the "
        f"file onto https://app.rerun.io (viewer version {sdk} or newer)."
    )


def _not_a_recording(path: Path) -> str | None:
    if path.suffix.lower() != ".rrd":
        return "not a .rrd recording (give the file written by audit --rrd)"
    if not path.is_file():
        return "no such file"
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        return f"cannot read it ({exc.strerror or exc})"
    if head not in RRD_MAGIC:
        return "not a Rerun recording (its first bytes are not an .rrd header)"
    return None
