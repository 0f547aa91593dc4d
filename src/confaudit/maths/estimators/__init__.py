"""The attacker's estimators of the controller state replayed over measurements
(Section 3): the optimal predictor, Theorem 2's observer and the controller replica, each
with a numba engine (:mod:`.kernels`) and a plain numpy reference (:mod:`.reference`).
"""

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

__all__ = [
    "ESTIMATORS",
    "EstimatorName",
    "EstimatorOptions",
    "EstimatorTrace",
    "KalmanTrace",
    "ObserverTrace",
    "PredictorTrace",
    "ReplicaTrace",
    "applicable_estimators",
    "missing_samples",
    "run_estimators",
    "run_kalman",
    "run_observer",
    "run_replica",
]
