"""The attacker of one audit is built once: each model's closed loop is computed once.

``closed_loop`` is counted by a wrapper around the real function (installed wherever a
module holds it), with the models it was called on; the audits themselves run unchanged.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

import confaudit.maths.closedloop as closedloop
from confaudit.audit.core import AuditOptions
from confaudit.maths.access import Access, AccessRequest
from confaudit.maths.mismatch_access import judge_attacker_model
from confaudit.maths.mismatch_attacker import mismatched_attacker
from confaudit.maths.theory import TheoryOptions
from confaudit.model.records import Model
from confaudit.workflows.audit_file import audit_file

REPO = Path(__file__).resolve().parents[1]
KS = REPO / "sample_logs" / "three-tank-KS.mcap"
FAST = AuditOptions(theory=TheoryOptions(horizon=20_000))


@pytest.fixture
def calls(monkeypatch: pytest.MonkeyPatch) -> list[Model]:
    """The models ``closed_loop`` is called on, in order, while the test runs."""
    import confaudit.workflows.audit_file  # noqa: F401  (every module of an audit loaded)

    real: Callable[[Model], closedloop.ClosedLoop] = closedloop.closed_loop
    seen: list[Model] = []

    def counted(model: Model) -> closedloop.ClosedLoop:
        seen.append(model)
        return real(model)

    for name, module in list(sys.modules.items()):
        if name.startswith("confaudit") and getattr(module, "closed_loop", None) is real:
            monkeypatch.setattr(module, "closed_loop", counted)
    return seen


def _off(model: Model) -> Model:
    p = model.plant
    assert p is not None
    return replace(model, plant=replace(p, A=p.A * 1.001), name="off by 0.1 %")


def test_an_audit_computes_the_closed_loop_once(calls: list[Model]) -> None:
    result = audit_file(KS, options=FAST)
    assert len(calls) == 1
    assert result.theory.closed is not None


@pytest.mark.parametrize("sensors", [None, "0"], ids=["paper", "tapped"])
def test_an_attacker_model_audit_builds_the_attacker_once(
    calls: list[Model], model_ks: Model, sensors: str | None
) -> None:
    attacker = _off(model_ks)
    opt = replace(FAST, access=AccessRequest(sensors=sensors))
    result = audit_file(KS, options=opt, attacker=(attacker, "off.toml"))
    # once for the true model (read from the log), once for the attacker's
    assert len(calls) == 2, [m.name for m in calls]
    assert calls[1] is not calls[0]
    assert sum(m.name == attacker.name for m in calls) == 1
    assert result.theory.attacker is not None
    assert result.theory.attacker.identical is False


def test_the_setup_gives_the_verdict_built_without_it(model_ks: Model) -> None:
    """The attacker built once and passed down judges as the one built inside."""
    attacker = _off(model_ks)
    opt = TheoryOptions(horizon=5_000)
    for access in (Access.paper(model_ks.controller.n_y), Access((0,))):
        setup = mismatched_attacker(model_ks, attacker, access)
        a = judge_attacker_model(model_ks, attacker, access, opt, setup=setup)
        b = judge_attacker_model(model_ks, attacker, access, opt)
        assert a.to_json() == b.to_json()
        assert setup.own is not None and setup.closed is not None
        assert not setup.identical and setup.full
