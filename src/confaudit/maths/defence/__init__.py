"""The noise-injection defence of Section 4.1: the SDP of Proposition 5 (:mod:`.sdp`),
its design and verification (:mod:`.design`), and what a defended log should show
(:mod:`.expect`).
"""

from confaudit.maths.defence.design import (
    DefenceOptions,
    DefenceResult,
    design,
    sweep,
)
from confaudit.maths.defence.sdp import (
    SdpSolution,
    solve_sdp,
)

__all__ = [
    "DefenceOptions",
    "DefenceResult",
    "SdpSolution",
    "design",
    "solve_sdp",
    "sweep",
]
