"""The inputs of a batch: discovery of the logs, their output names, content keys.

Files as given, the files below directories whose suffix is a log format's
(:data:`confaudit.logs.sources.LOG_SUFFIXES`: ``*.mcap``, ``*.bag``, ``*.db3``) and ROS 2
bag directories, glob matches; each gets a unique output
name (:func:`discover`). The keys of a result (:mod:`confaudit.workflows.batch.run`'s resume) are the
SHA-256 of the log's bytes, of the canonical model text and of the audit options; the
model of a log that brings its own is read from its ``model.toml`` attachment here,
cheaply, so that its theory can be computed once per model (:func:`attached_model`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from glob import glob
from pathlib import Path

from confaudit._files import is_regular, open_regular
from confaudit.audit.core import AuditOptions
from confaudit.errors import ConfauditError, LogError
from confaudit.logs.sources import LOG_SUFFIXES, detect, is_log_dir
from confaudit.model.file import dumps_model, loads_model
from confaudit.model.records import Model
from confaudit.workflows.audit_file import Selection

#: Output stems that would clash with the summary files.
RESERVED_NAMES = frozenset({"summary"})
_GLOB_MAGIC = frozenset("*?[")
#: How far into a log without a summary :func:`attached_model` looks for ``model.toml``.
ATTACHMENT_SCAN_BYTES = 8 * 1024 * 1024


@dataclass(frozen=True)
class LogInput:
    """One log of the batch: ``path`` (absolute) is read, ``display`` is shown, and the
    results are ``OUT/<name>.json`` (``name`` unique within the batch)."""

    path: Path
    display: str
    name: str


def discover(specs: Sequence[str | os.PathLike[str]]) -> list[LogInput]:
    """Files as given, logs below directories (recursively, sorted: see :func:`_below`),
    glob matches.

    The same file named twice is audited once. A file that is not a log is a row of the
    batch (its error says why), but an argument that names nothing — no such file, a
    pattern that matches nothing, a directory without ``*.mcap`` — is a mistake in the
    command, not a row.

    Raises
    ------
    LogError
        Nothing given, or an argument that matches no log (every such argument named).
    """
    found: list[tuple[Path, str]] = []
    empty: list[str] = []
    for spec in specs:
        text = os.fspath(spec)
        before = len(found)
        # os.path's tests answer False for names the OS refuses (too long, a NUL byte)
        if os.path.isdir(text):
            found += _below(Path(text))
        elif os.path.lexists(text) or not (_GLOB_MAGIC & set(text)):
            if os.path.lexists(text):
                found.append((Path(text), text))
        else:
            for m in sorted(glob(text, recursive=True)):
                p = Path(m)
                found += _below(p) if os.path.isdir(p) else [(p, m)]
        if len(found) == before:
            empty.append(_why_empty(text))
    if empty:
        raise LogError("; ".join(empty))
    seen: set[Path] = set()
    unique: list[tuple[Path, str]] = []
    for p, shown in found:
        resolved = Path(os.path.realpath(p))  # a loop of links stays as named
        if resolved not in seen:
            seen.add(resolved)
            unique.append((resolved, shown))
    if not unique:
        raise LogError("no logs found: give MCAP files, ROS bags, directories or glob patterns")
    return [LogInput(p, shown, n) for (p, shown), n in zip(unique, _names(unique), strict=True)]


def _below(folder: Path) -> list[tuple[Path, str]]:
    """The logs in ``folder``: ``*.mcap``, ``*.bag`` and ``*.db3`` files and ROS 2 bag
    directories (each one log, not searched further), recursively, sorted; a bag
    directory given itself is that one log."""
    if is_log_dir(folder):
        return [(folder, str(folder))]
    found: list[Path] = []
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        bags = {d for d in dirs if is_log_dir(here / d)}
        found += [here / d for d in bags]
        dirs[:] = sorted(d for d in dirs if d not in bags)
        found += [here / f for f in files if f.lower().endswith(LOG_SUFFIXES)]
    return [(p, str(p)) for p in sorted(found) if p.is_dir() or p.is_file()]


def _why_empty(text: str) -> str:
    if os.path.isdir(text):
        return f"{text}: a directory without *.mcap files (nor ROS bags)"
    if _GLOB_MAGIC & set(text):
        return f"{text}: the pattern matches nothing"
    return f"{text}: no such file or directory"


def _stem(path: Path) -> str:
    name = path.name
    for suffix in LOG_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return name


def _names(items: Sequence[tuple[Path, str]]) -> list[str]:
    """The basename without ``.mcap``; where that collides (case-insensitively, as on some
    filesystems) or is reserved, the stem plus 8 hex digits of the path's SHA-256, which
    keeps a log's name stable from one run to the next."""
    stems = [_stem(p) for p, _ in items]
    count = Counter(s.casefold() for s in stems)
    names = []
    for (p, _), s in zip(items, stems, strict=True):
        if count[s.casefold()] > 1 or s.casefold() in RESERVED_NAMES or not s:
            s = f"{s}-{hashlib.sha256(str(p).encode()).hexdigest()[:8]}"
        names.append(s)
    if len({n.casefold() for n in names}) != len(names):  # a file literally named stem-<hash>
        names = [f"{n}-{i}" for i, n in enumerate(names)]
    return names


