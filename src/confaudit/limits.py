"""Bounds on the sizes the tools accept, checked before anything is allocated.

The numbers here are part of the contract (docs/commands.md, docs/model-file.md,
docs/log-layout.md): a request beyond them is bad input (a
:class:`~confaudit.errors.ConfauditError` naming the bound), never an attempt that runs out
of memory, of disk or of time. Each bound has one checker; the checkers raise the error
class of the caller's domain (``error``), so that a model file's bound is a
:class:`~confaudit.errors.ModelError` and a recording's a
:class:`~confaudit.errors.RecordError`.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from confaudit.errors import ConfauditError, LogError, ModelError, OutputError, RecordError

#: Most samples one simulation may produce (also bounds a log's sample count).
MAX_STEPS = 1 << 32
#: Most steps of the attacker's Riccati recursion (``--horizon``); it keeps one float per
#: step, so the bound is 0.8 GB of memory (the paper ran 10**6).
MAX_HORIZON = 10**8
#: Most states, inputs or outputs of a plant or a controller. The PBH rank tests of
#: Assumption 1 take one SVD per eigenvalue and the Riccati kernel ``(n_x + n_c)**3`` per
#: step: at the bound ``check`` takes seconds (bench/bench_limits.py measures it).
MAX_DIMENSION = 100
#: Sample times, in seconds. Log times are whole nanoseconds in an unsigned 64-bit
#: integer: at least 10 ns per sample keeps the rounding to whole nanoseconds within 5 %
#: of a period (the reader places messages within a quarter period of their grid point),
#: and at most 10**9 s (31.7 years) leaves room for 18 samples below 2**64 ns.
MIN_SAMPLE_TIME = 1e-8
MAX_SAMPLE_TIME = 1e9
#: Longest fixed lag of the smoother attacker (``--lag``).
MAX_LAG = 10_000
#: Most channels (sensors and actuators) whose every tap set ``exposure`` judges (2**16).
MAX_CHANNELS = 16
#: Most channels of ``exposure``'s lattice search, which judges a number of tap sets
#: that grows with the minimal sets found, not with 2**channels.
MAX_LATTICE_CHANNELS = 64
#: Most perturbed or identifying attackers per level of ``robustness --draws``.
MAX_DRAWS = 10_000
#: Most perturbation levels of ``robustness --levels``, and most sample counts of
#: ``--identify``: each level costs ``draws`` Riccati solutions, each count ``draws``
#: identifications.
MAX_LEVELS = 100
#: Most samples an identifying attacker taps in ``robustness --identify`` (simulated and
#: held in memory: about 160 bytes per sample of the three-tank loop, peak RSS 243 MB at
#: 10**5 and 386 MB at 10**6, so some 1.7 GB at the bound).
MAX_IDENTIFY_SAMPLES = 10**7
#: Most local worker processes of a batch (``--jobs``): each is a Python with numba and
#: the audit's arrays, about 200 MB.
MAX_JOBS = 1024
#: Most rows of the arrays an in-memory audit (``audit_arrays``) takes: each row costs a
#: few hundred bytes across the estimators' traces, about 2 GB at the bound.
MAX_ARRAY_ROWS = 10**7
#: Largest log time, in nanoseconds (an unsigned 64-bit integer).
_MAX_TIME = (1 << 64) - 1
#: Most threads ``exposure`` shares its tap sets among (``--workers``).
MAX_WORKERS = 256
#: Largest model file (and ``model.toml`` attachment) read, in bytes: a model at
#: :data:`MAX_DIMENSION` written by ``dumps_model`` takes well under 2 MB.
MAX_MODEL_BYTES = 16 << 20
#: Largest magnitude of a model entry: products of a few such numbers stay finite in
#: float64 (1e308), so the Lyapunov, Riccati and simulation arithmetic cannot overflow on
#: the model alone.
MAX_ENTRY = 1e100
#: Largest per-log result JSON a batch reads back when it resumes, in bytes.
MAX_RESULT_BYTES = 64 << 20
#: Free space left on the target's filesystem after a recording, in bytes.
DISK_RESERVE = 64 << 20
#: Most nodes the aliases of a ROS 2 bag's ``metadata.yaml`` may add when expanded
#: (rosbag2 writes no aliases; a "billion laughs" document adds 10**9 from 1.6 kB).
MAX_YAML_ALIAS_NODES = 100_000
#: Largest value (a message payload, a definition) one ``.db3`` query may return, in bytes.
MAX_DB3_VALUE_BYTES = 1 << 28
#: Most bytes the zstd decompression of one ROS 2 bag may produce (file-compressed
#: ``.db3.zstd`` databases and message-compressed payloads together): a stated size beyond
#: it is refused before anything is decompressed, an unstated one as soon as the output
#: reaches it (a 131 kB file can decompress to 4 GiB). Each payload is also bounded by
#: :data:`MAX_DB3_VALUE_BYTES`.
MAX_DECOMPRESSED_BAG_BYTES = 1 << 30
#: Time SQLite may take over one ``.db3`` of a bag: this many seconds, plus one second per
#: :data:`DB3_BYTES_PER_SECOND` of the database.
DB3_QUERY_SECONDS = 60.0
DB3_BYTES_PER_SECOND = 8 << 20
#: Largest uncompressed size a compressed ROS 1 bag chunk may state, in bytes (``rosbag``
#: closes a chunk at 768 KiB, a single larger message makes a chunk of its own).
MAX_BAG_CHUNK_BYTES = 1 << 28
#: What the compressed chunks of one ROS 1 bag may decompress to in all: this many times
#: the bag's size, and never less than :data:`BAG_INFLATION_FLOOR` (bz2 and lz4 shrink
#: recorded signals a few times to a few hundred times; a decompression bomb, a million).
BAG_INFLATION = 1000
BAG_INFLATION_FLOOR = 1 << 28
#: Longest message definition (a schema's text, a bag connection's definition) parsed, in
#: characters, and most declaration lines (fields and constants; for IDL every line that
#: is no comment) in it. ``rosbags``' parser and type registration grow faster than
#: linearly: 4,096 fields take about 1.3 s, 10,000 fields 15 s, 1 MB of fields over a
#: minute; the largest standard ROS definitions, dependencies included, take a few kB.
MAX_DEFINITION_CHARS = 256 << 10
MAX_DEFINITION_LINES = 4096


def bag_inflation_budget(file_bytes: int) -> int:
    """Bytes the compressed chunks of a ROS 1 bag of ``file_bytes`` may decompress to in
    all: ``max(BAG_INFLATION_FLOOR, BAG_INFLATION * file_bytes)``."""
    return max(BAG_INFLATION_FLOOR, BAG_INFLATION * file_bytes)


def check_definition(text: str, what: str) -> None:
    """Raise :class:`LogError` if the message definition ``text`` is beyond
    :data:`MAX_DEFINITION_CHARS` or :data:`MAX_DEFINITION_LINES` (checked before any parser
    sees it; the line count only once the length is within its bound)."""
    if len(text) > MAX_DEFINITION_CHARS:
        raise LogError(
            f"{what}: a message definition of {len(text)} characters, more than the "
            f"{MAX_DEFINITION_CHARS} of docs/commands.md (Limits)"
        )
    lines = sum(
        1
        for line in text.splitlines()
        if (s := line.strip()) and not s.startswith(("#", "//", "=", "MSG:"))
    )
    if lines > MAX_DEFINITION_LINES:
        raise LogError(
            f"{what}: a message definition of {lines} declarations, more than the "
            f"{MAX_DEFINITION_LINES} of docs/commands.md (Limits)"
        )


def _integer(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | np.integer)


def check_steps(steps: int) -> None:
    """Raise :class:`RecordError` unless ``1 <= steps <= 2**32``."""
    if not _integer(steps):
        raise RecordError(f"steps: expected an integer, got {type(steps).__name__}")
    if not 1 <= steps <= MAX_STEPS:
        raise RecordError(f"steps: must be between 1 and {MAX_STEPS}, got {steps}")


def check_seed(seed: int) -> None:
    """Raise :class:`RecordError` unless ``seed`` is a non-negative integer."""
    if not _integer(seed) or seed < 0:
        raise RecordError(f"seed: must be an integer >= 0, got {seed!r}")


def check_horizon(horizon: int, error: type[ConfauditError] = ModelError) -> None:
    """Raise ``error`` unless ``1 <= horizon <= MAX_HORIZON``."""
    if not _integer(horizon) or not 1 <= horizon <= MAX_HORIZON:
        raise error(
            f"must be an integer between 1 and {MAX_HORIZON:.0e}, got {horizon!r}",
            parameter="horizon",
        )


def check_jobs(jobs: int) -> None:
    """Raise :class:`ConfauditError` unless ``1 <= jobs <= MAX_JOBS``."""
    if not _integer(jobs) or not 1 <= jobs <= MAX_JOBS:
        raise ConfauditError(f"must be between 1 and {MAX_JOBS}, got {jobs!r}", parameter="jobs")


def check_workers(workers: int | None) -> None:
    """Raise :class:`ConfauditError` unless ``workers`` is ``None`` (the cores) or
    ``1 <= workers <= MAX_WORKERS``."""
    if workers is not None and (not _integer(workers) or not 1 <= workers <= MAX_WORKERS):
        raise ConfauditError(
            f"must be between 1 and {MAX_WORKERS}, got {workers!r}", parameter="workers"
        )


def check_draws(draws: int) -> None:
    """Raise :class:`ModelError` unless ``1 <= draws <= MAX_DRAWS``."""
    if not _integer(draws) or not 1 <= draws <= MAX_DRAWS:
        raise ModelError(
            f"must be at least 1 and at most {MAX_DRAWS}, got {draws!r}", parameter="draws"
        )


def check_levels(count: int, parameter: str = "levels") -> None:
    """Raise :class:`ModelError` unless ``1 <= count <= MAX_LEVELS`` (values given)."""
    if not 1 <= count <= MAX_LEVELS:
        raise ModelError(
            f"at least 1 and at most {MAX_LEVELS} values, got {count}", parameter=parameter
        )


def check_identify_samples(samples: tuple[int, ...]) -> None:
    """Raise :class:`ModelError` unless there are at most :data:`MAX_LEVELS` counts and
    every count is in ``1 .. MAX_IDENTIFY_SAMPLES``."""
    check_levels(len(samples), "identify")
    bad = [n for n in samples if not _integer(n) or not 1 <= n <= MAX_IDENTIFY_SAMPLES]
    if bad:
        raise ModelError(
            f"sample counts must be between 1 and {MAX_IDENTIFY_SAMPLES:.0e}, got {bad[0]!r}",
            parameter="identify",
        )


def check_dimension(n: int, key: str, error: type[ConfauditError] = ModelError) -> None:
    """Raise ``error`` (naming ``key``) unless ``n <= MAX_DIMENSION``."""
    if n > MAX_DIMENSION:
        raise error(f"{key}: {n} rows or columns, more than the {MAX_DIMENSION} supported")


def check_sample_time(
    value: Any,
    key: str = "sample_time",
    error: type[ConfauditError] = ModelError,
    *,
    parameter: str | None = None,
) -> float:
    """``value`` as a float when it is a number of seconds on the nanosecond grid.

    Raises ``error`` unless ``MIN_SAMPLE_TIME <= value <= MAX_SAMPLE_TIME`` (booleans,
    strings, NaN and integers beyond a float are refused too). The message starts with
    ``key``, or names ``parameter`` as the error's parameter instead (a library argument).
    """

    def fail(text: str) -> ConfauditError:
        if parameter is not None:
            return error(text, parameter=parameter)
        return error(f"{key}: {text}")

    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise fail(f"expected a number of seconds, got {type(value).__name__}")
    try:
        out = float(value)
    except OverflowError:
        raise fail(f"{_short(value)} is too large for a number of seconds") from None
    if not math.isfinite(out) or out <= 0.0:
        raise fail(f"must be a finite number of seconds > 0, got {_short(value)}")
    if not MIN_SAMPLE_TIME <= out <= MAX_SAMPLE_TIME:
        raise fail(
            f"{out:g} s does not fit the log's nanosecond clock (a sample time must be "
            f"between {MIN_SAMPLE_TIME:g} s and {MAX_SAMPLE_TIME:g} s)"
        )
    return out


def check_log_times(
    t0_ns: Any, samples: int, sample_time: float, error: type[ConfauditError] = RecordError
) -> None:
    """Raise ``error`` unless ``samples`` samples ``sample_time`` apart from ``t0_ns`` all
    have log times in an unsigned 64-bit nanosecond clock (the last below ``2**64``)."""
    if not _integer(t0_ns) or t0_ns < 0:
        raise error(f"t0_ns: must be an integer >= 0, got {_short(t0_ns)}")
    span = (samples - 1) * float(sample_time) * 1e9
    if not math.isfinite(span) or span > _MAX_TIME:
        raise error(
            f"sample_time: {samples} samples of {sample_time:g} s do not fit an unsigned "
            "64-bit nanosecond clock"
        )
    last = int(t0_ns) + round(span)
    if last > _MAX_TIME:
        raise error(
            f"t0_ns: the last sample's log time ({last} ns) does not fit an unsigned 64-bit time"
        )


def check_array_rows(rows: int, error: type[ConfauditError] = RecordError) -> None:
    """Raise ``error`` when arrays of ``rows`` samples are more than an in-memory audit
    holds (:data:`MAX_ARRAY_ROWS`)."""
    if rows > MAX_ARRAY_ROWS:
        raise error(
            f"{rows} rows, more than the {MAX_ARRAY_ROWS:.0e} an in-memory audit holds "
            "(audit_log streams a log of any length)"
        )


def check_model_bytes(size: int, source: str) -> None:
    """Raise :class:`ModelError` when a model text of ``size`` bytes is beyond the bound."""
    if size > MAX_MODEL_BYTES:
        raise ModelError(
            f"{source}: {size} bytes, more than the {MAX_MODEL_BYTES >> 20} MiB a model file "
            "may have"
        )


def check_entry_size(largest: float, key: str) -> None:
    """Raise :class:`ModelError` when a matrix entry's magnitude exceeds :data:`MAX_ENTRY`."""
    if largest > MAX_ENTRY:
        raise ModelError(
            f"{key}: an entry of magnitude {largest:.3g} is beyond the {MAX_ENTRY:g} supported "
            "(rescale the units)"
        )


def check_disk_space(directory: str | os.PathLike[str], needed: int, what: str) -> None:
    """Raise :class:`OutputError` when ``directory``'s filesystem lacks ``needed`` bytes
    (plus :data:`DISK_RESERVE`) for ``what``; the message gives both figures."""
    try:
        st = os.statvfs(directory)
    except (OSError, AttributeError):
        return  # no statvfs (or the directory is checked elsewhere): the write tells
    free = st.f_bavail * st.f_frsize
    if needed + DISK_RESERVE > free:
        raise OutputError(
            f"{what} needs about {_bytes(needed)} but {os.fspath(directory) or '.'} has "
            f"{_bytes(free)} free"
        )


def _bytes(n: int) -> str:
    """``n`` bytes for people: ``512 B``, ``75.3 GB`` (decimal units, as ``df -H``)."""
    if n < 1000:
        return f"{n} B"
    x = float(n)
    for unit in ("kB", "MB", "GB", "TB"):
        x /= 1000.0
        if x < 1000.0 or unit == "TB":
            break
    return f"{x:.1f} {unit}"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}...({len(text)} characters)"
