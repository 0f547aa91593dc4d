"""How much model knowledge the leak needs (``confaudit robustness``, docs/mismatch.md).

For each relative level ``eps`` the attacker's model is the true one with each perturbed
matrix replaced by ``M (1 + eps Delta)`` entrywise (zeros stay zeros: the structure is
known), ``Delta`` independent standard normals. Draw ``j`` uses the same ``Delta`` at every
level (common random numbers, so a curve over ``eps`` is one attacker growing less
precise), drawn from ``numpy.random.default_rng([seed, j])`` in the fixed order plant
``A, B, C``, controller ``A, B, C, D`` (all drawn whatever is perturbed). For each draw the
stationary true error on ``xc`` of each of the attacker's estimators (the Kalman
predictor at its limiting gain, Theorem 2's observer, the replica) is the Lyapunov
solution of :mod:`confaudit.maths.mismatch`, as a fraction of the true prior
``tr Sigma0_c``; ``inf`` when it has none (the augmented system unstable or marginal, or
the attacker's own loop unstable: no ``Sigma0^`` to start from).

The *tolerance* ``eps*`` of an estimator is the largest level up to which (at it and every
smaller level) the median stays below :data:`LEAK_FRACTION` of the prior.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from confaudit._validate import FloatArray, frozen
from confaudit.errors import ModelError
from confaudit.limits import check_levels
from confaudit.maths import mismatch as mm
from confaudit.maths.closedloop import ClosedLoop, closed_loop
from confaudit.maths.estimators import registry
from confaudit.maths.estimators.registry import EstimatorName
from confaudit.maths.theory import TheoryOptions, analyse
from confaudit.model.records import Model

Perturb = Literal["controller", "plant", "all"]
PERTURB: tuple[Perturb, ...] = ("controller", "plant", "all")
#: The default levels ``1e-4, 3e-4, ..., 0.3``.
LEVELS: tuple[float, ...] = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3)
DRAWS = 50
#: A median error below this fraction of the prior counts as the leak surviving.
LEAK_FRACTION = 1e-3
#: The quantile reported beside the median.
QUANTILE = 0.9


def deltas(model: Model, seed: int, draw: int) -> dict[str, FloatArray]:
    """The standard normals of draw ``draw`` (see module docstring), keyed ``plant.A`` ..."""
    rng = np.random.default_rng([seed, draw])
    p, c = model.plant, model.controller
    if p is None or c.C is None or c.D is None:
        raise ModelError("the robustness study needs a model with a plant and C, D")
    out: dict[str, FloatArray] = {}
    for key, M in (("plant.A", p.A), ("plant.B", p.B), ("plant.C", p.C)):
        out[key] = rng.standard_normal(M.shape)
    for key, M in (("controller.A", c.A), ("controller.B", c.B), ("controller.C", c.C)):
        out[key] = rng.standard_normal(M.shape)
    out["controller.D"] = rng.standard_normal(c.D.shape)
    return out


def perturbed(model: Model, eps: float, delta: dict[str, FloatArray], what: Perturb) -> Model:
    """``model`` with the matrices ``what`` names multiplied entrywise by ``1 + eps Delta``."""
    p, c = model.plant, model.controller
    assert p is not None and c.C is not None and c.D is not None
    if what in ("plant", "all"):
        p = replace(
            p,
            A=p.A * (1.0 + eps * delta["plant.A"]),
            B=p.B * (1.0 + eps * delta["plant.B"]),
            C=p.C * (1.0 + eps * delta["plant.C"]),
        )
    if what in ("controller", "all"):
        c = replace(
            c,
            A=c.A * (1.0 + eps * delta["controller.A"]),
            B=c.B * (1.0 + eps * delta["controller.B"]),
            C=c.C * (1.0 + eps * delta["controller.C"]),
            D=c.D * (1.0 + eps * delta["controller.D"]),
        )
    return Model(model.sample_time, c, p, f"{model.name or 'model'}, perturbed by {eps:g}")


def estimators() -> tuple[EstimatorName, ...]:
    """The estimators studied: every registered one with a form under an attacker of its
    own model (:attr:`~confaudit.maths.estimators.registry.EstimatorSpec.attacker`)."""
    return tuple(s.name for s in registry.specs() if s.attacker is not None)


def stationary_ratios(
    truth: Model, cl: ClosedLoop, attacker: Model, unit_circle_tol: float
) -> dict[EstimatorName, float]:
    """Each estimator's stationary true ``tr Cov(xc - xc^) / tr Sigma0_c`` (``inf``: none)."""
    t = mm.truth_system(truth, cl)
    acl = closed_loop(attacker)
    out: dict[EstimatorName, float] = {}
    for name in estimators():
        pred = registry.attacker_form(name, attacker, acl, unit_circle_tol)
        if pred is None:
            out[name] = np.inf
            continue
        ro = mm.readouts(truth, cl, attacker, pred.n_x, ("xc",))
        st = mm.stationary(t, pred, ro)
        out[name] = (
            np.inf if st.values is None else max(float(st.values[0]), 0.0) / float(ro.prior[0])
        )
    return out


