"""How long an attacker must listen: identify the controller from ``N`` samples, then listen.

One experiment (``robustness --identify``): the attacker taps ``y`` and ``u`` of the true
loop for ``N`` samples (a seeded simulation, eq. 1-2 started stationary), realizes the
controller from them (:mod:`confaudit.maths.realization`, order and operating point
estimated), and then listens to ``y`` alone on fresh data (an independent simulation of
``FRESH`` samples) with the estimators built from what it identified: the replica (the
realized controller alone) and, for an attacker that also has the plant model, the Kalman
predictor and the observer. Its error is judged basis-free, on the controller's free
response ``Gamma xc - Gamma^ xc^`` (:mod:`confaudit.maths.mismatch`), as the mean over the
second half of the fresh samples divided by the prior ``tr Gamma Sigma0_c Gamma^T``. An
attacker whose identification is refused (too few samples) knows nothing: ratio 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import IdentificationError, ModelError
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.estimators import registry
from confaudit.maths.estimators.registry import EstimatorName
from confaudit.maths.estimators.replay import applicable_estimators, run_estimators
from confaudit.maths.mismatch import observability
from confaudit.maths.realization import realize_controller
from confaudit.maths.simulate import simulate
from confaudit.model.records import Controller, Model

#: Fresh samples the attacker listens to after identifying (the error is the second half's).
FRESH = 2000


@dataclass(frozen=True)
class Listening:
    """One experiment: the identified order (``None``: refused) and each estimator's error
    ratio (``inf`` when the estimator cannot be built or its estimate diverges)."""

    samples: int
    order: int | None
    ratios: dict[EstimatorName, float]


def listen(model: Model, samples: int, seed: int, draw: int, fresh: int = FRESH) -> Listening:
    """Identify from ``samples`` tapped samples, then listen (module docstring).

    The identification data are drawn with the seed of ``(seed, draw, samples, 0)``, the
    fresh data with that of ``(seed, draw, 0, 1)``: the same fresh data for every ``N``
    (and for the exact attacker of :func:`listen_exact`).
    """
    c = model.controller
    if model.plant is None or c.C is None or c.D is None:
        raise ModelError("identification experiments need a model with a plant and C, D")
    if closed_loop(model).Sigma0 is None:
        raise ModelError("the closed loop is unstable: nothing to listen to", parameter="model")
    tapped = simulate(model, samples, _seed(seed, draw, samples, 0))
    try:
        r = realize_controller(tapped.y, tapped.u)
    except IdentificationError:
        return Listening(samples, None, dict.fromkeys(registry.names(), 1.0))
    ctrl = Controller(r.Ac, r.Bc, r.Cc, r.Dc, None, r.y_offset, "identified")
    return Listening(samples, r.order, _listen(model, ctrl, seed, draw, fresh))


def listen_exact(
    model: Model, seed: int, draw: int, fresh: int = FRESH
) -> dict[EstimatorName, float]:
    """The same fresh data heard by the paper's attacker (the exact model): the reference."""
    return _listen(model, model.controller, seed, draw, fresh)


def _listen(
    model: Model, ctrl: Controller, seed: int, draw: int, fresh: int
) -> dict[EstimatorName, float]:
    c = model.controller
    assert c.C is not None and ctrl.C is not None
    cl = closed_loop(model)
    assert cl.Sigma0 is not None
    Gamma = observability(c.C, c.A)
    Gamma_hat = observability(ctrl.C, ctrl.A)
    Sc = cl.Sigma0[cl.n_x :, cl.n_x :]
    prior = float(np.trace(Gamma @ Sc @ Gamma.T))
    data = simulate(model, fresh, _seed(seed, draw, 0, 1))
    ratios: dict[EstimatorName, float] = dict.fromkeys(registry.names(), np.inf)
    with_plant = Model(model.sample_time, ctrl, model.plant, "identified controller")
    for name in registry.names():
        attacker = with_plant if registry.get(name).needs_plant else Model(model.sample_time, ctrl)
        try:
            if name not in applicable_estimators(attacker):
                continue
        except ModelError:
            continue
        only: tuple[EstimatorName] = (name,)
        trace = run_estimators(attacker, data.y, only)[name]
        ratios[name] = _ratio(data.xc, trace.xc_hat, Gamma, Gamma_hat, prior)
    return ratios


def _ratio(
    xc: FloatArray, xc_hat: FloatArray, Gamma: FloatArray, Gamma_hat: FloatArray, prior: float
) -> float:
    """``mean ||Gamma xc - Gamma^ xc^||^2 / prior`` over the second half of the samples."""
    half = xc.shape[0] // 2
    with np.errstate(over="ignore", invalid="ignore"):
        e = xc[half:] @ Gamma.T - xc_hat[half:] @ Gamma_hat.T
        value = float(np.mean(np.sum(e**2, axis=1))) / prior
    return value if np.isfinite(value) else float("inf")


def _seed(seed: int, draw: int, samples: int, k: int) -> int:
    """A 63-bit seed for :func:`simulate` from the experiment's coordinates."""
    ss = np.random.SeedSequence([seed, draw, samples, k])
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


@dataclass(frozen=True, eq=False)
class ListeningStudy:
    """``ratios[name]`` is ``len(samples) x draws``; ``orders`` the identified orders (0:
    refused); ``exact[name]`` the exact attacker's ratio per draw, on the same fresh data."""

    samples: tuple[int, ...]
    draws: int
    fresh: int
    ratios: dict[EstimatorName, FloatArray]
    orders: FloatArray
    exact: dict[EstimatorName, FloatArray]


def study(
    model: Model, samples: tuple[int, ...], draws: int, seed: int, fresh: int = FRESH
) -> ListeningStudy:
    """:func:`listen` for every ``N`` in ``samples`` and ``draws`` draws of each."""
    if not samples or any(n < 1 for n in samples):
        raise ModelError(f"sample counts must be >= 1, got {list(samples)}", parameter="identify")
    ns = tuple(sorted(samples))
    ratios = {name: np.empty((len(ns), draws)) for name in registry.names()}
    exact = {name: np.empty((1, draws)) for name in registry.names()}
    orders = np.zeros((len(ns), draws))
    for j in range(draws):
        for name, v in listen_exact(model, seed, j, fresh).items():
            exact[name][0, j] = v
        for i, n in enumerate(ns):
            got = listen(model, n, seed, j, fresh)
            orders[i, j] = 0 if got.order is None else got.order
            for name, v in got.ratios.items():
                ratios[name][i, j] = v
    return ListeningStudy(ns, draws, fresh, ratios, orders, exact)
