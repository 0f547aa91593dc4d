"""Shared by the hostile-input tests and the fuzz suite (``test_fuzz_*.py``).

* :func:`run_cli` runs ``confaudit`` in-process and holds the outcome to the contract of
  docs/commands.md: exit 0 (or 3/4/5 when asked for), or exit 2 with exactly one clean line
  on stderr; never a traceback, never a raw control character on the terminal, never a
  changed input file.
* :data:`BUDGET` scales the fuzz suite: ``CONFAUDIT_FUZZ_BUDGET=20`` runs twenty times the
  examples of the default run (about a minute on two cores), with random rather than fixed
  seeds (``CONFAUDIT_FUZZ_SEED`` fixes them again).
* :func:`case_deadline` bounds one case: a hang is a failure that names the case.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import re
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from hypothesis import HealthCheck, seed, settings

from confaudit.cli import main
from confaudit.model.file import bundled_model_path

F = TypeVar("F", bound=Callable[..., Any])
BUDGET = float(os.environ.get("CONFAUDIT_FUZZ_BUDGET", "1"))
SEED = int(
    os.environ.get("CONFAUDIT_FUZZ_SEED", "0" if BUDGET <= 1 else str(time.time_ns() % 2**32))
)
#: Seconds one case may take before it counts as a hang (generous: a loaded machine).
CASE_SECONDS = 60.0

KS = str(bundled_model_path("three-tank-KS.toml"))
KS_TEXT = Path(KS).read_text()

#: What a terminal must never receive raw: C0 controls but newline and tab, DEL, C1.
RAW_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")


def fuzz_settings(examples: int, **kw: Any) -> Callable[[F], F]:
    """Hypothesis settings of one fuzz test: ``examples`` scaled by :data:`BUDGET`, seeded
    with :data:`SEED` (fixed in the default run: CI sees the same cases every time)."""
    chosen = settings(
        max_examples=max(1, round(examples * BUDGET)),
        deadline=None,
        database=None,
        suppress_health_check=[
            HealthCheck.too_slow,
            HealthCheck.data_too_large,
            HealthCheck.filter_too_much,
            HealthCheck.function_scoped_fixture,
        ],
        **kw,
    )

    def apply(test: F) -> F:
        return seed(SEED)(chosen(test))  # type: ignore[no-any-return]

    return apply


def rng(salt: int) -> np.random.Generator:
    """A seeded generator for the seeded (non-hypothesis) fuzzers."""
    return np.random.default_rng([SEED, salt])


def cases(n: int) -> int:
    """``n`` cases scaled by :data:`BUDGET`."""
    return max(1, round(n * BUDGET))


class CaseTimeout(BaseException):
    """A case ran past :data:`CASE_SECONDS` (a BaseException: no ``except Exception`` of
    the code under test may swallow it)."""


@contextlib.contextmanager
def case_deadline(seconds: float = CASE_SECONDS, what: str = "") -> Iterator[None]:
    """Fail with :class:`CaseTimeout` if the block runs longer than ``seconds``.

    Shares ITIMER_REAL with pytest-timeout: the outer timer and handler are put back after.
    """

    def fire(signum: int, frame: Any) -> None:
        raise CaseTimeout(f"hang: {what} ran longer than {seconds:g} s")

    outer_delay, _ = signal.getitimer(signal.ITIMER_REAL)
    outer = signal.signal(signal.SIGALRM, fire)
    start = time.monotonic()
    signal.setitimer(signal.ITIMER_REAL, seconds if not outer_delay else min(seconds, outer_delay))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, outer)
        if outer_delay:
            left = outer_delay - (time.monotonic() - start)
            signal.setitimer(signal.ITIMER_REAL, max(left, 0.001))


def digest(path: Path) -> str | None:
    """SHA-256 of a regular file's bytes (None for anything else)."""
    try:
        if not path.is_file():
            return None
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


@dataclass(frozen=True)
class Ran:
    status: int
    out: str
    err: str

    @property
    def line(self) -> str:
        return self.err.strip()


def run_cli(
    args: Sequence[str],
    inputs: Sequence[str | os.PathLike[str]] = (),
    *,
    ok: Sequence[int] = (0, 2),
    seconds: float = CASE_SECONDS,
) -> Ran:
    """``confaudit ARGS`` in-process, held to the contract (see the module docstring)."""
    before = {Path(p): digest(Path(p)) for p in inputs}
    out, err = io.StringIO(), io.StringIO()
    with (
        case_deadline(seconds, "confaudit " + " ".join(map(str, args))),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
    ):
        try:
            status = main([str(a) for a in args])
        except SystemExit as exc:  # argparse: --help, usage errors
            status = exc.code if isinstance(exc.code, int) else 2
    ran = Ran(status, out.getvalue(), err.getvalue())
    check_contract(ran, args, ok)
    for p, d in before.items():
        assert digest(p) == d, f"confaudit {' '.join(map(str, args))}: input {p} changed"
    return ran


def check_contract(ran: Ran, args: Sequence[Any], ok: Sequence[int] = (0, 2)) -> None:
    """The outcome of one command: an allowed status; on 2, one clean line; no traceback;
    nothing raw from a file on the terminal."""
    shown = f"confaudit {' '.join(map(str, args))}"
    assert ran.status in ok, f"{shown}: exit {ran.status}\n{ran.err}"
    assert "Traceback" not in ran.err, f"{shown}: traceback\n{ran.err}"
    for name, text in (("stdout", ran.out), ("stderr", ran.err)):
        bad = RAW_CONTROL.search(text)
        assert bad is None, f"{shown}: raw control character {bad.group()!r} on {name}"
    if ran.status == 2:
        lines = ran.err.splitlines()
        assert len(lines) == 1, f"{shown}: exit 2 with {len(lines)} lines on stderr\n{ran.err}"
        assert lines[0].startswith("confaudit"), f"{shown}: {lines[0]}"


def model_text(**replace: str) -> str:
    """The K_S model file with some lines replaced (``key=new text`` of a top-level key or
    a whole-line match)."""
    text = KS_TEXT
    for old, new in replace.items():
        pattern = re.compile(rf"^{re.escape(old)} = .*$", re.M)
        text, n = pattern.subn(lambda _, new=new: new, text, count=1)
        assert n == 1, old
    return text


def with_sigma_w(value: str) -> str:
    """The K_S model with ``plant.Sigma_w`` replaced by the TOML ``value``."""
    start = KS_TEXT.index("Sigma_w = [")
    end = KS_TEXT.index("]\n", KS_TEXT.index("],\n]", start)) + 2
    return KS_TEXT[:start] + f"Sigma_w = {value}\n" + KS_TEXT[end:]
