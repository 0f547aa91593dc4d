"""Atomic file output: write beside the target under a temporary name, then rename.

A crash at any point leaves either the old file or the complete new one under the
requested name, never a truncated one.
"""

from __future__ import annotations

import contextlib
import os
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
    if target.is_dir():
        raise OutputError(f"{target}: is a directory")
    if not force and target.exists():
        raise OutputError(f"{target}: exists already, not overwritten", fix="force")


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
        yield tmp
        os.chmod(tmp, 0o644)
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
