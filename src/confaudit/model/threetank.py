"""The paper's three-tank example (Section 5) and how its unprinted gains are recovered.

The paper gives the continuous plant, ``Ts = 0.5``, ``Sw = I3``, ``Sv = 0.1 I2``, the
gains ``K_U`` and ``K_I`` to four decimals, and spectra, but not the observer gain
``L`` nor ``K_S``. They are recovered here, deterministically:

* ``L`` has six entries. Placing ``A - L C`` at 0.1, 0.2, 0.3 fixes three of them
  (hard constraints, met to rounding). The other three are fitted by least squares
  to the printed spectra of ``A - B K_U - L C`` (1.5, -0.5175, -0.1066) and
  ``A - B K_I - L C`` (1, -0.2227, -0.3693): six equations, three unknowns, met to
  the printed digits, so the printed data pin ``L`` down.
* ``K_S`` places ``A - B K_S`` at 0.4, 0.5, 0.6 (three of its six entries); among those
  gains it is the one nearest scipy's ``place_poles`` result that also reproduces the
  printed ``rho(A - B K_S - L C) = 0.4167``. (Tools differ in pole-placement gains.)
* ``K_I`` as printed puts the controller eigenvalue at about 1.0000047, outside the
  unit circle. It is corrected by the smallest change (least Frobenius norm) that puts
  one eigenvalue of ``A - B K_I - L C`` at exactly 1 (to 1e-12), the paper's marginal case.

``python -m confaudit.model.threetank DIR`` writes the three bundled model files.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.optimize
import scipy.signal

from confaudit._validate import FloatArray
from confaudit.model.records import zoh

Which = Literal["KS", "KU", "KI"]

SAMPLE_TIME = 0.5
A_CONT = np.array([[-2.0, 2.0, 0.0], [2.0, -4.0, 2.0], [0.0, 2.0, -3.0]])
B_CONT = np.array([[0.5, 0.0], [0.0, 0.0], [0.0, 0.5]])
C = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
SIGMA_W = np.eye(3)
SIGMA_V = 0.1 * np.eye(2)

#: Printed in Section 5.2.
K_U_PRINTED = np.array([[0.5530, 1.9589, 1.2225], [1.8414, 27.0785, -12.9349]])
K_I_PRINTED = np.array([[3.0988, -6.0472, 2.3966], [4.0471, 10.8175, -4.4516]])
OBSERVER_POLES = (0.1, 0.2, 0.3)
K_S_POLES = (0.4, 0.5, 0.6)
#: Spectra printed in Section 5.2 (4 decimals).
SPECTRUM_KU = (1.5, -0.5175, -0.1066)
SPECTRUM_KI = (1.0, -0.2227, -0.3693)
RHO_KS = 0.4167

NAMES = {
    "KS": "three-tank, stable controller K_S",
    "KU": "three-tank, unstable controller K_U",
    "KI": "three-tank, marginal controller K_I",
}


def discrete_plant() -> tuple[FloatArray, FloatArray]:
    """``A, B`` of the three-tank system, ZOH at ``Ts = 0.5``."""
    return zoh(A_CONT, B_CONT, SAMPLE_TIME)


def _charpoly(M: FloatArray) -> FloatArray:
    return np.real(np.poly(M))[1:]


def _project(
    f: Callable[[FloatArray], FloatArray], x0: FloatArray, tol: float = 1e-14
) -> FloatArray:
    """Smallest-step Gauss-Newton projection of ``x0`` onto ``{x : f(x) = 0}``."""
    x = np.array(x0, dtype=float)
    h = 1e-7
    for _ in range(100):
        r = f(x)
        if np.max(np.abs(r)) <= tol:
            return x
        J = np.empty((r.size, x.size))
        for i in range(x.size):
            e = np.zeros_like(x)
            e[i] = h
            J[:, i] = (f(x + e) - f(x - e)) / (2 * h)
        x = x - np.linalg.lstsq(J, r, rcond=None)[0]
    raise RuntimeError("projection did not converge")  # pragma: no cover


def observer_gain() -> FloatArray:
    """``L`` recovered from the printed spectra (see module docstring)."""
    A, B = discrete_plant()
    target_l = np.real(np.poly(OBSERVER_POLES))[1:]
    target_u = np.real(np.poly(SPECTRUM_KU))[1:]
    target_i = np.real(np.poly(SPECTRUM_KI))[1:]

    def hard(v: FloatArray) -> FloatArray:
        return _charpoly(A - v.reshape(3, 2) @ C) - target_l

    def soft(v: FloatArray) -> FloatArray:
        L = v.reshape(3, 2)
        return np.concatenate(
            [
                _charpoly(A - B @ K_U_PRINTED - L @ C) - target_u,
                _charpoly(A - B @ K_I_PRINTED - L @ C) - target_i,
            ]
        )

    start = scipy.signal.place_poles(A.T, C.T, OBSERVER_POLES).gain_matrix.T.ravel()
    fit = scipy.optimize.least_squares(
        lambda v: np.concatenate([1e4 * hard(v), soft(v)]),
        start,
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
    )
    return np.asarray(_project(hard, fit.x).reshape(3, 2), dtype=np.float64)


def stable_gain(L: FloatArray) -> FloatArray:
    """``K_S`` (see module docstring)."""
    A, B = discrete_plant()
    target = np.real(np.poly(K_S_POLES))[1:]
    K0 = scipy.signal.place_poles(A, B, K_S_POLES).gain_matrix

    def cons(d: FloatArray) -> FloatArray:
        K = K0 + d.reshape(2, 3)
        rho = np.max(np.abs(np.linalg.eigvals(A - B @ K - L @ C)))
        return np.concatenate([_charpoly(A - B @ K) - target, [rho - RHO_KS]])

    # Least-norm solution of cons(d) = 0 from d = 0: Gauss-Newton minimal steps.
    return np.asarray(K0 + _project(cons, np.zeros(6)).reshape(2, 3), dtype=np.float64)


def marginal_gain(L: FloatArray) -> FloatArray:
    """``K_I`` corrected minimally so that ``A - B K_I - L C`` has an eigenvalue at 1."""
    A, B = discrete_plant()

    def cons(v: FloatArray) -> FloatArray:
        return np.array([np.linalg.det(np.eye(3) - (A - B @ v.reshape(2, 3) - L @ C))])

    return _project(cons, K_I_PRINTED.ravel(), tol=1e-16).reshape(2, 3)


def gains() -> tuple[dict[Which, FloatArray], FloatArray]:
    """``K`` of each bundled controller, and the shared observer gain ``L``."""
    L = observer_gain()
    return {"KS": stable_gain(L), "KU": K_U_PRINTED.copy(), "KI": marginal_gain(L)}, L


def _matrix(key: str, M: FloatArray) -> str:
    rows = ",\n".join("  [" + ", ".join(repr(float(v)) for v in row) + "]" for row in M)
    return f"{key} = [\n{rows},\n]"


def model_file_text(which: Which, K: FloatArray, L: FloatArray) -> str:
    """The bundled model file for controller ``which``."""
    about = {
        "KS": "K_S: places A - B K_S at 0.4, 0.5, 0.6 (rho(A - B K_S - L C) = 0.4167).",
        "KU": "K_U: as printed in Section 5.2 (controller eigenvalue at 1.5).",
        "KI": "K_I: printed K_I corrected minimally so that a controller eigenvalue is at 1.",
    }[which]
    lines = [
        "# The three-tank system of Umsonst & Sandberg, Section 5 (continuous A, B; ZOH at Ts).",
        f"# {about}",
        "# L: not printed in the paper; recovered from its printed spectra (A - L C at",
        "# 0.1, 0.2, 0.3 and the spectra of A - B K_U - L C, A - B K_I - L C).",
        "# Generated by `python -m confaudit.model.threetank`; see confaudit/model/threetank.py.",
        f'name = "{NAMES[which]}"',
        f"sample_time = {SAMPLE_TIME!r}",
        "",
        "[plant]",
        "continuous = true",
        _matrix("A", A_CONT),
        _matrix("B", B_CONT),
        _matrix("C", C),
        _matrix("Sigma_w", SIGMA_W),
        _matrix("Sigma_v", SIGMA_V),
        "",
        "[controller]",
        "# observer-based: A = A_p - B_p K - L C_p, B = L, C = -K, D = 0",
        _matrix("K", K),
        _matrix("L", L),
    ]
    return "\n".join(lines) + "\n"


def write_models(directory: Path) -> list[Path]:
    """Write ``three-tank-{KS,KU,KI}.toml`` into ``directory``."""
    K, L = gains()
    out = []
    for which, gain in K.items():
        path = directory / f"three-tank-{which}.toml"
        path.write_text(model_file_text(which, gain, L))
        out.append(path)
    return out


if __name__ == "__main__":  # pragma: no cover
    for p in write_models(Path(sys.argv[1] if len(sys.argv) > 1 else ".")):
        print(p)
