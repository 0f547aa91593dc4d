"""One BLAS thread for commands made of thousands of small solves (``robustness``, ``demo``).

On a busy machine OpenBLAS's threads only wait for each other on 3x3 to 12x12 problems:
scipy's ``solve_discrete_are`` measured 15 ms per call with them and 0.9 ms without on
this project's shared two-core machine. The setting takes effect only if numpy has not
been imported yet (the command modules import it inside ``run``), and an explicit setting
in the environment wins.
"""

from __future__ import annotations

import os
import sys

_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas() -> None:
    """Ask the BLAS libraries for one thread (see the module docstring)."""
    if "numpy" not in sys.modules:
        for var in _VARIABLES:
            os.environ.setdefault(var, "1")
