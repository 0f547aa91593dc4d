"""``confaudit demo``: the paper's Section 5 reproduced, with its table (:mod:`.table`),
figures (:mod:`.plots`) and front page (:mod:`.index`).
"""

from confaudit.workflows.demo.config import (
    DemoConfig,
    DemoResult,
)
from confaudit.workflows.demo.run import (
    run_demo,
)

__all__ = [
    "DemoConfig",
    "DemoResult",
    "run_demo",
]