def file_sha256(path: Path, shown: str | None = None) -> str:
    """SHA-256 of the file's bytes (read in blocks); of a bag directory, of the names and
    SHA-256s of its files.

    Raises
    ------
    LogError
        Not a regular file (a FIFO would block the read forever), or unreadable.
    """
    if path.is_dir():
        parts = [
            f"{p.relative_to(path).as_posix()}\0{file_sha256(p)}\n"
            for p in sorted(path.rglob("*"))
            if p.is_file()
        ]
        return hashlib.sha256("".join(parts).encode()).hexdigest()
    with open_regular(path, "log", LogError) as fh:
        try:
            return hashlib.file_digest(fh, "sha256").hexdigest()
        except OSError as exc:
            raise LogError(f"cannot read log {shown or path}: {exc.strerror or exc}") from None


def model_sha256(model: Model) -> str:
    """SHA-256 of the model's canonical text (:func:`~confaudit.model.file.dumps_model`)."""
    return hashlib.sha256(dumps_model(model).encode("utf-8")).hexdigest()


def options_sha256(options: AuditOptions, selection: Selection | None = None) -> str:
    """SHA-256 of the audit options and the channel selection (a change invalidates
    earlier results; without a selection, the key of the options alone)."""
    doc: dict[str, object] = {**asdict(options), "theory": asdict(options.theory)}
    if selection is not None and selection != Selection():
        plain = asdict(Selection())
        # the keys of a default alignment are left out: earlier results keep their key
        doc["selection"] = {
            k: v
            for k, v in asdict(selection).items()
            if not (k in ("grid", "align") and v == plain[k])
        }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def attached_model(path: Path) -> Model | None:
    """The log's ``model.toml`` attachment, or ``None`` when it cannot be found cheaply.

    Through the summary's attachment index; for a log without a usable summary (cut
    short), by walking records from the start without decompressing chunks, for at most
    :data:`ATTACHMENT_SCAN_BYTES` (the recorder writes the attachment first). ``None``
    leaves the model to the audit, which salvages the file and reports why.
    """
    from mcap.reader import make_reader
    from mcap.records import Attachment
    from mcap.stream_reader import StreamReader

    with contextlib.suppress(LogError):
        found = detect(path)
        if found.format.name != "mcap":
            return None  # only an MCAP file has attachments
        path = found.path
    data: bytes | None = None
    if not is_regular(path):
        return None  # the audit says why
    # damage shows in many exception types: any of them means "look further"
    with contextlib.suppress(Exception), open(path, "rb") as fh:
        for att in make_reader(fh).iter_attachments():
            if att.name == "model.toml":
                data = att.data
                break
        else:
            return None  # an intact summary without the attachment
    if data is None:
        with contextlib.suppress(Exception), open(path, "rb") as fh:
            for record in StreamReader(fh, emit_chunks=True, record_size_limit=1 << 26).records:
                if isinstance(record, Attachment) and record.name == "model.toml":
                    data = record.data
                    break
                if fh.tell() > ATTACHMENT_SCAN_BYTES:
                    break
    if data is None:
        return None
    try:
        return loads_model(data.decode("utf-8"))
    except (UnicodeDecodeError, ConfauditError, RecursionError, OverflowError, MemoryError):
        return None  # the audit reads the attachment again and says why it is unusable
