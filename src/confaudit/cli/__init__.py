"""The ``confaudit`` command line: thin, one module per command.

Each module ``confaudit.cli.<command>`` defines ``register(subparsers)`` (adding its
parser and setting ``func``). Only this package turns library errors into exit
codes: 2 for bad input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence
from typing import NoReturn

from confaudit import __version__
from confaudit.errors import ConfauditError

#: Command name -> module; a command is offered when its module exists.
COMMANDS = {
    "check": "check",
    "record": "record",
    "audit": "audit",
    "defend": "defend",
    "batch": "batch",
    "demo": "demo",
    "import": "import_",
    "identify": "identify",
    "view": "view",
}

EXIT_OK = 0
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2), as for every other bad input."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="confaudit",
        description="Can a listener on the sensor channel reconstruct the controller state?",
    )
    parser.add_argument("--version", action="version", version=f"confaudit {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in COMMANDS.values():
        name = f"confaudit.cli.{module}"
        if importlib.util.find_spec(name) is not None:
            importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``confaudit`` script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status: int = args.func(args)
    except ConfauditError as exc:
        print(f"confaudit {args.command}: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"confaudit {args.command}: interrupted", file=sys.stderr)
        return 130
    return status


def _one_line(message: str) -> str:
    return " ".join(message.split())
