"""The attacker options of ``check``, ``audit`` and ``batch`` (docs/attackers.md).

``--sensors``, ``--actuators``, ``--estimate``, ``--lag``, and ``--against`` for
``--fail-on-leak``. Defaults: the paper's attacker, failing on its verdict alone.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from confaudit.workflows.access import AccessRequest

ESTIMATES = ("predictor", "filter", "smoother")
AGAINST = ("predictor", "any")


def add_access_options(p: argparse.ArgumentParser, *, against: bool = True) -> None:
    """The options that say which attacker is judged (and, with ``against``, ``--against``)."""
    p.add_argument(
        "--sensors",
        metavar="LIST",
        help="tapped rows of y: 0-based indices, channel names, all or none (default all)",
    )
    p.add_argument(
        "--actuators",
        metavar="LIST",
        help="tapped rows of u: 0-based indices, channel names, all or none (default none)",
    )
    p.add_argument(
        "--estimate",
        choices=ESTIMATES,
        default="predictor",
        help="what the attacker computes: predictor (the paper's, default), filter, "
        "or fixed-lag smoother",
    )
    p.add_argument("--lag", type=int, default=50, help="the smoother's fixed lag (default 50)")
    if against:
        p.add_argument(
            "--against",
            choices=AGAINST,
            default="predictor",
            help="--fail-on-leak fails when the attacker judged leaks (predictor: the "
            "verdict keys' attacker, by default the paper's) or when it or any stronger "
            "attacker of stronger_attackers does (any)",
        )


def access_request(args: argparse.Namespace) -> AccessRequest:
    from confaudit.workflows.access import AccessRequest

    return AccessRequest(args.sensors, args.actuators, args.estimate, args.lag)
