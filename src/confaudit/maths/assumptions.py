"""Checks of the paper's Assumptions 1 and 2 (Section 2.1), by PBH rank tests.

Each check returns ``True``/``False``, or ``None`` when the model lacks what it
needs (no plant, no actuator map). A violated assumption is reported, never raised.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from confaudit._validate import FloatArray
from confaudit.maths.closedloop import spectral_radius
from confaudit.model.records import Model

#: Singular values below ``RANK_RTOL * scale`` count as zero in the PBH tests.
RANK_RTOL = 1e-9

ASSUMPTION_NAMES = (
    "stabilizable",
    "detectable",
    "no_uncontrollable_unit_circle_modes",
    "controller_minimal",
    "closed_loop_stable",
)


def _pbh_uncontrollable(
    A: FloatArray, B: FloatArray, relevant: Callable[[complex], bool] | None = None
) -> list[complex]:
    """Eigenvalues ``lam`` of ``A`` with ``rank [lam I - A, B] < n`` (Popov-Belevitch-Hautus).

    Only those for which ``relevant(lam)`` holds are tested (all by default): one SVD per
    eigenvalue tested, so a stabilisability test of a large stable system stays cheap.
    """
    n = A.shape[0]
    scale = max(float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)), 1.0)
    bad = []
    for lam in np.linalg.eigvals(A):
        if relevant is not None and not relevant(complex(lam)):
            continue
        M = np.hstack([lam * np.eye(n) - A, B.astype(complex)])
        sv = np.linalg.svd(M, compute_uv=False)
        if sv[n - 1] <= RANK_RTOL * scale:
            bad.append(complex(lam))
    return bad


def stabilizable(A: FloatArray, B: FloatArray) -> bool:
    """No uncontrollable eigenvalue with ``|lam| >= 1``."""
    return not _pbh_uncontrollable(A, B, lambda lam: abs(lam) >= 1.0)


def detectable(C: FloatArray, A: FloatArray) -> bool:
    """``(C, A)`` detectable: ``(A^T, C^T)`` stabilizable."""
    return stabilizable(A.T, C.T)


def no_uncontrollable_unit_circle_modes(A: FloatArray, G: FloatArray, tol: float) -> bool:
    """``(A, G)`` has no uncontrollable eigenvalue within ``tol`` of the unit circle."""
    return not _pbh_uncontrollable(A, G, lambda lam: abs(abs(lam) - 1.0) <= tol)


def minimal(A: FloatArray, B: FloatArray, C: FloatArray) -> bool:
    """``(A, B)`` controllable and ``(C, A)`` observable."""
    return not _pbh_uncontrollable(A, B) and not _pbh_uncontrollable(A.T, C.T)


def check_assumptions(model: Model, unit_circle_tol: float) -> dict[str, bool | None]:
    """Assumption 1 (items 1-4) and Assumption 2 by name."""
    out: dict[str, bool | None] = dict.fromkeys(ASSUMPTION_NAMES)
    c, p = model.controller, model.plant
    if c.C is not None:
        out["controller_minimal"] = minimal(c.A, c.B, c.C)
    if p is None:
        return out
    out["stabilizable"] = stabilizable(p.A, p.B)
    out["detectable"] = detectable(p.C, p.A)
    w, V = np.linalg.eigh(p.Sigma_w)
    G = V * np.sqrt(np.clip(w, 0.0, None))  # Sigma_w^(1/2) up to an orthogonal factor
    out["no_uncontrollable_unit_circle_modes"] = no_uncontrollable_unit_circle_modes(
        p.A, G, unit_circle_tol
    )
    if c.C is not None and c.D is not None:
        Az_prime = np.block([[p.A + p.B @ c.D @ p.C, p.B @ c.C], [c.B @ p.C, c.A]])
        out["closed_loop_stable"] = spectral_radius(Az_prime) < 1.0
    return out
