"""The ``confaudit`` command line: thin, one module per command.

Each module ``confaudit.cli.<command>`` defines ``register(subparsers)`` (adding its
parser and setting ``func``). Only this package turns library errors into exit
codes: 2 for bad input (one line on stderr, no traceback). A mistyped command, option or
choice gets a "did you mean" (difflib; argparse has ``suggest_on_error`` only from Python
3.14). Shell completion is argcomplete's, answered here when the shell asks
(``_ARGCOMPLETE`` set; ``confaudit completion SHELL`` prints the hook).
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import importlib
import importlib.util
import io
import os
import re
import sys
from collections.abc import Sequence
from typing import NoReturn

from confaudit._version import __version__
from confaudit.errors import ConfauditError

#: Command name -> (module, one-line help); a command is offered when its module exists.
COMMANDS = {
    "check": ("check", "the verdict from a model file alone (no log)"),
    "exposure": ("exposure", "every set of tapped channels: which leak xc, which to protect"),
    "record": ("record", "simulate plant and controller and write an MCAP log"),
    "audit": ("audit", "audit a log: does a listener on the sensor channel learn xc?"),
    "defend": ("defend", "design the noise-injection defence (SDP of Proposition 5)"),
    "batch": ("batch", "audit many logs, locally or on a Dask cluster"),
    "demo": ("demo", "reproduce the paper's Section 5 end to end"),
    "import": ("import_", "turn an array file (.mat, .npz, .csv) into a log"),
    "identify": ("identify", "identify the controller matrices from a log"),
    "robustness": ("robustness", "how much model knowledge the leak needs"),
    "view": ("view", "open a Rerun recording (.rrd) in the viewer"),
    "completion": ("completion", "print the shell completion hook (bash, zsh, fish)"),
    "kernels": ("kernels", "how the numba kernels run; --build compiles and caches them"),
}
#: The distributions ``--version`` lists: what a result's reproduction depends on.
VERSIONED = ("mcap", "numpy", "scipy", "rerun-sdk", "rosbags", "cvxpy", "numba")

EXIT_OK = 0
EXIT_BAD_INPUT = 2
#: stdout was closed early (``confaudit check M | head``): 128 + SIGPIPE, as a shell says.
EXIT_BROKEN_PIPE = 141


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2), as for every other bad input, and a
    "did you mean" for a mistyped command, option or choice."""

    def error(self, message: str) -> NoReturn:
        from confaudit.cli._guard import terminal_safe

        text = f"{_one_line(message)}{_suggestion(self, message)}"
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {terminal_safe(text)}\n")


def _suggestion(parser: argparse.ArgumentParser, message: str) -> str:
    """`` (did you mean X?)`` for an invalid choice or an unrecognised option, else ``""``."""
    m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if m:
        word, choices = m.group(1), re.findall(r"'([^']*)'", m.group(2))
    else:
        m = re.search(r"unrecognized arguments: (\S+)", message)
        if m is None or not m.group(1).startswith("-"):
            return ""
        word = m.group(1).split("=", 1)[0]
        choices = [o for a in parser._actions for o in a.option_strings]
    close = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


class _Version(argparse.Action):
    """``--version``: confaudit's version and those of the libraries results depend on,
    read from the installed distributions (nothing is imported)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, help="show the versions and exit")

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        print(version_text())
        parser.exit(0)


def version_text() -> str:
    """``confaudit X``, one ``name Y`` line per :data:`VERSIONED` distribution, and how the
    kernels run (:func:`confaudit._jit.status`)."""
    import importlib.metadata  # here: it costs every other command's start-up 40 ms

    from confaudit._jit import status

    lines = [f"confaudit {__version__}", f"python {sys.version.split()[0]}"]
    for name in VERSIONED:
        try:
            lines.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            lines.append(f"{name} not installed")
    lines.append(f"kernels {status()}")
    return "\n".join(lines)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (all of them when ``None``).

    Command modules may import heavy libraries (numba, cvxpy, mcap); importing just the
    one that runs keeps every start, and ``confaudit --help``, fast.
    """
    parser = _Parser(
        prog="confaudit",
        description="Can a listener on the sensor channel reconstruct the controller state?",
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, summary) in COMMANDS.items():
        path = f"confaudit.cli.{module}"
        if importlib.util.find_spec(path) is None:
            continue
        if command is None or command == name:
            importlib.import_module(path).register(sub)
        else:
            sub.add_parser(name, help=summary)
    return parser


