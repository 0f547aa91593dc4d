"""The one progress bar of the command line: rich on stderr when it is a terminal.

Commands describe their columns (:data:`Column`); off a terminal (a pipe, a file, CI)
there is no bar at all, so that the output stays what scripts parse.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from rich.progress import Progress

#: ``bar`` the bar, ``count`` done/total, ``percent``, ``elapsed``, ``remaining`` the
#: estimated time left; any other string is a rich text column (``{task.description}``,
#: ``{task.fields[failed]} failed``, or a fixed label).
Column = Literal["bar", "count", "percent", "elapsed", "remaining"] | str


@contextlib.contextmanager
def progress_bar(*columns: Column, transient: bool = True) -> Iterator[Progress | None]:
    """A started :class:`rich.progress.Progress` with ``columns``, or ``None`` off a terminal."""
    if not sys.stderr.isatty():
        yield None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        ProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.progress import Progress as RichProgress

    made: dict[str, type[ProgressColumn]] = {
        "bar": BarColumn,
        "count": MofNCompleteColumn,
        "elapsed": TimeElapsedColumn,
        "remaining": TimeRemainingColumn,
    }
    cols = [
        made[c]() if c in made else TextColumn("{task.percentage:>3.0f}%" if c == "percent" else c)
        for c in columns
    ]
    with RichProgress(*cols, console=Console(stderr=True), transient=transient) as bar:
        yield bar
