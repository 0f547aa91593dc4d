"""Atomic file output: write beside the target under a temporary name, then rename.

A crash at any point leaves either the old file or the complete new one under the
requested name, never a truncated one. An output is a regular file or a new path: a
device, a FIFO, a socket or a directory under the name is refused whatever ``force`` says
(renaming a file over ``/dev/null`` would replace the device node), and a write that fails
(a full disk, a file-size limit) is an :class:`OutputError` with the temporary file
removed.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

from confaudit.errors import OutputError


def check_writable(target: Path, *, force: bool = True) -> None:
    """Raise :class:`OutputError` if ``target`` cannot be created (or exists, unless ``force``)."""
    try:
        _check_writable(target, force)
    except OutputError:
        raise
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte, a loop of links
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise OutputError(f"{target}: cannot write there ({why})") from None


def _check_writable(target: Path, force: bool) -> None:
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{target}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{target}: directory {parent} is not writable")
    check_replaceable(target)
    if not force and target.exists():
        raise OutputError(f"{target}: exists already, not overwritten", fix="force")


def check_replaceable(target: Path) -> None:
    """Raise :class:`OutputError` when ``target`` (its links followed) exists and is not a
    regular file: an output never replaces a device node, a FIFO, a socket or a folder."""
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        return  # a new path (or a dangling link, replaced by the file)
    if stat.S_ISREG(mode):
        return
    kind = (
        "a directory"
        if stat.S_ISDIR(mode)
        else "a FIFO (named pipe)"
        if stat.S_ISFIFO(mode)
        else "a socket"
        if stat.S_ISSOCK(mode)
        else "a device"
        if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
        else "not a regular file"
    )
    raise OutputError(
        f"{target}: is {kind}: an output is written to a regular file or a new path only"
    )


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str], *, force: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it to ``target`` on success.

    On an exception the temporary file is removed and ``target`` is untouched.
    """
    final = Path(target)
    check_writable(final, force=force)
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{final.name}.", suffix=".part", dir=final.parent if str(final.parent) else "."
        )
    except OSError as exc:
        raise OutputError(f"{target}: cannot create a file beside it ({exc.strerror})") from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        try:
            yield tmp
        except OutputError:
            raise
        except OSError as exc:  # the writer's own write failed: full disk, size limit
            raise OutputError(f"{target}: cannot write ({exc.strerror or exc})") from None
        os.chmod(tmp, 0o644)
        check_writable(final, force=True)  # what the name is now, just before the rename
        try:
            os.replace(tmp, final)
        except OSError as exc:
            raise OutputError(
                f"{target}: cannot rename the finished file ({exc.strerror})"
            ) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_bytes(target: str | os.PathLike[str], data: bytes, *, force: bool = True) -> None:
    """Write ``data`` to ``target`` atomically (fsynced before the rename)."""
    with atomic_path(target, force=force) as tmp:
        try:
            with open(tmp, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            raise OutputError(f"{target}: cannot write ({exc.strerror or exc})") from None


def write_text(target: str | os.PathLike[str], text: str, *, force: bool = True) -> None:
    """Write UTF-8 ``text`` to ``target`` atomically."""
    write_bytes(target, text.encode("utf-8"), force=force)