def _command(argv: Sequence[str]) -> str:
    """The command word: the first argument that is not a top-level option."""
    return next((a for a in argv if not a.startswith("-")), "")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``confaudit`` script; returns the exit status.

    The command runs under :mod:`confaudit.cli._guard`: its output escaped, stop signals
    turned into a clean line and 130/143, numerical warnings kept off the terminal.
    """
    from confaudit.cli._guard import StopSignals, numeric_warnings, safe_stdout

    script = argv is None  # run as the confaudit script, not called by a program
    argv = list(sys.argv[1:] if argv is None else argv)
    if "_ARGCOMPLETE" in os.environ:  # the shell asks for completions: it needs every command
        import argcomplete

        argcomplete.autocomplete(build_parser())
    _say_when_compiling()
    parser = build_parser(_command(argv))
    args, extra = parser.parse_known_args(argv)
    if extra:
        _unrecognised(parser, args.command, extra)
    args = parser.parse_args(argv)
    stop = StopSignals()
    status = EXIT_BAD_INPUT
    try:
        with numeric_warnings() as warned:
            try:
                with stop, safe_stdout():
                    status = int(args.func(args))
            except ConfauditError as exc:
                if stop.signum is not None:
                    return _stopped(args.command, stop.name, stop.status, leave=script)
                flags = {**_flags(parser, args.command), **getattr(args, "flag_names", {})}
                text = exc.render(lambda p: flags.get(p, p), "use")
                _say(args.command, text)
                return EXIT_BAD_INPUT
            except KeyboardInterrupt:
                return _stopped(args.command, stop.name, stop.status, leave=script)
            except BrokenPipeError:
                # the reader of stdout went away (``| head``): nothing more to say to anyone
                _silence_stdout()
                return EXIT_BROKEN_PIPE
            except OSError as exc:
                if stop.signum is not None:
                    return _stopped(args.command, stop.name, stop.status, leave=script)
                # the operating system refused a file the command was given (a name too long,
                # a device gone): bad input, said on one line like every other
                where = f"{exc.filename}: " if exc.filename else ""
                _say(args.command, f"{where}{exc.strerror or exc}")
                return EXIT_BAD_INPUT
            except BaseException:
                # a stop met inside a library call can surface as another exception
                # (numba: SystemError "returned a result with an exception set")
                if stop.signum is not None:
                    return _stopped(args.command, stop.name, stop.status, leave=script)
                raise
        if warned:
            more = f" (and {len(warned) - 1} more)" if len(warned) > 1 else ""
            _say(
                args.command, f"warning: floating-point trouble in the numerics: {warned[0]}{more}"
            )
        return status
    finally:
        stop.restore()  # a stop's later signals were ignored until here


def _say_when_compiling() -> None:
    """Say on stderr, once, that numba is compiling kernels (a minute at most, cached): a
    run that reaches it before ``confaudit kernels --build`` has compiled them waits for it."""
    from confaudit import _jit

    def say() -> None:
        print(
            "confaudit: compiling numba kernels for this run (once: numba caches them; "
            "`confaudit kernels --build` compiles them ahead)",
            file=sys.stderr,
            flush=True,
        )

    _jit._State.on_compile = say


def _silence_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, io.UnsupportedOperation):
        pass


def _stopped(command: str, name: str, status: int, *, leave: bool = False) -> int:
    """The line of a stopped command; with ``leave`` (the ``confaudit`` script itself), the
    process ends here: a kernel still running in a worker thread must not hold its exit."""
    _say(command, f"interrupted by {name}: stopped")
    if leave:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(status)
    return status


def _say(command: str, text: str) -> None:
    """One clean line on stderr (untrusted text escaped, whitespace folded)."""
    from confaudit.cli._guard import terminal_safe

    print(f"confaudit {command}: {terminal_safe(_one_line(text))}", file=sys.stderr)


def _unrecognised(parser: argparse.ArgumentParser, command: str, extra: list[str]) -> NoReturn:
    """argparse's "unrecognized arguments", said by the command's parser (which knows the
    options that were meant)."""
    sub = _subparser(parser, command) or parser
    sub.error(f"unrecognized arguments: {' '.join(extra)}")


def _subparser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            sub: argparse.ArgumentParser = action.choices[command]
            return sub
    return None


def _flags(parser: argparse.ArgumentParser, command: str) -> dict[str, str]:
    """``dest -> --long-flag`` of ``command``'s options: how the CLI names a library
    error's ``parameter`` and ``fix``."""
    sub = _subparser(parser, command)
    if sub is None:
        return {}
    return {a.dest: max(a.option_strings, key=len) for a in sub._actions if a.option_strings}


def _one_line(message: str) -> str:
    return " ".join(message.split())
