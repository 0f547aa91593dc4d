"""``confaudit record MODEL -o LOG.mcap --steps N``: simulate the loop and write an MCAP log.

SIGINT and SIGTERM are caught only while recording (the previous handlers are restored
afterwards): the recorder stops after the block in progress, closes the log properly
with every sample so far (metadata ``interrupted=true``), renames it to the target,
says so on one line and exits with 130 (SIGINT) or 143 (SIGTERM). The wait is at most
one block (a fraction of a second); further signals change nothing. SIGKILL cannot be
caught: then only the temporary ``.LOG.mcap.*.part`` file beside the target remains.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

from confaudit._files import check_not_inputs
from confaudit.cli._progress import progress_bar
from confaudit.logs.schemas import Encoding
from confaudit.logs.write import WriteResult
from confaudit.model.file import open_model
from confaudit.workflows.record import record

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "record",
        help="simulate plant and controller and write an MCAP log",
        description="Simulate the closed loop of a model (noise from a seeded generator, "
        "initial state from the stationary distribution) and write an MCAP log: topics "
        "/plant/y, /plant/u, /plant/x, /controller/xc, the model attached as model.toml.",
    )
    p.add_argument("model", help="model file (TOML), or a bundled name such as three-tank-KS.toml")
    p.add_argument("-o", "--output", required=True, metavar="LOG.mcap", help="log to write")
    p.add_argument("--steps", type=int, required=True, metavar="N", help="samples to record")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the noise generator (default %(default)s)"
    )
    p.add_argument(
        "--encoding",
        choices=[e.value for e in Encoding],
        default=Encoding.PROTOBUF.value,
        help="channel encoding (default %(default)s)",
    )
    p.add_argument(
        "--t0-ns",
        type=int,
        default=0,
        metavar="NS",
        help="log time of sample 0 in nanoseconds, e.g. $(date +%%s%%N) for wall-clock "
        "time (default %(default)s, so a seed always gives the same file)",
    )
    p.add_argument("--force", action="store_true", help="overwrite LOG.mcap if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    model, model_path = open_model(args.model)
    check_not_inputs([("output", args.output)], [model_path])
    stop = _StopRequest()
    with _progress(args.steps) as on_block, _catch_stop_signals(stop):
        result = record(
            model,
            args.output,
            steps=args.steps,
            seed=args.seed,
            encoding=Encoding(args.encoding),
            t0_ns=args.t0_ns,
            force=args.force,
            should_stop=stop.requested,
            on_block=on_block,
        )
    if stop.signum is not None:
        name = signal.Signals(stop.signum).name
        state = "interrupted" if result.interrupted else "complete"
        print(
            f"confaudit record: stopped by {name}: {args.output} holds {result.samples} of "
            f"{result.steps} samples (log closed cleanly, {state})",
            file=sys.stderr,
        )
        return 128 + stop.signum
    print(_summary(args.output, result))
    return 0


def _summary(output: str, result: WriteResult) -> str:
    return (
        f"wrote {output}: {result.samples} samples, {result.messages} messages "
        f"({result.encoding.value})"
    )


class _StopRequest:
    """Remembers the first stop signal; the recorder polls :meth:`requested` between blocks."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum

    def requested(self) -> bool:
        return self.signum is not None


@contextlib.contextmanager
def _catch_stop_signals(handler: _StopRequest) -> Iterator[None]:
    """Route SIGINT/SIGTERM to ``handler`` while recording; restore the old handlers after."""
    if threading.current_thread() is not threading.main_thread():
        # Only the main thread may set handlers; elsewhere the defaults stay.
        yield
        return
    previous = {s: signal.signal(s, handler) for s in _STOP_SIGNALS}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)


@contextlib.contextmanager
def _progress(steps: int) -> Iterator[Callable[[int], None] | None]:
    """Samples written so far, as a bar on a terminal (see :mod:`confaudit.cli._progress`)."""
    with progress_bar("recording", "bar", "count", "remaining") as bar:
        if bar is None or steps <= 0:
            yield None
            return
        task = bar.add_task("record", total=steps)

        def advance(done: int) -> None:
            bar.update(task, completed=done)

        yield advance