@dataclass(frozen=True, eq=False)
class Sweep:
    """The study of one model: ``ratios[name]`` is ``levels x draws``."""

    model: Model
    what: Perturb
    levels: FloatArray
    draws: int
    seed: int
    ratios: dict[EstimatorName, FloatArray]
    exact: dict[EstimatorName, float]

    def median(self, name: EstimatorName) -> FloatArray:
        return order_statistic(self.ratios[name], 0.5)

    def quantile(self, name: EstimatorName) -> FloatArray:
        return order_statistic(self.ratios[name], QUANTILE)

    def unbounded(self, name: EstimatorName) -> list[int]:
        return [int(n) for n in np.count_nonzero(~np.isfinite(self.ratios[name]), axis=1)]

    def tolerance(self, name: EstimatorName) -> float | None:
        """``eps*``: the largest level up to which the median stays below LEAK_FRACTION."""
        ok = self.median(name) < LEAK_FRACTION
        if not ok[0]:
            return None
        bad = np.flatnonzero(~ok)
        last = (bad[0] - 1) if bad.size else ok.size - 1
        return float(self.levels[last])


def order_statistic(values: FloatArray, q: float) -> FloatArray:
    """Per row, the smallest value with at least a fraction ``q`` of the row at or below it
    (no interpolation: an infinite draw stays infinite, never NaN)."""
    return np.asarray(np.quantile(values, q, axis=1, method="inverted_cdf"), dtype=float)


def sweep(
    model: Model,
    what: Perturb = "all",
    levels: tuple[float, ...] = LEVELS,
    draws: int = DRAWS,
    seed: int = 0,
    options: TheoryOptions | None = None,
) -> Sweep:
    """The stationary errors of ``draws`` perturbed attackers at each level (module docstring).

    Raises
    ------
    ModelError
        The model has no plant, no actuator map, or an unstable closed loop; a level is not
        in ``(0, 1]`` or ``draws < 1``.
    """
    opt = options or TheoryOptions()
    if what not in PERTURB:
        raise ModelError(f"expected controller, plant or all, got {what!r}", parameter="perturb")
    if draws < 1:
        raise ModelError(f"must be at least 1, got {draws}", parameter="draws")
    check_levels(len(levels))
    if any(not (0.0 < lv <= 1.0) for lv in levels):
        raise ModelError(f"each level must be in (0, 1], got {list(levels)}", parameter="levels")
    cl = closed_loop(model)
    if cl.Sigma0 is None:
        raise ModelError(
            "the closed loop is unstable: no stationary error to perturb", parameter="model"
        )
    ordered = tuple(sorted(levels))
    ratios = {name: np.empty((len(ordered), draws)) for name in estimators()}
    for j in range(draws):
        d = deltas(model, seed, j)
        for i, eps in enumerate(ordered):
            got = stationary_ratios(model, cl, perturbed(model, eps, d, what), opt.unit_circle_tol)
            for name, r in got.items():
                ratios[name][i, j] = r
    exact = _exact(model, cl, opt)
    return Sweep(
        model, what, frozen(np.array(ordered)), draws, seed,
        {k: frozen(v) for k, v in ratios.items()}, exact,
    )  # fmt: skip


def _exact(model: Model, cl: ClosedLoop, opt: TheoryOptions) -> dict[EstimatorName, float]:
    """The exact attacker (``eps = 0``): the paper's verdict for the kalman (its limit, also
    when it is reached only polynomially), the stationary errors of the other two."""
    out = stationary_ratios(model, cl, model, opt.unit_circle_tol)
    th = analyse(model, opt)
    out[registry.KALMAN] = np.inf if th.residual_ratio is None else float(th.residual_ratio)
    return out
