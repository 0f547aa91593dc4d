"""What the demo is asked to do (:class:`DemoConfig`) and where it put everything
(:class:`DemoResult`): the records shared by the run and the front page."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from confaudit.maths.defence.expect import PAPER_GAMMAS
from confaudit.workflows.demo.beyond import Beyond
from confaudit.workflows.demo.table import Row


@dataclass(frozen=True)
class DemoConfig:
    """Lengths of the logs and of the plotted windows.

    ``steps`` for K_S, K_U and the defended K_S; ``ki_steps`` for K_I, whose error falls
    only like ``k^-1/2`` (the paper: 10^6 steps). ``fig2_window``/``fig4_window``: the
    samples shown in Figures 2 and 4.
    """

    steps: int = 20_000
    ki_steps: int = 1_000_000
    seed: int = 1
    gammas: tuple[float, ...] = PAPER_GAMMAS
    fig2_window: int = 100
    fig4_window: int = 300
    report: bool = True
    rrd: bool = True
    #: The section beyond the paper (docs/attackers.md): exposures, facts, two audits.
    beyond: bool = True
    #: ``robustness`` stage: draws per level and per N, and the N of ``--identify``.
    robustness_draws: int = 20
    identify_samples: tuple[int, ...] = (50, 100, 200, 1000)

    @classmethod
    def quick(cls) -> DemoConfig:
        """Short logs (K_I 20,000 samples): the same outputs in a few seconds."""
        return cls(steps=2_000, ki_steps=20_000, robustness_draws=4, identify_samples=(50, 200))


@dataclass(frozen=True)
class DemoResult:
    """Where everything went, and the table."""

    out_dir: Path
    rows: tuple[Row, ...]
    audits: dict[str, dict[str, Any]]
    figures: tuple[Path, ...]
    reports: tuple[Path, ...]
    recordings: tuple[Path, ...]
    index: Path
    index_html: Path
    table: Path
    summary: Path
    elapsed_s: float
    beyond: Beyond | None = None
    #: The ``robustness`` stage's JSON document and the files it wrote (``None``: not run).
    robustness: Any = None

    @property
    def agrees(self) -> bool:
        """Every row that can be held against the paper agrees with it (and every fact
        beyond the paper holds)."""
        beyond_ok = self.beyond is None or self.beyond.holds
        return all(r.agrees is not False for r in self.rows) and beyond_ok
