"""Helpers shared by the outputs (report plots and the ``.rrd``): no I/O, no plotting.

* :func:`state_scale` -- the size of the logged controller state, the yardstick of the
  relative errors, and :data:`ROUNDING` of it, the level a perfect reconstruction in
  double precision ends at.
"""

from __future__ import annotations

import math

import numpy as np

#: Double-precision rounding, relative: an error at ``ROUNDING * scale`` is exact.
ROUNDING = float(np.finfo(np.float64).eps)


def state_scale(xc_mean_square: float | None, prior_trace: float | None) -> float:
    """``sqrt(mean ||xc||^2)`` of the log, else ``sqrt(tr Sigma0_c)``, else 1."""
    if xc_mean_square is not None and xc_mean_square > 0 and math.isfinite(xc_mean_square):
        return math.sqrt(xc_mean_square)
    if prior_trace is not None and prior_trace > 0:
        return math.sqrt(prior_trace)
    return 1.0
