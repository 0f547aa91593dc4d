"""``confaudit kernels [--build]``: how the numba kernels run here; compile and cache them.

Without options it prints the one line ``confaudit --version`` ends with. ``--build`` runs
the everyday commands on small logs with every kernel compiled by numba's JIT, so that
numba caches them (a minute or two, once per installation; a progress bar on a terminal);
from then on every command runs its kernels compiled from the first call
(:mod:`confaudit._jit`, :mod:`confaudit._kernelbuild`).
"""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser(
        "kernels",
        help="how the numba kernels run; --build compiles and caches them",
        description="Print how the numba kernels run here. --build compiles and caches "
        "those the everyday commands use (once per installation), so that no command "
        "waits for numba's compilation.",
    )
    p.add_argument(
        "--build",
        action="store_true",
        help="compile and cache the kernels now (a minute or two; progress on a terminal)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from confaudit import _jit

    if not args.build:
        print(f"kernels {_jit.status()}")
        return 0
    from confaudit import _kernelbuild
    from confaudit.cli import main
    from confaudit.cli._progress import progress_bar

    with progress_bar("{task.description}", "bar", "count", "elapsed") as bar:
        task = None if bar is None else bar.add_task("compiling kernels", total=None)

        def show(done: int, total: int, label: str) -> None:
            if bar is not None and task is not None:
                bar.update(task, completed=done, total=total, description=f"kernels: {label}")

        kernels, signatures, seconds = _kernelbuild.build(main, show)
    print(
        f"compiled and cached {signatures} signatures of {kernels} kernels in {seconds:.0f} s "
        f"(stamp {_jit.build_stamp()})"
    )
    return 0
