"""The files the tools are given: only regular files are read, and no output is an input.

A FIFO, a device or a socket named as a log, a model or an array file would block a read
forever (or never end), so they are refused before a byte is read: the file is opened
non-blocking and judged by ``fstat`` on the open descriptor, which leaves no window for a
swap between the check and the read. A path that resolves to an input file (the same
name, a symbolic link or a hard link to it: the same ``st_dev, st_ino``) is refused as an
output, whatever ``force`` says: an output never replaces what the work reads. Nor do two
outputs of one command name the same file (:func:`check_distinct`), a Markdown report's
figures (``STEM-*.png`` beside ``STEM.md``) included.
"""

from __future__ import annotations

import errno
import fcntl
import io
import os
import stat
from collections.abc import Iterable
from pathlib import Path

from confaudit.errors import ConfauditError, OutputError


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def _why(exc: OSError) -> str:
    if exc.errno == errno.ELOOP:
        return "a loop of symbolic links"
    if isinstance(exc, FileNotFoundError):
        return "no such file"
    if isinstance(exc, IsADirectoryError):
        return "a directory, not a regular file"
    return exc.strerror or str(exc)


def is_regular(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` names a regular file (following links); never raises."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except (OSError, ValueError):
        return False


def open_regular(
    path: str | os.PathLike[str],
    what: str,
    error: type[ConfauditError] = ConfauditError,
    *,
    max_bytes: int | None = None,
) -> io.BufferedReader:
    """Open ``path`` for reading when it is a regular file, else raise ``error``.

    ``what`` names the file in the message (``log``, ``model file``); ``max_bytes`` bounds
    its size (the message gives both figures).
    """
    name = os.fspath(path)
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise error(f"cannot read {what} {name}: {_why(exc)}") from None
    except ValueError:  # a NUL byte in the name
        raise error(f"cannot read {what} {name!r}: not a valid file name") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"cannot read {what} {name}: {_kind(st.st_mode)}, not a regular file")
        if max_bytes is not None and st.st_size > max_bytes:
            raise error(
                f"cannot read {what} {name}: {st.st_size} bytes, more than the {max_bytes} accepted"
            )
        flags = fcntl.fcntl(fd, fcntl.F_GETFL)
        fcntl.fcntl(fd, fcntl.F_SETFL, flags & ~os.O_NONBLOCK)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(
    path: str | os.PathLike[str],
    what: str,
    error: type[ConfauditError] = ConfauditError,
    *,
    max_bytes: int | None = None,
) -> bytes:
    """The bytes of the regular file ``path`` (see :func:`open_regular`)."""
    with open_regular(path, what, error, max_bytes=max_bytes) as fh:
        try:
            return fh.read()
        except OSError as exc:
            raise error(f"cannot read {what} {os.fspath(path)}: {_why(exc)}") from None


def _identity(path: Path) -> tuple[str, tuple[int, int] | None]:
    resolved = os.path.realpath(path)  # a loop of links stays as it is
    try:
        st = os.stat(path)
        return resolved, (st.st_dev, st.st_ino)
    except (OSError, ValueError):
        return resolved, None


def check_not_inputs(
    outputs: Iterable[tuple[str | None, str | os.PathLike[str]]],
    inputs: Iterable[str | os.PathLike[str]],
) -> None:
    """Raise :class:`OutputError` when an output would write over an input.

    ``outputs`` are ``(parameter, path)`` pairs (the parameter is named in the error);
    ``inputs`` the files the work reads (a directory, such as a ROS 2 bag, with everything
    inside it). Paths compare resolved, files by device and inode.
    """
    ins = [(Path(p), *_identity(Path(p)), os.path.isdir(p)) for p in inputs]
    for parameter, out in outputs:
        o_path, o_id = _identity(Path(out))
        for shown, i_path, i_id, folder in ins:
            if o_path == i_path or (o_id is not None and o_id == i_id):
                raise OutputError(
                    f"{os.fspath(out)} is the input {shown}: an output never overwrites an input",
                    parameter=parameter,
                )
            if folder and o_path.startswith(i_path.rstrip(os.sep) + os.sep):
                raise OutputError(
                    f"{os.fspath(out)} is inside the input {shown}: an output never overwrites "
                    "an input",
                    parameter=parameter,
                )


def check_distinct(
    outputs: Iterable[tuple[str | None, str | os.PathLike[str]]],
) -> None:
    """Raise :class:`OutputError` when two of one command's ``outputs`` are the same file.

    ``outputs`` are ``(parameter, path)`` pairs, compared as :func:`check_not_inputs`
    compares (resolved paths, device and inode). A Markdown report (``STEM.md``) writes
    its figures beside it as ``STEM-<figure>.png``: another output of that form in the
    report's directory is the same file as one of them.
    """
    seen: list[tuple[str | None, str, str, tuple[int, int] | None]] = []
    for parameter, out in outputs:
        shown = os.fspath(out)
        where, ident = _identity(Path(out))
        for _, other, o_where, o_ident in seen:
            if where == o_where or (ident is not None and ident == o_ident):
                raise OutputError(
                    f"{shown}: the same file is asked for twice ({other})", parameter=parameter
                )
        seen.append((parameter, shown, where, ident))
    for _, report, r_where, _ in seen:
        if not r_where.lower().endswith(".md"):
            continue
        folder, stem = os.path.split(r_where[:-3])
        for parameter, shown, where, _ in seen:
            head, name = os.path.split(where)
            if head == folder and name.startswith(f"{stem}-") and name.lower().endswith(".png"):
                raise OutputError(
                    f"{shown}: the report {report} writes its figures there ({stem}-*.png)",
                    parameter=parameter,
                )
