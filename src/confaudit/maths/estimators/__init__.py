"""The attacker's estimators of the controller state replayed over measurements
(Section 3): the optimal predictor, Theorem 2's observer and the controller replica, each
with a numba engine (:mod:`._replay_kernels`) and a plain numpy reference (:mod:`._replay_numpy`),
listed with what each is, when it applies and how it is replayed in :mod:`.registry`
(:func:`register` adds one);
and the tapped attacker's optimal predictor, filter or fixed-lag smoother (:mod:`.tapped`,
engines :mod:`._tap_replay_kernels` and :mod:`._tap_replay_numpy`).
"""

from confaudit.maths.estimators.registry import EstimatorSpec, register, unregister
from confaudit.maths.estimators.replay import (
    ESTIMATORS,
    EstimatorName,
    EstimatorOptions,
    EstimatorTrace,
    KalmanTrace,
    ObserverTrace,
    PredictorTrace,
    ReplicaTrace,
    applicable_estimators,
    missing_samples,
    run_estimators,
    run_kalman,
    run_observer,
    run_replica,
)
from confaudit.maths.estimators.tapped import TappedTrace, run_tapped

__all__ = [
    "ESTIMATORS",
    "EstimatorName",
    "EstimatorOptions",
    "EstimatorSpec",
    "EstimatorTrace",
    "KalmanTrace",
    "ObserverTrace",
    "PredictorTrace",
    "ReplicaTrace",
    "TappedTrace",
    "applicable_estimators",
    "missing_samples",
    "register",
    "run_estimators",
    "run_kalman",
    "run_observer",
    "run_replica",
    "run_tapped",
    "unregister",
]
