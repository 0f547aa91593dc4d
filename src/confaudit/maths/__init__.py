"""The mathematics of the paper: closed loop, Riccati recursion, verdict, estimators,
simulation, identification and the defence. Arrays and frozen dataclasses in and out;
nothing here touches a file or a log.
"""

from confaudit.maths.closedloop import (
    ClosedLoop,
    closed_loop,
)
from confaudit.maths.theory import (
    Convergence,
    TheoryOptions,
    TheoryResult,
    Verdict,
    analyse,
    fixed_gain,
)

__all__ = [
    "ClosedLoop",
    "Convergence",
    "TheoryOptions",
    "TheoryResult",
    "Verdict",
    "analyse",
    "closed_loop",
    "fixed_gain",
]
