"""``confaudit completion bash|zsh|fish``: print the shell hook of argcomplete.

argcomplete, not a static generator such as shtab: it covers fish as well as bash and
zsh, and it completes from the installed parser itself (``confaudit`` answers the shell
when ``_ARGCOMPLETE`` is set, in :func:`confaudit.cli.main`), so completions never go stale
when an option is added. Install the hook once, e.g.
``eval "$(confaudit completion bash)"`` in ``~/.bashrc``,
``confaudit completion zsh > ~/.zfunc/_confaudit``, or
``confaudit completion fish > ~/.config/fish/completions/confaudit.fish``.
"""

from __future__ import annotations

import argparse
from typing import Any

SHELLS = ("bash", "zsh", "fish")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "completion",
        help="print the shell completion hook (bash, zsh, fish)",
        description="Print the shell code that makes TAB complete confaudit's commands, "
        'options and files. bash: eval "$(confaudit completion bash)" in ~/.bashrc; '
        "zsh: the same in ~/.zshrc; fish: confaudit completion fish > "
        "~/.config/fish/completions/confaudit.fish",
    )
    p.add_argument("shell", choices=SHELLS, help="the shell to complete in")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import argcomplete

    # zsh uses the bash hook through bashcompinit, as argcomplete documents
    print(argcomplete.shellcode(["confaudit"], shell=args.shell), end="")
    return 0
