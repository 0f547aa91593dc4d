"""Each channel's own rate beside the grid, for the summary and the report (no I/O here).

A log whose channels are at the grid's rate and lost no message says nothing new; one
whose channels are at other rates, or have dropouts, gets a line (a table row) per
channel with its rate, its jitter, its dropouts and the grid points it has no value for
(docs/log-layout.md, "Channels at different rates").
"""

from __future__ import annotations

from collections.abc import Sequence

from confaudit.logs.assemble import SAME_RATE
from confaudit.logs.logdata import SourceInfo
from confaudit.outputs._format import count


def channels_differ(sources: Sequence[SourceInfo], sample_time: float) -> bool:
    """Whether a channel has dropouts or a period more than :data:`.assemble.SAME_RATE`
    of the sample time ``sample_time`` away from it."""
    return any(
        s.dropouts
        or (s.period_s is not None and abs(s.period_s - sample_time) > SAME_RATE * sample_time)
        for s in sources
    )


def rate_text(s: SourceInfo) -> str:
    """``250 Hz (period 0.004 s)``; ``rate unknown`` with fewer than two distinct times."""
    if s.period_s is None or s.rate_hz is None:
        return "rate unknown (fewer than two message times)"
    return f"{s.rate_hz:.4g} Hz (period {s.period_s:.3g} s)"


def jitter_text(s: SourceInfo) -> str:
    """The jitter of the channel's intervals about its period, rms and largest."""
    return f"jitter {s.jitter_rms_s:.3g} s rms, {s.jitter_max_s:.3g} s at most"


def dropouts_text(s: SourceInfo) -> str:
    """``2 dropouts (17 messages lacking)``, or ``no dropout``."""
    if not s.dropouts:
        return "no dropout"
    return f"{count(s.dropouts, 'dropout')} ({count(s.dropout_messages, 'message')} lacking)"


def missing_text(s: SourceInfo) -> str:
    """The grid points of the window the channel has no value for."""
    return f"{count(s.missing_samples, 'grid point')} without a value"


def channel_lines(sources: Sequence[SourceInfo], sample_time: float) -> list[str]:
    """One summary line per channel when :func:`channels_differ`, else none."""
    if not channels_differ(sources, sample_time):
        return []
    return [
        f"  channel {s.topic}:{s.field} ({s.role.replace('_', ' ')}, {s.alignment}): "
        f"{rate_text(s)}, {jitter_text(s)}, {dropouts_text(s)}, {missing_text(s)}"
        for s in sources
    ]


def channel_rows(sources: Sequence[SourceInfo], sample_time: float) -> list[tuple[str, ...]]:
    """One report row per channel when :func:`channels_differ` (none otherwise): channel,
    role, how it came onto the grid, rate, jitter, dropouts, grid points without a value."""
    if not channels_differ(sources, sample_time):
        return []
    return [
        (
            f"`{s.topic}:{s.field}`",
            s.role.replace("_", " "),
            s.alignment,
            rate_text(s),
            f"{s.jitter_rms_s:.3g} s rms, {s.jitter_max_s:.3g} s max",
            dropouts_text(s),
            str(s.missing_samples),
        )
        for s in sources
    ]
