"""The mathematics of the paper: closed loop, Riccati recursion, verdict, estimators,
simulation, identification and the defence; and attackers beyond the paper's (tapped
channels, filter, smoother: :mod:`.access`, :mod:`.attackers`, :mod:`.exposure`). Arrays
and frozen dataclasses in and out; nothing here touches a file or a log.
"""

from confaudit.maths.access import (
    Access,
    AccessRequest,
    Estimate,
)
from confaudit.maths.attackers import (
    Attackers,
    analyse_access,
)
from confaudit.maths.closedloop import (
    ClosedLoop,
    closed_loop,
)
from confaudit.maths.exposure import (
    Exposure,
    exposure,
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
    "Access",
    "AccessRequest",
    "Attackers",
    "ClosedLoop",
    "Convergence",
    "Estimate",
    "Exposure",
    "TheoryOptions",
    "TheoryResult",
    "Verdict",
    "analyse",
    "analyse_access",
    "closed_loop",
    "exposure",
    "fixed_gain",
]
