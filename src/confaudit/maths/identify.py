"""Least-squares identification of a controller from logged ``y`` and ``xc`` (and ``u``).

The controller of eq. (2) is linear in its matrices::

    xc(k+1) = Ac xc(k) + Bc (y(k) - y0),     u(k) = Cc xc(k) + Dc (y(k) - y0),

so stacking the samples gives ordinary least-squares problems ``Y = Phi Theta`` with
regressor rows ``phi(k) = [xc(k)^T, (y(k) - y0)^T]`` (and a constant 1 when the
operating point ``y0`` is to be estimated: the intercept is ``-Bc y0``). Only rows
whose samples are all finite are used, so gaps in a log are skipped, never joined.

The problem is refused when the data cannot determine the matrices: too few usable
rows, or a regressor whose columns are (numerically) dependent — e.g. ``y`` never
moved, or ``xc`` stayed in a subspace.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from confaudit._validate import FloatArray, frozen
from confaudit.errors import IdentificationError
from confaudit.maths.closedloop import spectral_radius

#: Column-scaled condition number above which the regression counts as rank-deficient.
MAX_CONDITION = 1e10
#: Usable rows required per unknown in each row of Theta.
ROWS_PER_UNKNOWN = 2


@dataclass(frozen=True, eq=False)
class Identification:
    """Identified controller matrices and the quality of the fit.

    ``residual_state`` is ``||Y - Phi Theta||_F / ||Y||_F`` of the state equation,
    ``residual_output`` the same for the actuator equation (``None`` without ``u``);
    ``condition_number`` is that of the column-scaled regressor.
    """

    Ac: FloatArray
    Bc: FloatArray
    Cc: FloatArray | None
    Dc: FloatArray | None
    y_offset: FloatArray
    offset_estimated: bool
    residual_state: float
    residual_output: float | None
    condition_number: float
    rows_used: int

    @property
    def controller_spectral_radius(self) -> float:
        return spectral_radius(self.Ac)


def identify_controller(
    y: FloatArray,
    xc: FloatArray,
    u: FloatArray | None = None,
    y_offset: FloatArray | None = None,
) -> Identification:
    """Identify ``(Ac, Bc)`` and, with ``u``, ``(Cc, Dc)`` (see module docstring).

    Parameters
    ----------
    y, xc, u
        Samples on one grid, shape ``(N, n)``; NaN marks a missing sample.
    y_offset
        The operating point ``y0``; ``None`` estimates it from the intercept.
    """
    y = np.asarray(y, dtype=float)
    xc = np.asarray(xc, dtype=float)
    if y.ndim != 2 or xc.ndim != 2 or y.shape[0] != xc.shape[0]:
        raise IdentificationError("y and xc must be sample-by-channel arrays of the same length")
    n, n_c = xc.shape
    n_y = y.shape[1]
    estimate = y_offset is None
    y0 = np.zeros(n_y) if y_offset is None else np.asarray(y_offset, dtype=float).reshape(n_y)
    dy = y - y0
    ok = np.all(np.isfinite(xc), axis=1) & np.all(np.isfinite(dy), axis=1)
    rows = ok[:-1] & ok[1:]
    Phi = np.hstack([xc[:-1][rows], dy[:-1][rows]])
    if estimate:
        Phi = np.hstack([Phi, np.ones((Phi.shape[0], 1))])
    unknowns = Phi.shape[1]
    if Phi.shape[0] < ROWS_PER_UNKNOWN * unknowns:
        raise IdentificationError(
            f"too few usable samples: {Phi.shape[0]} consecutive pairs for {unknowns} unknowns "
            f"per row (need at least {ROWS_PER_UNKNOWN * unknowns})"
        )
    cond = _scaled_condition(Phi)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        what = "y and xc (and the operating point)" if estimate else "y and xc"
        raise IdentificationError(
            f"the data do not determine the controller: the regression on {what} is "
            f"rank-deficient (scaled condition number {cond:.3g}); the log needs more excitation"
            + (" or a given operating point (y_offset)" if estimate else "")
        )
    Y = xc[1:][rows]
    Theta, res_state = _lstsq(Phi, Y)
    Ac = Theta[:n_c].T
    Bc = Theta[n_c : n_c + n_y].T
    if estimate:
        # intercept d = -Bc y0; y0 is determined only if Bc has full column rank
        d = Theta[-1]
        if np.linalg.matrix_rank(Bc) < n_y:
            raise IdentificationError(
                "the operating point y_offset cannot be estimated (Bc is rank-deficient): give it"
            )
        y0 = np.asarray(scipy.linalg.lstsq(Bc, -d)[0], dtype=float)
    Cc = Dc = None
    res_out = None
    if u is not None:
        u = np.asarray(u, dtype=float)
        if u.ndim != 2 or u.shape[0] != n:
            raise IdentificationError("u must be a sample-by-channel array as long as xc")
        okr = ok & np.all(np.isfinite(u), axis=1)
        Phi_u = np.hstack([xc[okr], (y[okr] - y0)])
        if Phi_u.shape[0] < ROWS_PER_UNKNOWN * Phi_u.shape[1]:
            raise IdentificationError("too few usable samples with u to identify Cc, Dc")
        Theta_u, res_out = _lstsq(Phi_u, u[okr])
        Cc = Theta_u[:n_c].T
        Dc = Theta_u[n_c:].T
    return Identification(
        Ac=frozen(Ac),
        Bc=frozen(Bc),
        Cc=None if Cc is None else frozen(Cc),
        Dc=None if Dc is None else frozen(Dc),
        y_offset=frozen(y0),
        offset_estimated=estimate,
        residual_state=res_state,
        residual_output=res_out,
        condition_number=cond,
        rows_used=int(Phi.shape[0]),
    )


def _scaled_condition(Phi: FloatArray) -> float:
    norms = np.linalg.norm(Phi, axis=0)
    if np.any(norms == 0.0):
        return float("inf")
    sv = np.linalg.svd(Phi / norms, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def _lstsq(Phi: FloatArray, Y: FloatArray) -> tuple[FloatArray, float]:
    Theta = np.asarray(scipy.linalg.lstsq(Phi, Y)[0], dtype=float)
    scale = float(np.linalg.norm(Y))
    res = float(np.linalg.norm(Phi @ Theta - Y)) / scale if scale > 0 else 0.0
    return Theta, res
