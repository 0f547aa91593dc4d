"""The attacker with a model of its own, built once for everything that judges it.

The verdict (:mod:`confaudit.maths.mismatch_verdict`, :mod:`confaudit.maths.mismatch_access`),
the estimators replayed over a log and their true errors (:mod:`confaudit.audit.mismatch`)
all need the same things: the attacker's access, its model, the true closed loop and the
attacker's own (eq. 3, each from its model), and which of its estimators apply.
:func:`mismatched_attacker` computes them once; the one :class:`MismatchedAttacker` is passed
down. Numerics only.
"""

from __future__ import annotations

from dataclasses import dataclass

from confaudit.maths import mismatch as mm
from confaudit.maths.access import Access
from confaudit.maths.closedloop import ClosedLoop, closed_loop
from confaudit.maths.estimators import registry
from confaudit.model.records import Model


@dataclass(frozen=True, eq=False)
class MismatchedAttacker:
    """The attacker of one audit or check (see module docstring).

    Attributes
    ----------
    truth, model
        The true model and the attacker's (dimensions checked against each other).
    access
        What the attacker taps and estimates (resolved against ``truth``).
    closed
        The true closed loop (``None`` without a plant or the actuator map).
    own
        The attacker's closed loop (``None`` when its model has no plant or actuator map).
    identical
        The two models are bit-identical (names aside): the paper's attacker.
    """

    truth: Model
    model: Model
    access: Access
    closed: ClosedLoop | None
    own: ClosedLoop | None
    identical: bool

    @property
    def paper(self) -> bool:
        """The access is the paper's (every sensor, no actuator, the predictor)."""
        return self.access.is_paper(self.truth.controller.n_y)

    @property
    def full(self) -> bool:
        """The attacker's model has a plant and the actuator map."""
        return self.model.plant is not None and self.model.controller.has_actuator_map

    @property
    def estimator(self) -> registry.EstimatorName:
        """The estimator its verdict judges: the optimal predictor from its own model, or
        the replica without a plant model."""
        return registry.KALMAN if self.full else registry.REPLICA

    @property
    def measure(self) -> mm.ReadoutName:
        """The error judged: ``xc``, or the free response for an identified state basis."""
        return "free-response" if self.model.controller.state_basis == "identified" else "xc"


def mismatched_attacker(
    truth: Model, attacker: Model, access: Access, *, closed: ClosedLoop | None = None
) -> MismatchedAttacker:
    """The attacker ``attacker`` (its model) with ``access`` on ``truth``, built once.

    ``closed`` may pass ``truth``'s closed loop when the caller has it already.

    Raises
    ------
    ModelError
        The dimensions of the two models disagree (:func:`mm.check_dimensions`).
    """
    mm.check_dimensions(truth, attacker)
    cl = closed
    if cl is None and truth.plant is not None and truth.controller.has_actuator_map:
        cl = closed_loop(truth)
    identical = mm.same_matrices(truth, attacker)
    own: ClosedLoop | None = None
    if attacker.plant is not None and attacker.controller.has_actuator_map:
        # the same matrices: the same closed loop, not computed twice
        own = cl if identical and cl is not None else closed_loop(attacker)
    return MismatchedAttacker(truth, attacker, access, cl, own, identical)
