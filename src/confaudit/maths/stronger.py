"""No false assurance by default: the attackers one step stronger than the one judged.

A verdict is for one attacker (by default the paper's: every sensor, no actuator,
predictor). Stronger ones are a filter (``m(0..k)``), a smoother at the default lag (the
recording: ``m(0..k+50)``) and the same attacker with one more tapped channel. Each is
judged (:class:`confaudit.maths.attackers.Attackers`); where one leaks more than the
verdict says, the result carries a warning that the text output and reports print.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from confaudit.maths.access import DEFAULT_LAG, Access, Estimate
from confaudit.maths.attackers import Attackers
from confaudit.maths.closedloop import ClosedLoop
from confaudit.maths.theory import TheoryOptions, TheoryResult, Verdict
from confaudit.model.channels import channel_names
from confaudit.model.records import Model

#: How much a verdict gives away, for "a stronger attacker changes the verdict".
SEVERITY = {
    Verdict.UNKNOWN: 0,
    Verdict.CONFIDENTIAL: 0,
    Verdict.PARTIAL: 1,
    Verdict.LEAKS_SLOWLY: 2,
    Verdict.LEAKS: 3,
}


@dataclass(frozen=True)
class StrongerAttacker:
    """One stronger attacker's verdict."""

    access: Access
    why: str
    verdict: Verdict
    attacker_error_trace: float | None
    residual_ratio: float | None
    leak_time: int | None
    changes_verdict: bool

    @property
    def leaks(self) -> bool:
        return self.verdict in (Verdict.LEAKS, Verdict.LEAKS_SLOWLY)

    def to_json(self) -> dict[str, Any]:
        return {
            "access": self.access.to_json(),
            "why": self.why,
            "verdict": str(self.verdict),
            "attacker_error_trace": self.attacker_error_trace,
            "residual_ratio": self.residual_ratio,
            "leak_time": self.leak_time,
            "changes_verdict": self.changes_verdict,
        }


@dataclass(frozen=True)
class StrongerAttackers:
    """The stronger attackers of one verdict and the warning they call for."""

    verdict: Verdict
    attackers: tuple[StrongerAttacker, ...]
    sensor_names: tuple[str, ...] = ()
    actuator_names: tuple[str, ...] = ()

    @property
    def changing(self) -> tuple[StrongerAttacker, ...]:
        return tuple(a for a in self.attackers if a.changes_verdict)

    @property
    def any_leaks(self) -> bool:
        return any(a.leaks for a in self.attackers)

    @property
    def warning(self) -> str | None:
        """One paragraph, or ``None`` when no stronger attacker changes the verdict."""
        worse = self.changing
        if not worse:
            return None
        items = "; ".join(
            f"{a.why} [{a.access.label(self.sensor_names, self.actuator_names)}]: {a.verdict}"
            for a in worse
        )
        return (
            f"WARNING: '{self.verdict}' holds only against the attacker judged; stronger "
            f"ones change it: {items}."
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "changes_verdict": bool(self.changing),
            "warning": self.warning,
            "attackers": [a.to_json() for a in self.attackers],
        }


def candidates(access: Access, n_y: int, n_u: int | None) -> list[tuple[Access, str]]:
    """The attackers one step stronger than ``access``, each with why it is stronger."""
    out: list[tuple[Access, str]] = []
    if access.estimate is Estimate.PREDICTOR:
        out.append((access.with_(estimate=Estimate.FILTER), "a filter (uses m(k) too)"))
    if access.estimate is not Estimate.SMOOTHER or access.lag < DEFAULT_LAG:
        out.append(
            (
                access.with_(estimate=Estimate.SMOOTHER, lag=max(access.lag, DEFAULT_LAG))
                if access.estimate is Estimate.SMOOTHER
                else access.with_(estimate=Estimate.SMOOTHER, lag=DEFAULT_LAG),
                "the recording",
            )
        )
    for i in range(n_y):
        if i not in access.sensors:
            out.append((access.with_(sensors=(*access.sensors, i)), f"one more tap, y[{i}]"))
    for j in range(n_u or 0):
        if j not in access.actuators:
            out.append((access.with_(actuators=(*access.actuators, j)), f"one more tap, u[{j}]"))
    return out


def stronger_attackers(
    judge: Attackers,
    result: TheoryResult,
    access: Access,
    *,
    sensor_names: tuple[str, ...] = (),
    actuator_names: tuple[str, ...] = (),
) -> StrongerAttackers:
    """Judge every attacker of :func:`candidates` against ``result``'s verdict."""
    c = judge.model.controller
    base = SEVERITY[result.verdict]
    found = []
    for acc, why in candidates(access, c.n_y, c.n_u):
        r = judge.judge(acc, cross=False, lean=True)
        found.append(
            StrongerAttacker(
                access=acc,
                why=why,
                verdict=r.verdict,
                attacker_error_trace=r.attacker_error_trace,
                residual_ratio=r.residual_ratio,
                leak_time=r.leak_time,
                changes_verdict=SEVERITY[r.verdict] > base,
            )
        )
    return StrongerAttackers(result.verdict, tuple(found), sensor_names, actuator_names)


def judge_with_stronger(
    model: Model,
    access: Access,
    options: TheoryOptions | None = None,
    paper: TheoryResult | None = None,
    *,
    closed: ClosedLoop | None = None,
) -> tuple[TheoryResult, StrongerAttackers]:
    """The verdict for ``access`` (with its cross-check and ``stronger_attackers``) and
    the stronger attackers; ``paper`` may pass the paper attacker's analysis if known,
    ``closed`` the model's closed loop."""
    judge = Attackers(model, options or TheoryOptions(), paper, closed)
    result = judge.judge(access)
    names_y, names_u = channel_names(model)
    stronger = stronger_attackers(
        judge, result, access, sensor_names=names_y, actuator_names=names_u
    )
    return replace(result, stronger_attackers=stronger), stronger
